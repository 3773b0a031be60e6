"""The processes layout sized to its machine: what N processes need against what it has, and
a run that cannot fit refused at once, naming the limit and the ways out, nothing written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from formation.experiments.generate import ring_scenario
from formation.run.sizing import AGENT_MB, Machine, need_of, refusal, ways_out
from scenarios import load_scenario, scenario_from_dict

BIG = Machine(memory_mb=1e9, pid_room=10**9, nofile=10**9)


def ring(n: int) -> object:
    return scenario_from_dict(ring_scenario(n, duration_s=0.1))


def test_what_n_processes_need_grows_with_n_and_a_small_run_fits() -> None:
    small, big = need_of(load_scenario("ch3_consensus")), need_of(ring(200))  # type: ignore[arg-type]
    assert small.processes == 8 and big.processes == 202
    assert big.memory_mb > 200 * AGENT_MB and big.plant_fds > 400
    assert refusal(load_scenario("ch3_consensus")) == []  # (this machine holds the thesis's)


def test_each_limit_is_named_with_the_ways_out() -> None:
    s = ring(1000)
    assert refusal(s, BIG) == []  # type: ignore[arg-type]
    tight = Machine(memory_mb=4096, pid_room=2000, nofile=1024)
    problems = refusal(s, tight)  # type: ignore[arg-type]
    assert [p.split(":")[0] for p in problems] == ["memory", "threads", "file descriptors"]
    assert "1002 processes need about 47.2 GiB" in problems[0]
    hint = ways_out(s)  # type: ignore[arg-type]
    assert "--layout inprocess" in hint and "--force" in hint and "router" in hint


def test_an_oversized_processes_run_is_refused_at_once(tmp_path: Path) -> None:
    path = tmp_path / "ring_5000.json"
    path.write_text(json.dumps(ring_scenario(5000, duration_s=0.1)))
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "formation", "run", str(path), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert "ring_5000 as processes on this machine: 1 problem:" in r.stderr
    assert "memory: 5002 processes need about" in r.stderr
    assert r.stderr.rstrip().endswith("or start them here anyway with --force.")
    assert "--layout inprocess" in r.stderr
    assert not out.exists()  # (nothing written, nothing started)
