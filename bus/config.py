"""How one process joins the bus: ``BusConfig``, turned into a zenoh config by the transport
(``bus.zenoh_transport.zenoh_config``) and into flags by ``to_args`` (for the processes a
launcher starts). ``bus.cli`` maps the command line to it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

MODES = ("peer", "client", "router")


@dataclass(frozen=True, slots=True)
class BusConfig:
    """How one process joins the bus.

    Attributes:
        mode: zenoh mode: ``peer`` (default, no router), ``client`` (to a router), ``router``.
        connect: endpoints to connect to, e.g. ``tcp/127.0.0.1:7447``.
        listen: endpoints to listen on.
        config_file: a zenoh JSON5 config file applied first (flags override it).
        lease_ms: transport lease; a hung peer is declared gone after about this long.
        gossip: peer discovery through connected peers (a full mesh); off for explicit links.
        user, password: zenoh usrpwd authentication, when the router or peers require it;
            ``password_file`` instead of ``password``: a file only its owner can read that holds
            it (what a launcher passes on: a command line is readable by every user).
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    lease_ms: int | None = None
    gossip: bool = True
    user: str | None = None
    password: str | None = None
    password_file: Path | None = None  # holds the password (mode 0600): never on a command line
    auth_file: Path | None = None  # router: "user:password" lines it accepts
    acl_file: Path | None = None  # router: a JSON file holding zenoh's access_control section
    tls_ca: Path | None = None  # TLS: the CA certificate that signed the other side's certificate
    tls_cert: Path | None = None  # TLS: this process's certificate (PEM); with a CA, mutual TLS
    tls_key: Path | None = None  # TLS: its private key (PEM)

    def secret(self) -> str | None:
        """The password: given, or read from its file (first line)."""
        if self.password is not None or self.password_file is None:
            return self.password
        lines = self.password_file.read_text().splitlines()
        return lines[0].strip() if lines else ""

    def to_args(self) -> list[str]:
        """The flags that reproduce this configuration (for launching child processes)."""
        out = ["--mode", self.mode]
        for e in self.connect:
            out += ["--connect", e]
        for e in self.listen:
            out += ["--listen", e]
        if self.config_file is not None:
            out += ["--zenoh-config", str(self.config_file)]
        if self.lease_ms is not None:
            out += ["--lease-ms", str(self.lease_ms)]
        out.append("--gossip" if self.gossip else "--no-gossip")
        if self.user is not None and self.password_file is not None:
            out += ["--user", self.user, "--password-file", str(self.password_file)]
        elif self.user is not None and self.password is not None:
            raise ValueError(
                "a password cannot be passed on a command line (any user reads it there): give "
                "the process a password_file"
            )
        if self.auth_file is not None:
            out += ["--auth-file", str(self.auth_file)]
        if self.acl_file is not None:
            out += ["--acl-file", str(self.acl_file)]
        for flag, value in (
            ("--tls-ca", self.tls_ca),
            ("--tls-cert", self.tls_cert),
            ("--tls-key", self.tls_key),
        ):
            if value is not None:
                out += [flag, str(value)]
        return out
