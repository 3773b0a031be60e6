"""A paced run (``run.clock = "paced"``, ``--realtime FACTOR``): lockstep whose tick k starts no
earlier than k*dt/FACTOR after tick 0, in both layouts; its trace the unpaced run's, byte for
byte; its late ticks in the manifest and the summary. (How close to the wall clock it keeps on
an idle machine is measured by benchmarks/bench_pacing.py, not asserted here.)"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

DURATION = "time.duration_s=1.5"


def run(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--set", DURATION]
    return subprocess.run(
        [*cmd, "--out", str(out), "--quiet", *args], capture_output=True, text=True, timeout=180
    )


@pytest.mark.parametrize("layout", ["inprocess", "processes"])
def test_a_paced_run_keeps_to_its_clock_and_its_trace_is_the_unpaced_one(
    tmp_path: Path, layout: str
) -> None:
    plain = run(tmp_path / "plain", "--layout", layout, "--no-report")
    assert plain.returncode == 0, plain.stderr
    paced = run(tmp_path / "paced", "--layout", layout, "--realtime", "3")
    assert paced.returncode == 0, paced.stderr
    assert (tmp_path / "paced/trace.msgpack").read_bytes() == (
        tmp_path / "plain/trace.msgpack"
    ).read_bytes()
    manifest = json.loads((tmp_path / "paced/manifest.json").read_text())
    assert manifest["clock"] == "paced"
    timings = manifest["timings"]
    # tick 150 (the last) starts 150 * 0.01 / 3 = 0.5 s after tick 0, never earlier
    assert timings["wall_s"] >= 0.5
    pacing = timings["pacing"]
    assert pacing["realtime_factor"] == 3.0
    assert 0 <= pacing["late_ticks"] <= 151
    assert set(pacing["start_lag_ms"]) == {"p50", "p99", "max"}
    assert 0 <= pacing["start_lag_ms"]["p50"] <= pacing["start_lag_ms"]["max"]
    summary = json.loads((tmp_path / "paced/summary.json").read_text())
    assert summary["pacing"] == pacing
    assert "paced at 3x" in paced.stdout
    # the unpaced run says nothing of pacing
    assert "pacing" not in json.loads((tmp_path / "plain/manifest.json").read_text())["timings"]


def test_pacing_faster_than_the_run_goes_reports_every_late_tick(tmp_path: Path) -> None:
    """At a factor no machine keeps up with, the run is as fast as unpaced and says how late."""
    r = run(tmp_path / "r", "--layout", "inprocess", "--realtime", "1e6", "--no-report")
    assert r.returncode == 0, r.stderr
    pacing = json.loads((tmp_path / "r/manifest.json").read_text())["timings"]["pacing"]
    assert pacing["late_ticks"] > 100
    assert pacing["start_lag_ms"]["max"] > 1.0


def test_bad_pacing_is_refused_naming_it(tmp_path: Path) -> None:
    r = run(tmp_path / "a", "--set", "run.realtime_factor=-2")
    assert r.returncode == 2
    assert "run.realtime_factor: must be > 0" in r.stderr
    assert "run.realtime_factor: needs run.clock = 'paced'" in r.stderr
    r = run(tmp_path / "b", "--realtime", "fast")
    assert r.returncode == 2 and "'fast' is not a positive number" in r.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
