"""Running a run: in one process, as processes, each process's main, their wiring, the
manifest, credentials, progress."""
