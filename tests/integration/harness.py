"""Helpers for the integration tests: waiting on conditions, a layout started by hand."""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from plant.trace import TRACE_FILE


def wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` until true; fail naming ``what`` after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@dataclass
class Layout:
    """A processes layout started by hand (the launcher's pieces), for fault tests."""

    run_dir: Path
    run_id: str
    procs: dict[str, subprocess.Popen[bytes]]
    plan: dict

    def wait(self, name: str, timeout_s: float = 60) -> int:
        return self.procs[name].wait(timeout=timeout_s)

    def stop_all(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()

    def ticks_written(self) -> int:
        f = self.run_dir / TRACE_FILE
        return f.stat().st_size if f.exists() else 0

    def log(self, name: str) -> str:
        return (self.run_dir / "logs" / f"{name}.log").read_text(errors="replace")

    def manifest(self) -> dict:
        return json.loads((self.run_dir / "manifest.json").read_text())




def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
