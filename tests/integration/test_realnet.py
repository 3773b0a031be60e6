"""A real network with real delay and loss (issue 7, the real-network check): every robot in
its own network namespace behind an emulated link (formation.deploy.netemu: TUN devices, user-space
delay and Bernoulli packet drops; this kernel has no netem). Needs root, iproute2 and
/dev/net/tun, which this machine and CI have.

The figures against the simulated model are in benchmarks/realnet_vs_model.py; here the
behaviour: lockstep is immune to the network, free-running is not, and TCP turns packet loss
into stalls (no message is lost, some arrive very late) rather than into independent losses."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from formation import run_inprocess
from formation.deploy.realnet import realnet_problems, run_realnet
from formation.experiments.generate import ring_scenario
from formation.run.sizing import refusal
from plant import Trace
from scenarios import load_scenario

pytestmark = pytest.mark.integration


@pytest.fixture(autouse=True)
def _needs_namespaces() -> None:
    if problems := realnet_problems():
        pytest.skip("an emulated network " + "; ".join(problems))


def ages(tr: Trace, prefix: str) -> np.ndarray:
    cols = [a for k, a in tr.telemetry.items() if k.startswith(prefix)]
    flat = np.concatenate([a.ravel() for a in cols])
    return flat[~np.isnan(flat)]


def test_lockstep_over_a_slow_lossy_network_gives_the_deterministic_trace(tmp_path: Path) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=1"])
    r = run_realnet(s, tmp_path / "rn", delay_ms=5, loss=0.02)
    assert r.ok, r.error
    assert r.manifest["network_emulator"]["dropped"] > 0  # packets were really lost (and resent)
    assert (tmp_path / "rn" / "trace.msgpack").read_bytes() == (
        run_inprocess(s, tmp_path / "i").run_dir / "trace.msgpack"
    ).read_bytes()


def test_free_running_sees_the_link_delay_and_tcp_stalls_under_loss(tmp_path: Path) -> None:
    s = load_scenario("ch3_consensus", ["time.duration_s=4", "run.clock=wall"])
    clean = run_realnet(s, tmp_path / "clean", delay_ms=20, loss=0.0)
    lossy = run_realnet(s, tmp_path / "lossy", delay_ms=20, loss=0.05, seed=1)
    assert clean.ok and lossy.ok, (clean.error, lossy.error)
    assert clean.manifest["deterministic"] is False
    a, b = Trace.load(tmp_path / "clean"), Trace.load(tmp_path / "lossy")
    # a command is measured, computed and sent back: 2 x 20 ms = 4 ticks; a neighbour's state
    # crosses two links (robot -> hub -> robot) and is used a tick later: 5 ticks
    # (medians: the tail of a clean run depends on how loaded the machine is)
    assert 3 <= np.median(ages(a, "cmd_age")) <= 5
    assert 4 <= np.median(ages(a, "age_r")) <= 6
    # 5 % packet loss: TCP loses nothing but stalls the stream behind each lost segment, often
    # enough at this rate to move the bulk of the distribution, not only its tail
    assert lossy.manifest["network_emulator"]["dropped"] > 100
    for prefix in ("cmd_age", "age_r"):
        assert np.percentile(ages(b, prefix), 90) >= np.percentile(ages(a, prefix), 90) + 3, prefix


def test_the_command_names_bad_flags() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "formation", "realnet", "--delay-ms", "-1", "--loss", "1.5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 2
    assert "--delay-ms must be >= 0" in p.stderr and "--loss must be in [0, 1)" in p.stderr


def test_more_robots_than_it_can_emulate_are_refused_before_anything_starts(
    tmp_path: Path,
) -> None:
    """One link a robot, each a subnet of its own: 300 are refused at once, and 5,000 also for
    what this machine holds (its memory), the way out said, no namespace made, no run directory."""
    for n in (300, 5000):
        path = tmp_path / f"ring{n}.json"
        path.write_text(json.dumps(ring_scenario(n, duration_s=0.1)))
        machine = refusal(load_scenario(path), peer_links=False)  # (5,000 on this machine: memory)
        before = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        p = subprocess.run(
            [sys.executable, "-m", "formation", "realnet", str(path), "--out", str(tmp_path / "r")],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert p.returncode == 2, p.stderr
        assert f": {1 + len(machine)} problem" in p.stderr, p.stderr
        assert f"{n} robots: an emulated network holds at most 255" in p.stderr, p.stderr
        assert "--layout inprocess" in p.stderr, p.stderr
        # (each limit named; its figures are of the moment: what memory is available moves)
        assert all(f"  - {m.split(':')[0]}: " in p.stderr for m in machine), p.stderr
        after = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert after == before and not (tmp_path / "r").exists()
