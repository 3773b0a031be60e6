"""The trace survives a kill: every complete tick stays readable."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formation.errors import TraceError
from plant.trace import TRACE_FILE, Trace, TraceWriter


def test_truncated_tail_keeps_every_complete_tick(tmp_path: Path) -> None:
    w = TraceWriter(tmp_path / TRACE_FILE, {"robots": ["a"], "scenario": {}})
    for k in range(10):
        w.tick(k, k * 0.1, [(k, 0.0, 0.0, 1.0, 0.0)], [(1.0, 0.0)], [{"e": float(k)}], None)
    w.close()
    data = (tmp_path / TRACE_FILE).read_bytes()
    (tmp_path / TRACE_FILE).write_bytes(data[:-7])
    tr = Trace.load(tmp_path)
    assert len(tr.t) == 9 and tr.note is not None and "truncated" in tr.note
    assert tr.state[8, 0, 0] == 8.0 and tr.telemetry["e"][8, 0] == 8.0
    assert tr.end is None and not tr.complete


def test_corrupt_middle_reads_up_to_the_corruption(tmp_path: Path) -> None:
    w = TraceWriter(tmp_path / TRACE_FILE, {"robots": ["a"], "scenario": {}})
    for k in range(5):
        w.tick(k, k * 0.1, [(k, 0.0, 0.0, 1.0, 0.0)], [(1.0, 0.0)], [{}], None)
    w.close()
    data = bytearray((tmp_path / TRACE_FILE).read_bytes())
    data.extend(b"\xc1\xc1\xc1")  # never-used msgpack byte
    (tmp_path / TRACE_FILE).write_bytes(bytes(data))
    tr = Trace.load(tmp_path)
    assert len(tr.t) == 5 and tr.note is not None


def test_not_a_trace(tmp_path: Path) -> None:
    (tmp_path / TRACE_FILE).write_bytes(b"hello")
    with pytest.raises(TraceError, match="not a formation trace"):
        Trace.load(tmp_path)
    with pytest.raises(TraceError, match="no trace here"):
        Trace.load(tmp_path / "missing")


def test_sigkill_mid_run_leaves_a_readable_trace(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "formation.cli", "run", "ch3_consensus", "--layout", "inprocess", "--out", str(out), "--quiet", "--no-report"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    trace = out / TRACE_FILE
    while time.monotonic() < deadline and (not trace.exists() or trace.stat().st_size < 200_000):
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    tr = Trace.load(out)
    assert 100 < len(tr.t) < 6001
    assert not tr.complete
    assert (tr.tick == range(len(tr.t))).all()
