"""Authentication at the router (zenoh usrpwd): a run with per-process credentials is unaffected;
a session without them, or with a wrong password, cannot join."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from harness import free_port

from bus.cli import BusConfig
from bus.zenoh_transport import zenoh_config
from formation.launch import run_inprocess
from formation.processes import run_processes
from scenarios import load_scenario

pytestmark = pytest.mark.integration


def test_an_authenticated_run_is_unaffected(tmp_path: Path) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=1"])
    r = run_processes(s, tmp_path / "a", quiet=True, router=True, auth=True)
    assert r.ok, r.error
    assert (tmp_path / "a" / "credentials").stat().st_mode & 0o077 == 0  # readable by the owner only
    assert (tmp_path / "a" / "trace.msgpack").read_bytes() == (run_inprocess(s, tmp_path / "i").run_dir / "trace.msgpack").read_bytes()


def try_open(endpoint: str, user: str | None, password: str | None) -> bool:
    conf = zenoh_config(BusConfig(mode="client", connect=(endpoint,), user=user, password=password))
    conf.insert_json5("connect/timeout_ms", "2000")
    try:
        s = zenoh.open(conf)
    except zenoh.ZError:
        return False
    s.close()
    return True


def test_a_session_without_the_credentials_cannot_join(tmp_path: Path) -> None:
    creds = tmp_path / "credentials"
    creds.write_text("agent-r1:s3cret\n")
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "formation.cli", "router", "--listen", f"tcp/127.0.0.1:{port}", "--auth-file", str(creds)],
                              stderr=subprocess.PIPE, text=True)
    try:
        ep = f"tcp/127.0.0.1:{port}"
        end = time.monotonic() + 20
        ok = False
        while time.monotonic() < end and not ok:
            ok = try_open(ep, "agent-r1", "s3cret")  # the router may still be starting
        assert ok, "the right credentials should connect"
        assert not try_open(ep, None, None)
        assert not try_open(ep, "agent-r1", "guess")
        assert not try_open(ep, "rogue", "s3cret")
    finally:
        router.terminate()
        router.communicate(timeout=10)
