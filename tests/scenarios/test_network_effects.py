"""Latency and loss in simulation time, against consensus theory (all from traces).

Ring of six single integrators, linear consensus, gain 1, h = 0.033 s (lambda_max(L) = 4):

    a --- b --- c
    |           |
    f --- e --- d
"""

from __future__ import annotations

import csv
import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from formation import run_sweep
from formation.observe.metrics import consensus_errors, decay_rate, disagreement

H = 0.033


def test_stability_boundary_with_delay_on_own_and_neighbour_states(run_scenario) -> None:  # type: ignore[no-untyped-def]
    # stable iff h lambda_max < 2 cos(d pi / (2 d + 1)): d = 11 stable, d = 12 not
    assert H * 4 < 2 * math.cos(11 * math.pi / 23) and H * 4 > 2 * math.cos(12 * math.pi / 25)
    _, s11 = run_scenario("ring6_consensus", ["network.delay=11", "network.own_via_network=true"])
    _, s12 = run_scenario("ring6_consensus", ["network.delay=12", "network.own_via_network=true"])
    d11, d12 = disagreement(s11), disagreement(s12)
    assert d11[-1] < 0.01 * d11[0] and decay_rate(s11.t, d11, 30, 99) > 0
    assert d12[-1] > 100 * d12[0] and decay_rate(s12.t, d12, 30, 99) < 0


@pytest.mark.parametrize("d", [12, 30])
def test_delay_on_neighbour_states_only_is_always_stable(run_scenario, d: int) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ring6_consensus", [f"network.delay={d}"])
    dis = disagreement(tr)
    assert dis[-1] < 1e-6 * dis[0]


def test_bernoulli_loss_dropping_the_term_scales_the_gain(run_scenario) -> None:  # type: ignore[no-untyped-def]
    for p in (0.3, 0.6):
        rates = []
        for seed in range(6):
            _, tr = run_scenario(
                "ring6_consensus",
                [
                    f"network.loss={p}",
                    'network.missing="drop"',
                    f"seed={seed}",
                    "time.duration_s=33",
                ],
            )
            rates.append(decay_rate(tr.t, disagreement(tr), 3, 30))
            lost = np.mean([row[3] == -1 for row in tr.links])
            assert abs(lost - p) < 0.03  # every drop is in the trace, at the configured rate
        theory = -math.log(1 - H * (1 - p) * 1.0) / H  # lambda_2 of the ring is 1
        sem = np.std(rates) / math.sqrt(len(rates))
        assert abs(np.mean(rates) - theory) < 3 * sem + 0.005, (p, rates, theory)


def test_delays_are_recorded_per_message(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario(
        "ring6_consensus",
        ["network.delay={model='uniform', min_ticks=1, max_ticks=4}", "time.duration_s=3.3"],
    )
    rows = tr.links
    assert len(rows) == 101 * 12  # every tick, every directed edge of the ring
    delays = {row[3] - row[2] for row in rows}
    assert delays == {1, 2, 3, 4}


def test_chapter_3_formation_error_grows_with_the_delay(tmp_path: Path) -> None:
    res = run_sweep(
        "ch3_consensus",
        ["network.delay=0,1,2,5,10"],
        None,
        tmp_path / "sweep",
        ["time.duration_s=30"],
    )
    errors = [float(r["pattern_m_max_last_quarter_mean"]) for r in res["summary"]]
    assert all(b > a for a, b in itertools.pairwise(errors)), errors
    assert errors[0] < 0.01 and errors[-1] > 1.0
    # (the README: one tick of delay leaves about 13 cm, growing linearly with the delay)
    assert 0.12 < errors[1] < 0.14, errors
    per_tick = [e / d for e, d in zip(errors[1:], (1, 2, 5, 10))]
    assert max(per_tick) / min(per_tick) < 1.05, per_tick
    for f in ("results.csv", "summary.csv", "summary.md"):
        assert (tmp_path / "sweep" / f).stat().st_size > 100
    assert (tmp_path / "sweep" / "figures" / "curve_pattern_m_max_last_quarter.png").exists()
    again = run_sweep(
        "ch3_consensus",
        ["network.delay=0,1,2,5,10"],
        None,
        tmp_path / "sweep",
        ["time.duration_s=30"],
    )
    assert [
        r["pattern_m_max_last_quarter_mean"] for r in again["summary"]
    ] == errors  # resumed: same numbers
    assert len(list((tmp_path / "sweep" / "runs").iterdir())) == 5  # (nothing run twice)
    changed = run_sweep(  # another override: new runs, not the stored results
        "ch3_consensus",
        ["network.delay=0,1,2,5,10"],
        None,
        tmp_path / "sweep",
        ["time.duration_s=20"],
    )
    assert [float(r["pattern_m_max_last_quarter_mean"]) for r in changed["summary"]] != errors
    assert len(list((tmp_path / "sweep" / "runs").iterdir())) == 10
    with open(tmp_path / "sweep" / "results.csv") as f:
        listed = [row["run_dir"] for row in csv.DictReader(f)]
    assert all(not Path(d).is_absolute() and (tmp_path / "sweep" / d).is_dir() for d in listed)


def test_range_limit_is_a_disk_graph(run_scenario) -> None:  # type: ignore[no-untyped-def]
    # graph neighbours start up to 4.12 m apart, in the hexagon no two are more than 4 m
    # apart: with a 4.05 m range one link is cut at first and comes back as the robots gather
    _, tr = run_scenario("ch3_consensus", ["network.range_m=4.05", "time.duration_s=20"])
    cut = [row for row in tr.links if row[3] == -1 and row[1] != "reference"]
    assert cut and max(row[2] for row in cut) < 1000
    e = consensus_errors(tr)["pattern_m"]
    assert e[-1] < 0.1
    _, short = run_scenario("ch3_consensus", ["network.range_m=3.0", "time.duration_s=5"])
    late = {(row[0], row[1]) for row in short.links if row[3] == -1 and row[2] == 500}
    assert ("r1", "r4") in late and (
        "r2",
        "r5",
    ) in late  # opposite vertices, 4 m apart: cut for good
