"""Faults of a user's law, named the same way in both layouts: a law that raises ends the run at
once naming the robot, the law, the tick and the exception (its traceback in the agent's log);
a law that stalls past run.tick_timeout_s ends it at the deadline naming the robot that did not
answer, in one process as in processes; a command that is not finite ends it at once."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plant import Trace

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
LAWS = ROOT / "tests" / "fixtures" / "laws" / "faulty_laws.py"


def scenario_with_laws(tmp_path: Path) -> Path:
    """Chapter 3 in a file of its own, the faulty laws beside it (where a user's laws stand)."""
    shutil.copy(LAWS, tmp_path / "faulty_laws.py")
    path = tmp_path / "ch3.toml"
    shutil.copy(ROOT / "scenarios" / "ch3_consensus.toml", path)
    return path


def run(
    tmp_path: Path, layout: str, law: str, *sets: str
) -> tuple[subprocess.CompletedProcess[str], float, Path]:
    out = tmp_path / f"run-{layout}"
    args = ["--set", "time.duration_s=3", "--set", f'robots.r3.controller.law="{law}"']
    for s in sets:
        args += ["--set", s]
    cmd = [sys.executable, "-m", "formation", "run", str(scenario_with_laws(tmp_path))]
    t0 = time.monotonic()
    done = subprocess.run(
        [*cmd, "--layout", layout, "--out", str(out), "--no-report", "--quiet", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    return done, time.monotonic() - t0, out


def manifest(run_dir: Path) -> dict[str, object]:
    data: dict[str, object] = json.loads((run_dir / "manifest.json").read_text())
    return data


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_a_law_that_raises_ends_the_run_naming_it(tmp_path: Path, layout: str) -> None:
    done, took, out = run(tmp_path, layout, "faulty_laws:RaisesAt")
    assert done.returncode == 1, done.stderr
    said = (
        "robot r3: its law faulty_laws:RaisesAt raised ZeroDivisionError at tick 20 in update: "
        "float division by zero (faulty_laws.py, line "
    )
    assert said in done.stderr, done.stderr
    m = manifest(out)
    assert m["status"] == "aborted" and said in str(m["error"])
    assert re.search(r"line \d+, in update\)", str(m["error"]))
    trace = Trace.load(out)
    assert len(trace.t) == 20  # ticks 0 to 19: tick 20 never closed
    assert trace.end is not None and said in trace.end["reason"]
    log = done.stderr if layout == "inprocess" else (out / "logs" / "agent-r3.log").read_text()
    assert "Traceback (most recent call last)" in log and "ZeroDivisionError" in log
    assert "went away" not in str(m["error"]) and "late" not in str(m["error"])
    assert took < (10 if layout == "processes" else 5), took


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_a_stalling_law_ends_the_run_at_the_deadline_in_every_layout(
    tmp_path: Path, layout: str
) -> None:
    """A law that sleeps 3 s at tick 20, the tick's deadline at 1 s: the same status and the
    same message in one process as in processes (in one process it ended "ok" before)."""
    done, took, out = run(tmp_path, layout, "faulty_laws:SleepsAt", "run.tick_timeout_s=1")
    assert done.returncode == 1, done.stderr
    said = (
        "tick 20 missed its deadline of 1 s: robot r3 did not answer (its process is there and "
        "had every input of the tick: its law is slow or stuck, or its process stopped)"
    )
    m = manifest(out)
    assert m["status"] == "aborted"
    assert str(m["error"]).startswith(said), m["error"]
    assert said in done.stderr
    assert len(Trace.load(out).t) == 20
    print(f"{layout}: {took:.2f} s")


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_a_command_that_is_not_finite_ends_the_run_at_once(tmp_path: Path, layout: str) -> None:
    done, took, out = run(tmp_path, layout, "faulty_laws:NotFiniteAt", "run.tick_timeout_s=30")
    assert done.returncode == 1, done.stderr
    said = "tick 20: the command of robot r3 was refused (command: non-finite number in (inf, nan))"
    m = manifest(out)
    assert m["status"] == "aborted" and str(m["error"]).startswith(said), m["error"]
    assert len(Trace.load(out).t) == 20
    assert took < (10 if layout == "processes" else 5), took  # not the deadline's 30 s
