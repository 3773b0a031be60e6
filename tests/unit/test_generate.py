"""``formation generate``: a scenario of many robots written as JSON that loads as it is, its
flags' problems all said at once; and messages about a large formation's robots stay short."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import pytest

from formation.cli import run as main
from formation.experiments.generate import ring_scenario
from formation.run.manifest import exit_codes
from plant.participants import absent
from primitives.errors import ScenarioError
from scenarios import load_scenario, scenario_from_dict
from scenarios.checker import robot_names
from scenarios.graph import shown, spectra


def test_a_ring_of_a_thousand_is_written_as_the_generator_makes_it(tmp_path: Path) -> None:
    out = tmp_path / "ring.json"
    args = ["generate", "ring", "1000", "--no-chords", "--pinned", "r1,r501", "--out", str(out)]
    assert main(args) == 0
    data = json.loads(out.read_text())
    assert data == ring_scenario(1000, chords=False, pinned=[0, 500])
    s = load_scenario(out)
    assert len(s.robots) == 1000 and len(s.graph.edges) == 1000
    assert list(s.graph.pinned) == ["r1", "r501"]


def test_a_geometric_graph_has_its_mean_degree(tmp_path: Path) -> None:
    out = tmp_path / "geo.json"
    assert main(["generate", "geometric", "400", "--seed", "2", "--out", str(out)]) == 0
    s = load_scenario(out)
    assert len(s.robots) == 400
    assert 5.0 < 2 * len(s.graph.edges) / 400 < 7.0


def test_bad_flags_are_all_named_and_nothing_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ring.toml"
    args = ["generate", "ring", "2", "--pinned", "r0,x", "--seed", "3", "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "4 problems" in err
    for said in (
        "a ring needs at least 3 robots (got 2)",
        "--pinned r0,x: robots are r1 ... r2 (not r0, x)",
        "--mean-degree and --seed are for geometric graphs",
        "write a .json file",
    ):
        assert said in err
    assert not out.exists()
    args = ["generate", "geometric", "50", "--mean-degree", "nan", "--seed", "-1"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "2 problems" in err
    assert "--mean-degree must be a number > 0 (got nan)" in err
    assert "--seed must be >= 0 (got -1)" in err


def test_a_large_formation_s_robots_are_named_in_a_line() -> None:
    ids = [f"r{i + 1}" for i in range(1000)]
    assert robot_names(ids) == "r1, r2, r3, r4, r5, r6, r7, r8, ..., r1000 (1000 robots)"
    assert robot_names(ids[:9]) == ", ".join(ids[:9])
    data = ring_scenario(1000, duration_s=0.1)
    data["graph"]["pinned"] = ["r1", "r2000"]
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(data)
    assert "unknown robot 'r2000' (robots: r1, r2, r3, r4, r5, r6, r7, r8, ..., r1000" in str(
        err.value
    )
    assert len(str(err.value)) < 300


def test_who_a_large_start_waits_for_and_their_exit_codes_are_said_in_a_line() -> None:
    ids = [f"r{i + 1}" for i in range(200)]
    alive = {("agent", r) for r in ids[:60]} | {("reference", "reference")}
    ready = {("agent", r) for r in ids[:52]}
    text = absent(ids, alive, ready, has_reference=True)
    assert text == (
        "never appeared: robots r61, r62, r63, r64, r65, r66, r67, r68, ..., r200 (140 robots); "
        "present but waiting for their peers: robot r53, robot r54, robot r55, robot r56, "
        "robot r57, robot r58, robot r59, robot r60, reference"
    )
    # the scenario's order, not the strings' (r9 before r10), and the reference when it is absent
    assert absent(["r9", "r10"], set(), set(), True) == (
        "never appeared: robot r9, robot r10, reference"
    )
    codes = {"plant": 1, "reference": 1} | {f"agent-{r}": 1 for r in ids} | {"agent-r7": -9}
    assert exit_codes(codes) == (
        "plant 1; reference 1; agents r1, r2, r3, r4, r5, r6, r8, r9, ..., r200 (199 robots): 1; "
        "agent-r7 -9"
    )
    assert exit_codes({"plant": 1, "agent-r2": 1}) == "plant 1; agent-r2 1"


def test_a_large_formation_is_checked_in_a_few_lines(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Past 20 robots `check` prints the formation's size, the ends of its spectra and the
    verdict (a ring of 1,000 printed 31,000 lines); --resolved prints all of it."""
    out = tmp_path / "ring.json"
    assert main(["generate", "ring", "60", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["check", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{out}: 60 robots, 120 links, 20 pinned (`--resolved` prints it resolved)"
    s = load_scenario(out)
    sp = spectra(s.ids, s.graph.edges, s.graph.pinned)
    top = max(sp.h)
    for line, label, values in ((lines[1], "L:    ", sp.laplacian), (lines[2], "L + B:", sp.h)):
        ends = [shown(x, top) for x in (*values[:6], values[-1])]
        assert (
            line == f"eigenvalues of {label} " + " ".join(ends[:6]) + f" ... {ends[6]} (60 in all)"
        )
    assert lines[-1] == f"{out}: OK (60 robots, 500 ticks of 0.01 s)"
    assert len(lines) == 5
    assert main(["check", str(out), "--resolved"]) == 0
    full = capsys.readouterr().out
    assert '"id": "r60"' in full and len(full.splitlines()[-4].split()) == 3 + 60


def test_the_views_name_a_few_robots_of_a_large_formation_spread_round_it() -> None:
    """Views named every pinned robot past 20, and the generator's ring pins every third: 334
    names over a ring of 1,000. Now at most 8, the pinned ones evenly chosen (every robot where
    none is pinned); a small formation names all."""
    from formation.observe.layout import NAMED_AT_MOST, RunLayout

    def named(data: dict) -> list[str]:  # type: ignore[type-arg]
        return RunLayout.of({"scenario": scenario_from_dict(data).to_dict()}).named

    assert named(ring_scenario(6)) == [f"r{i}" for i in range(1, 7)]
    assert named(ring_scenario(60, pinned=[0, 30])) == ["r1", "r31"]
    big = named(ring_scenario(1000))
    assert len(big) == NAMED_AT_MOST == 8
    index = [int(r[1:]) - 1 for r in big]
    assert all(i % 3 == 0 for i in index) and index[0] == 0  # (pinned: every third, from r1)
    assert all(abs(b - a - 1000 / 8) <= 3 for a, b in itertools.pairwise(index))
    ring = RunLayout.of({"scenario": scenario_from_dict(ring_scenario(100)).to_dict()})
    free = dataclasses.replace(ring, pinned=[])  # (a large leader-follower formation's graph)
    assert free.named == [f"r{1 + int(i * 12.5)}" for i in range(8)]
