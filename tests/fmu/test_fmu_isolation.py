"""An FMU that crashes (SIGSEGV in fmi2DoStep) or never returns from a call, in both layouts:
the run ends with one error naming the robot, the FMU file, the call and the tick (at once, or
within run.tick_timeout_s), its trace to the last tick and its manifest (aborted) kept; Ctrl-C
during the hang ends it within a second or two, exit 130. The FMUs run in a process of the
plant's own (FORMATION_FMU_ISOLATION=off runs them in the plant: no such guarantee)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from maps import VW_MAP, fmu_robots

from plant import Trace

pytestmark = [pytest.mark.fmu, pytest.mark.integration]

FAULT_TICK = 50
KINDS = {"crash": 1, "hang": 2}


def faulty(unitbot: Callable[..., Path], fault: str) -> list[str]:
    """Robot r3 through an FMU that crashes or hangs in its step from tick 50; the others native."""
    m = {**VW_MAP, "set": {"faultAtStep": FAULT_TICK, "faultKind": KINDS[fault]}}
    return fmu_robots(unitbot(), m, ("r3",))


def run_cli(
    layout: str, sets: list[str], out: Path
) -> tuple[subprocess.CompletedProcess[str], float]:
    args = [x for s in sets for x in ("--set", s)]
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", layout]
    t0 = time.monotonic()
    done = subprocess.run(
        [*cmd, "--out", str(out), "--no-report", "--quiet", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return done, time.monotonic() - t0


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
@pytest.mark.parametrize("fault", ["crash", "hang"])
def test_a_crashing_or_hanging_fmu_ends_the_run_naming_it(
    unitbot: Callable[..., Path], tmp_path: Path, layout: str, fault: str
) -> None:
    sets = ["time.duration_s=5", "run.tick_timeout_s=1", *faulty(unitbot, fault)]
    done, took = run_cli(layout, sets, tmp_path / "run")
    assert done.returncode == 1, done.stderr
    who = "robot r3: FMU unitbot_vw_declared.fmu: "
    if fault == "crash":
        said = f"{who}the FMU crashed in fmi2DoStep at tick {FAULT_TICK} (SIGSEGV"
    else:
        said = f"{who}fmi2DoStep did not return within 1 s at tick {FAULT_TICK}"
    assert said in done.stderr, done.stderr
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["status"] == "aborted" and said in manifest["error"]
    trace = Trace.load(tmp_path / "run")
    assert len(trace.t) == FAULT_TICK + 1  # every tick up to the one whose step failed
    assert trace.end is not None and trace.end["status"] == "aborted"
    assert said in trace.end["reason"]
    # started, 50 ticks, then the crash at once or the tick's deadline of 1 s (the rest is the
    # processes' start and end)
    assert took < (12.0 if layout == "processes" else 6.0), took
    print(f"{layout} {fault}: stopped {took:.2f} s after its start")


def wait_for_ticks(run_dir: Path, n: int, timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        path = run_dir / "trace.msgpack"
        if path.exists() and path.stat().st_size > 0 and len(Trace.load(run_dir).t) >= n:
            return
        time.sleep(0.1)
    raise AssertionError(f"the run did not reach tick {n}")


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_ctrl_c_during_a_hung_fmu_call_ends_the_run(
    unitbot: Callable[..., Path], tmp_path: Path, layout: str
) -> None:
    sets = ["time.duration_s=5", "run.tick_timeout_s=60", *faulty(unitbot, "hang")]
    args = [x for s in sets for x in ("--set", s)]
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", layout]
    proc = subprocess.Popen(
        [*cmd, "--out", str(run_dir), "--no-report", "--quiet", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # (its own process group: Ctrl-C reaches every process in it)
    )
    try:
        wait_for_ticks(run_dir, FAULT_TICK - 9)  # (the trace is flushed every 10 ticks)
        time.sleep(1.0)  # (well into the call that does not return)
        assert proc.poll() is None
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=20)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert took < 2.5, took
    manifest = json.loads((run_dir / "manifest.json").read_text())
    assert manifest["status"] == "interrupted"
    assert len(Trace.load(run_dir).t) == FAULT_TICK + 1
    print(f"{layout}: Ctrl-C during the hung call ended the run in {took:.2f} s")
