"""Who may join a run through a router, and what each may publish and read.

``write_security`` writes a router's usrpwd credentials (one user and a random password per
process) and the access-control rules of the scenario's graph (``bus.acl``); ``tls_problems``
says which of the certificates a mutual-TLS run needs are missing.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from bus.acl import access_control, permissions
from bus.keys import Keys, run_prefix
from scenarios.schema import Scenario


def process_names(scenario: Scenario) -> list[str]:
    """The processes of a run, by the names the launcher, credentials and rules use."""
    return (
        ["plant"]
        + (["reference"] if scenario.reference is not None else [])
        + [f"agent-{r}" for r in scenario.ids]
    )


def tls_problems(scenario: Scenario, tls_dir: Path) -> list[str]:
    """Which of the certificate files ``router_plan`` expects in ``tls_dir`` are missing."""
    if not tls_dir.is_dir():
        names = ", ".join(["router", *process_names(scenario)])
        return [f"not a directory (it should hold ca.pem and NAME.pem/NAME.key for {names})"]
    wanted = [
        "ca.pem",
        *(f"{n}.{ext}" for n in ["router", *process_names(scenario)] for ext in ("pem", "key")),
    ]
    return [f"missing {f}" for f in wanted if not (tls_dir / f).is_file()]


CREDENTIALS_FILE = "credentials"
SECRETS_DIR = "secrets"  # one file a process, its password alone: what its --password-file reads


ACL_FILE = "acl.json"


def write_security(
    scenario: Scenario, out_dir: Path, run_id: str | None = None, tls: bool = False
) -> dict[str, Path]:
    """A router's security files for ``scenario``, in ``out_dir``; returns user -> the file of
    its password.

    ``credentials``: one usrpwd user per process (``plant``, ``reference``, ``agent-<id>``) with a
    random password, mode 0600 (what the router accepts). ``secrets/<user>``: that user's password
    alone, mode 0600 (what its process reads, ``--password-file``: no password is ever on a
    command line, where any user of the machine can read it). ``acl.json``: the graph's
    access-control rules (``bus.acl``) on the keys of ``run_id``, or of any run if None; with
    ``tls``, a process must also present a client certificate whose common name is its name.
    """
    creds = {n: secrets.token_hex(12) for n in process_names(scenario)}
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_private(out_dir / CREDENTIALS_FILE, "".join(f"{u}:{p}\n" for u, p in creds.items()))
    (out_dir / SECRETS_DIR).mkdir(mode=0o700, exist_ok=True)
    files = {}
    for user, password in creds.items():
        files[user] = out_dir / SECRETS_DIR / user
        _write_private(files[user], password + "\n")
    keys = Keys(run_prefix(run_id) if run_id else run_prefix("*"))
    (out_dir / ACL_FILE).write_text(
        json.dumps(
            access_control(permissions(scenario, keys), keys, cert_common_names=tls), indent=1
        )
        + "\n"
    )
    return files


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner can read (made so before anything is in it)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
