"""Running elsewhere: compose files, real networks of namespaces, the link emulator."""
