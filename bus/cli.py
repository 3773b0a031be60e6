"""The one place that maps command-line flags to a bus configuration (``bus.config``).

``add_bus_arguments(parser)`` adds ``--mode --connect --listen --zenoh-config --lease-ms
--gossip/--no-gossip``; ``bus_config_from_args(args)`` returns a ``BusConfig``. The transport
turns a ``BusConfig`` into a ``zenoh.Config`` (``bus.zenoh_transport.zenoh_config``).
Multicast scouting is always off unless a zenoh config file turns it on.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from bus.config import MODES, BusConfig


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("bus (zenoh)")
    g.add_argument(
        "--mode",
        choices=MODES,
        default=os.environ.get("FORMATION_ZENOH_MODE", "peer"),
        help="zenoh mode (default: peer; client to use a router)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/192.168.1.5:7447 (repeatable)",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    g.add_argument(
        "--zenoh-config",
        type=Path,
        default=os.environ.get("ZENOH_CONFIG"),
        help="zenoh JSON5 config file (default: $ZENOH_CONFIG); flags override it",
    )
    g.add_argument(
        "--lease-ms", type=int, default=None, help="transport lease in ms (default: zenoh's, 10 s)"
    )
    g.add_argument(
        "--gossip",
        dest="gossip",
        action="store_true",
        default=True,
        help="discover the other peers through the connected ones (default)",
    )
    g.add_argument(
        "--no-gossip",
        dest="gossip",
        action="store_false",
        help="only the links given by --connect/--listen",
    )
    _add_security_arguments(g)


def _add_security_arguments(g: argparse._ArgumentGroup) -> None:
    """Credentials, access rules and TLS."""
    g.add_argument(
        "--user", default=os.environ.get("FORMATION_ZENOH_USER"), help="zenoh user (usrpwd auth)"
    )
    g.add_argument(
        "--password",
        default=os.environ.get("FORMATION_ZENOH_PASSWORD"),
        help="zenoh password (usrpwd auth; on a command line any user of the machine can read it: "
        "prefer --password-file)",
    )
    g.add_argument(
        "--password-file",
        type=Path,
        default=os.environ.get("FORMATION_ZENOH_PASSWORD_FILE"),
        help="a file holding the zenoh password (usrpwd auth), readable by its owner only",
    )
    g.add_argument(
        "--auth-file",
        type=Path,
        default=None,
        help="router: a file of user:password lines it accepts (usrpwd auth)",
    )
    g.add_argument(
        "--tls-ca",
        type=Path,
        default=None,
        help="TLS (tls/HOST:PORT endpoints): CA certificate (PEM) to verify the other side",
    )
    g.add_argument(
        "--tls-cert",
        type=Path,
        default=None,
        help="TLS: this process's certificate (PEM); with --tls-ca, mutual TLS",
    )
    g.add_argument(
        "--tls-key", type=Path, default=None, help="TLS: this process's private key (PEM)"
    )
    g.add_argument(
        "--acl-file",
        type=Path,
        default=None,
        help="router: access-control rules, a JSON file as written by `formation secure` (zenoh's "
        "access_control section)",
    )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    """A ``BusConfig`` from parsed flags; raises ``ValueError`` naming a bad flag."""
    problems = []
    for e in [*args.connect, *args.listen]:
        if "/" not in e:
            problems.append(f"endpoint {e!r} must look like tcp/HOST:PORT")
    if args.lease_ms is not None and args.lease_ms <= 0:
        problems.append(f"--lease-ms must be > 0 (got {args.lease_ms})")
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        problems.append(f"--zenoh-config {args.zenoh_config}: no such file")
    password_file = Path(args.password_file) if args.password_file else None
    if args.password is not None and password_file is not None:
        problems.append("--password and --password-file: give one")
    if (args.user is None) != (args.password is None and password_file is None):
        problems.append("--user and --password (or --password-file) go together")
    if password_file is not None:
        problems.extend(secret_file_problems(password_file, "--password-file"))
    if args.auth_file is not None and not Path(args.auth_file).is_file():
        problems.append(f"--auth-file {args.auth_file}: no such file")
    if args.acl_file is not None:
        problems.extend(acl_file_problems(Path(args.acl_file)))
    for flag, value in (
        ("--tls-ca", args.tls_ca),
        ("--tls-cert", args.tls_cert),
        ("--tls-key", args.tls_key),
    ):
        if value is not None and not Path(value).is_file():
            problems.append(f"{flag} {value}: no such file")
    if (args.tls_cert is None) != (args.tls_key is None):
        problems.append("--tls-cert and --tls-key go together")
    if problems:
        raise ValueError("; ".join(problems))
    return BusConfig(
        mode=args.mode,
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        config_file=Path(args.zenoh_config) if args.zenoh_config else None,
        lease_ms=args.lease_ms,
        gossip=args.gossip,
        user=args.user,
        password=args.password,
        password_file=password_file,
        auth_file=Path(args.auth_file) if args.auth_file else None,
        acl_file=Path(args.acl_file) if args.acl_file else None,
        tls_ca=Path(args.tls_ca) if args.tls_ca else None,
        tls_cert=Path(args.tls_cert) if args.tls_cert else None,
        tls_key=Path(args.tls_key) if args.tls_key else None,
    )


def secret_file_problems(path: Path, flag: str) -> list[str]:
    """What is wrong with a file that holds a secret: missing, empty, or readable by others."""
    try:
        mode = path.stat().st_mode
        empty = not path.read_text().strip()
    except OSError as exc:
        return [f"{flag} {path}: {exc.strerror or exc}"]
    problems = []
    if mode & 0o077:
        problems.append(
            f"{flag} {path}: readable by other users (mode {mode & 0o777:o}): chmod 600 {path}"
        )
    if empty:
        problems.append(f"{flag} {path}: empty")
    return problems


def acl_file_problems(path: Path) -> list[str]:
    """What is wrong with an access-control file (empty list if nothing)."""
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return [f"--acl-file {path}: no such file"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return [f"--acl-file {path}: not a JSON file ({exc})"]
    if not isinstance(doc, dict):
        return [f"--acl-file {path}: expected a JSON object (zenoh's access_control section)"]
    missing = [
        k
        for k in ("enabled", "default_permission", "rules", "subjects", "policies")
        if k not in doc
    ]
    return [f"--acl-file {path}: missing {', '.join(missing)}"] if missing else []
