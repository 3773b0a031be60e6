"""The order a run in one process goes through its robots (scenarios.graph.sweep_order): it
keeps graph neighbours close where the numbering does not, and changes no trace."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from formation import run_inprocess
from formation.experiments.generate import geometric_scenario, ring_scenario
from plant import Trace
from scenarios import build_scenario
from scenarios.graph import SWEEP_MIN, sweep_order


def _mean_span(order: list[int], edges: list[tuple[int, int]]) -> float:
    place = {r: p for p, r in enumerate(order)}
    return float(np.mean([abs(place[a] - place[b]) for a, b in edges]))


def test_a_ring_and_a_small_formation_keep_their_numbering() -> None:
    ring = build_scenario(ring_scenario(1000, duration_s=0.1, chords=False, pinned=[0, 500]))
    assert sweep_order(ring.ids, ring.graph.edges) == list(range(1000))
    small = build_scenario(geometric_scenario(SWEEP_MIN - 1, duration_s=0.1))
    assert sweep_order(small.ids, small.graph.edges) == list(range(SWEEP_MIN - 1))


def test_a_geometric_graph_numbered_at_random_is_swept_neighbours_together() -> None:
    s = build_scenario(geometric_scenario(1000, duration_s=0.1))
    order = sweep_order(s.ids, s.graph.edges)
    assert sorted(order) == list(range(1000))
    index = {r: i for i, r in enumerate(s.ids)}
    edges = [(index[a], index[b]) for a, b in s.graph.edges]
    numbered = _mean_span(list(range(1000)), edges)
    assert numbered > 250  # (neighbours a third of the formation apart)
    assert _mean_span(order, edges) < numbered / 10


def test_the_sweep_order_changes_no_trace(tmp_path: Path) -> None:
    """Delays, losses dropped or held, a cut link, a biased sensor and a controller killed and
    restarted: the same trace bytes whatever order the robots are swept in."""
    n, ticks = 300, 40
    data = geometric_scenario(n, duration_s=ticks * 0.01)  # (numbered at random)
    data["seed"] = 11
    data["network"] = {"delay": {"model": "uniform", "min_ticks": 0, "max_ticks": 3}, "loss": 0.2}
    a, b = data["graph"]["edges"][0]
    data["events"] = [
        {"kind": "kill_agent", "at_s": 0.1, "until_s": 0.2, "robot": "r7"},
        {"kind": "bias_sensor", "at_s": 0.05, "robot": "r9", "dx_m": 0.3},
        {"kind": "cut_link", "at_s": 0.1, "until_s": 0.3, "robot": a, "from": b},
    ]
    s = build_scenario(data)
    local = sweep_order(s.ids, s.graph.edges)
    assert local != list(range(n))
    traces = []
    for name, order in (
        ("numbered", list(range(n))),
        ("local", local),
        ("reversed", local[::-1]),
    ):
        res = run_inprocess(s, tmp_path / name, sweep=order)
        assert res.status == "ok", res.error
        traces.append((res.run_dir / "trace.msgpack").read_bytes())
    assert traces[0] == traces[1] == traces[2]
    tr = Trace.load(tmp_path / "local")
    assert {e["kind"] for e in tr.events} >= {"kill_agent", "rejoined", "bias_sensor", "cut_link"}
    lost = np.mean([row[3] == -1 for row in tr.links])
    assert 0.15 < lost < 0.3 and {row[3] - row[2] for row in tr.links if row[3] >= 0} >= {0, 3}
