"""The loader rejects bad scenarios with one error listing every problem."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from primitives import ScenarioError
from scenarios import load_scenario, scenario_from_dict, shipped_scenarios

BASE = Path(__file__).resolve().parents[2] / "scenarios" / "ch3_consensus.toml"


def write_variant(tmp_path: Path, old: str, new: str) -> Path:
    text = BASE.read_text()
    assert old in text, old
    p = tmp_path / "variant.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def problems_of(path: Path | str, overrides: tuple[str, ...] = ()) -> tuple[str, ...]:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides)
    return info.value.problems


def test_every_shipped_scenario_loads() -> None:
    names = [p.name for p in shipped_scenarios()]
    assert "ch3_consensus.toml" in names
    for p in shipped_scenarios():
        s = load_scenario(p)
        assert s.time.ticks > 0 and s.robots


def test_default_scenario_is_chapter_3() -> None:
    s = load_scenario()
    assert s.name == "ch3_consensus"
    assert len(s.robots) == 6 and s.graph.pinned == ("r1", "r4")


def test_unknown_key_is_named(tmp_path: Path) -> None:
    p = write_variant(tmp_path, "substeps = 1", "substeps = 1\nsubstep = 2")
    probs = problems_of(p)
    assert any(x.startswith("time.substep: unknown key") for x in probs), probs


def test_nonpositive_dt(tmp_path: Path) -> None:
    p = write_variant(tmp_path, "dt_s = 0.01", "dt_s = -0.01")
    assert any(x.startswith("time.dt_s: must be > 0") for x in problems_of(p))
    p = write_variant(tmp_path, "dt_s = 0.01", "dt_s = 0")
    assert any(x.startswith("time.dt_s: must be > 0") for x in problems_of(p))


def test_edge_to_missing_robot(tmp_path: Path) -> None:
    p = write_variant(tmp_path, '["r5", "r6"],', '["r5", "r6"], ["r6", "r9"],')
    probs = problems_of(p)
    assert any("graph.edges[9]: unknown robot 'r9'" in x for x in probs), probs


def test_disconnected_graph(tmp_path: Path) -> None:
    p = write_variant(tmp_path, '["r1", "r6"], ', "")
    p2 = tmp_path / "v2.toml"
    p2.write_text(p.read_text().replace('["r5", "r6"],', ""))
    probs = problems_of(p2)
    assert any("no pinned robot in the component {r6}" in x for x in probs), probs


def test_a_graph_in_pinned_parts_is_accepted_with_a_note() -> None:
    """Each component holds a pinned robot: L + B is positive definite, the theory allows it."""
    s = load_scenario(
        "ch3_consensus", ['graph.edges=[["r1","r2"],["r2","r3"],["r4","r5"],["r5","r6"]]']
    )
    note = (
        "graph.edges: the graph has 2 components ({r1, r2, r3}; {r4, r5, r6}), each with a "
        "pinned robot: each forms its part of the pattern around the reference on its own"
    )
    assert s.notes == (note,)
    # without a reference (leader-follower) a graph in parts stays an error
    assert any(
        "graph is not connected" in x
        for x in problems_of("ch2_five", ('graph.edges=[["L","F1"],["F2","F3"]]',))
    )


def test_no_pinned_robot(tmp_path: Path) -> None:
    p = write_variant(tmp_path, 'pinned = ["r1", "r4"]', "pinned = []")
    probs = problems_of(p)
    assert any(x.startswith("graph.pinned: no robot is pinned") for x in probs), probs


def test_wrong_type(tmp_path: Path) -> None:
    p = write_variant(tmp_path, "duration_s = 60.0", 'duration_s = "long"')
    probs = problems_of(p)
    assert any(x.startswith("time.duration_s: must be a number (got str") for x in probs), probs


def test_every_problem_at_once(tmp_path: Path) -> None:
    text = BASE.read_text()
    text = text.replace("dt_s = 0.01", "dt_s = -1").replace("alpha = 1.0", "alpha = 1.0\ngamma = 3")
    text = text.replace('pinned = ["r1", "r4"]', 'pinned = ["r1", "r77"]')
    p = tmp_path / "many.toml"
    p.write_text(text)
    probs = problems_of(p)
    joined = "\n".join(probs)
    assert "time.dt_s: must be > 0" in joined
    assert "controller.gamma: unknown parameter" in joined
    assert "graph.pinned: unknown robot 'r77'" in joined
    assert len(probs) == 3  # gamma once, under the key of [controller] where it was written


def test_message_names_the_file(tmp_path: Path) -> None:
    p = write_variant(tmp_path, "dt_s = 0.01", "dt_s = -1")
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert str(p) in str(info.value)


def test_not_toml(tmp_path: Path) -> None:
    p = tmp_path / "x.toml"
    p.write_text("this is = = not toml")
    assert any("not valid TOML" in x for x in problems_of(p))


def test_missing_file() -> None:
    assert problems_of("/nonexistent/nope.toml") == ("no such file '/nonexistent/nope.toml'",)
    (named,) = problems_of("ch3_consensu")
    assert "no shipped scenario named 'ch3_consensu'" in named and "ch3_consensus," in named


def test_what_is_not_a_scenario_file_is_named(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    assert problems_of(fifo) == (f"{str(fifo)!r} is not a regular file",)  # (and it does not hang)
    latin = tmp_path / "latin.toml"
    latin.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    assert problems_of(latin) == ("not UTF-8 text: byte 0xe9 at offset 11",)
    huge = tmp_path / "huge.toml"
    with huge.open("wb") as f:
        f.truncate(17 * 2**20)
    assert problems_of(huge) == ("the file is 17 MiB: scenario files above 16 MiB are refused",)


def test_a_thousand_problems_are_counted_not_all_printed(tmp_path: Path) -> None:
    junk = "".join(f"unknown_{i} = 1\n" for i in range(1000))
    p = tmp_path / "junk.toml"
    p.write_text(junk + BASE.read_text())
    with pytest.raises(ScenarioError) as info:
        load_scenario(p)
    assert len(info.value.problems) == 1000
    text = str(info.value)
    assert text.count("\n  - ") == 50 and "... and 950 more (the first 50 are shown)" in text


def test_a_typo_in_the_default_controller_is_reported_once_under_its_key() -> None:
    assert problems_of("ch3_consensus", ("controller.alpa=2",)) == (
        "controller.alpa: unknown parameter of agents.laws:SmoothConsensus (allowed: alpha)",
    )
    (own,) = problems_of("ch3_consensus", ("robots.r2.controller.alpa=2",))
    assert own.startswith("robots.r2.controller.alpa: unknown parameter")


def test_runs_of_absurd_length() -> None:
    assert problems_of("ch3_consensus", ("time.duration_s=1e12",)) == (
        "time: 1e+14 ticks (duration_s / dt_s): at most 1e+10",
    )
    s = load_scenario("ch3_consensus", ["time.duration_s=1e6"])
    assert s.notes == ("time: 1e+08 ticks: about 2.78 hours at 10,000 ticks/s",)


def test_a_run_directory_does_not_shadow_a_shipped_scenario(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run of ch3_consensus writes ./ch3_consensus/ (as in a container's /runs): the name still
    means the shipped scenario."""
    (tmp_path / "ch3_consensus").mkdir()
    monkeypatch.chdir(tmp_path)
    assert load_scenario("ch3_consensus").name == "ch3_consensus"


def test_set_override_applies() -> None:
    s = load_scenario(
        "ch3_consensus",
        ["controller.alpha=2", "time.duration_s=5", "robots.r2.initial=[0.0, 0.0, 0.5]"],
    )
    assert all(r.controller.params["alpha"] == 2.0 for r in s.robots)
    assert s.time.ticks == 500
    assert s.robot("r2").initial == (0.0, 0.0, 0.5)


def test_bad_set_overrides_are_all_reported() -> None:
    probs = problems_of(
        "ch3_consensus",
        ("time.dt_s=-3", "nokey", "robots.r42.initial=[0,0,0]", "controller.alpha=fast"),
    )
    joined = "\n".join(probs)
    assert "time.dt_s: must be > 0" in joined
    assert "--set 'nokey': expected dotted.key=value" in joined
    assert "--set robots.r42.initial: no robot 'r42'" in joined
    assert "controller.alpha: must be a number (got str 'fast')" in joined


def test_set_unknown_key_is_rejected() -> None:
    probs = problems_of("ch3_consensus", ("time.dtt=0.1",))
    assert any(x.startswith("time.dtt: unknown key") for x in probs)


def test_unknown_law() -> None:
    probs = problems_of("ch3_consensus", ("controller.law=agents.laws:Nope",))
    assert any("cannot load 'agents.laws:Nope'" in x for x in probs)


def test_resolved_dict_round_trips() -> None:
    s = load_scenario("ch3_consensus")
    again = scenario_from_dict(s.to_dict())
    assert again.to_dict() == s.to_dict()


def test_check_command_prints_spectra_or_problems(tmp_path: Path) -> None:
    ok = subprocess.run(
        [sys.executable, "-m", "formation", "check", "ch3_consensus"],
        capture_output=True,
        text=True,
    )
    assert ok.returncode == 0, ok.stderr
    assert "lambda_min(L + B) = 0.2679" in ok.stdout
    p = write_variant(tmp_path, "dt_s = 0.01", "dt_s = 0")
    bad = subprocess.run(
        [sys.executable, "-m", "formation", "check", str(p), "--set", "controller.alpha=x"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2
    assert (
        "time.dt_s: must be > 0" in bad.stderr
        and "controller.alpha: must be a number" in bad.stderr
    )


def test_events_are_validated_all_at_once() -> None:
    probs = problems_of(
        "ch2_five",
        (
            (
                "events=[{kind = 'displace', at_s = 30.005, robot = 'F1'}, {kind = 'teleport', "
                "at_s = 1.0, robot = 'F1'},"
                " {kind = 'displace', at_s = 99.0, robot = 'F9', dz_m = 1.0}]"
            ),
        ),
    )
    joined = "\n".join(probs)
    assert "events[0].at_s: must fall on a tick of dt_s = 0.01 s (got 30.005 s" in joined
    assert (
        "events[1].kind: must be one of displace, cut_link, bias_sensor, freeze_sensor, kill_agent "
        "(got 'teleport')" in joined
    )
    assert "events[2].robot: unknown robot 'F9'" in joined
    assert "events[2].at_s: is after the end of the run" in joined
    assert "events[2].dz_m: unknown key" in joined


def test_follower_must_follow_a_neighbour() -> None:
    probs = problems_of(
        "ch2_five", ("robots.F3.controller.leader=F2", "robots.F4.controller.leader=F4")
    )
    joined = "\n".join(probs)
    assert (
        "robots.F3.controller: leader 'F2' is not a graph neighbour of F3 (add the edge)" in joined
    )
    assert "robots.F4.controller: a robot cannot follow itself" in joined


def test_profile_parameters_are_checked() -> None:
    probs = problems_of("ch2_pair", ("robots.L.controller.v={profile = 'exp_rise', final = 1.0}",))
    assert any("robots.L.controller.v.tau_s: is required" in p for p in probs), probs


def test_network_section_problems_all_at_once() -> None:
    probs = problems_of(
        "ch3_consensus",
        (
            "network.delay={model='uniform', max_ticks=-1}",
            "network.loss=1.5",
            "network.missing=skip",
            "network.links=[{from='r1', to='r9', delay_s=0.015}]",
            "network.jitter=3",
        ),
    )
    joined = "\n".join(probs)
    assert "network.delay: max_ticks: must be a whole number of ticks >= 0 (got -1)" in joined
    assert "network.loss: must be a probability in [0, 1] (got 1.5)" in joined
    assert "network.missing: must be one of hold, drop (got 'skip')" in joined
    assert "network.links[0].to: unknown participant 'r9'" in joined
    assert "network.links[0].delay_s: must fall on a tick of dt_s = 0.01 s" in joined
    assert "network.jitter: unknown key" in joined


def test_controller_outages_are_validated_all_at_once() -> None:
    probs = problems_of(
        "ch3_consensus",
        (
            (
                "events=[{kind='kill_agent', at_s=0.0, robot='r1'}, {kind='kill_agent', at_s=5.0, "
                "until_s=5.0, robot='r3', policy='coast'},"
                " {kind='kill_agent', at_s=10.0, until_s=20.0, robot='r2'}, {kind='kill_agent', "
                "at_s=15.0, until_s=25.0, robot='r5'},"
                " {kind='kill_agent', at_s=30.0, until_s=90.0, robot='r6', from='r1'}]"
            ),
        ),
    )
    joined = "\n".join(probs)
    assert "events[0].at_s: must be after the start" in joined
    assert "events[1].until_s: the restart must come after the kill" in joined
    assert "events[1].policy: must be one of zero, hold (got 'coast')" in joined
    assert (
        "events[3]: controller outage overlaps that of events[2] (neighbours r2 and r5)" in joined
    )
    assert "events[4].until_s: is after the end of the run" in joined
    assert "events[4].from: unknown key" in joined


def test_free_running_rejects_what_needs_lockstep() -> None:
    probs = problems_of(
        "ch3_consensus",
        ("run.clock=wall", "network.delay=2", "events=[{kind='kill_agent', at_s=1.0, robot='r1'}]"),
    )
    joined = "\n".join(probs)
    assert "network: simulated network effects need run.clock = 'lockstep'" in joined
    assert "events[0].kind: kill_agent needs run.clock = 'lockstep'" in joined
    assert any(
        "run.clock: must be one of lockstep, paced, wall" in p
        for p in problems_of("ch3_consensus", ("run.clock=fast",))
    )


def test_free_running_is_for_real_processes() -> None:
    from formation import run_inprocess
    from primitives import ScenarioError

    with pytest.raises(ScenarioError, match="needs real processes"):
        run_inprocess(load_scenario("ch3_consensus", ["run.clock=wall", "time.duration_s=1"]))


def test_ids_are_a_safe_stated_character_set() -> None:
    """Ids become zenoh key segments and file names: what cannot be seen is shown escaped."""
    for bad, shown in (("r\u00f6", "r\\xf6"), ("r3\u200b", "r3\\u200b"), ("a/b", "a/b")):
        probs = problems_of("ch3_consensus", (f'robots.r3.id="{bad}"',))
        assert (
            f"robots[2].id: '{shown}': ids are zenoh key segments and file names: use 1 to 32 of "
            "A-Z, a-z, 0-9, '_' and '-'"
        ) in probs, probs


def test_a_law_that_cannot_load_does_not_hide_a_bad_gain() -> None:
    probs = problems_of("ch3_consensus", ('controller.law="nope:X"', "controller.alpha=inf"))
    assert probs == (
        "controller.law: cannot load 'nope:X': No module named 'nope'",
        "controller.alpha: must be finite (got inf)",
    )


DRAWN = Path(__file__).resolve().parents[2] / "examples" / "ch3_drawn.toml"


def test_initial_poses_drawn_from_the_seed_are_the_thesis_draw_and_change_with_it() -> None:
    """examples/ch3_drawn.toml draws chapter 3's poses as the thesis did: seed 3 gives exactly
    the poses written out in ch3_consensus.toml; another seed others, reproducibly."""
    written = load_scenario("ch3_consensus")
    drawn = load_scenario(DRAWN)
    assert [r.initial for r in drawn.robots] == [r.initial for r in written.robots]
    four = [r.initial for r in load_scenario(DRAWN, ["seed=4"]).robots]
    assert four == [r.initial for r in load_scenario(DRAWN, ["seed=4"]).robots]
    assert four != [r.initial for r in drawn.robots]
    for x, y, th in four:
        assert -4 <= x <= 0 and -3 <= y <= 3 and abs(th) <= 1.0471975511965976
    mine = [r for r in load_scenario(DRAWN, ["robots.r2.initial=[9.0, 9.0, 0.0]"]).robots]
    assert mine[1].initial == (9.0, 9.0, 0.0)  # a robot's own pose wins; the others are drawn
    around = load_scenario(
        DRAWN,
        ['initial={around = "slots", spread_m = 0.25, spread_rad = 0.1}', "seed=7"],
    )
    for r in around.robots:
        assert r.offset is not None
        assert abs(r.initial[0] - r.offset[0]) <= 0.25 and abs(r.initial[1] - r.offset[1]) <= 0.25
        assert abs(r.initial[2]) <= 0.1


def test_a_bad_initial_table_names_every_problem() -> None:
    with pytest.raises(ScenarioError) as exc:
        load_scenario(DRAWN, ["initial={x = [1.0, 0.0], y = [0.0], spread_m = 1.0}"])
    got = "\n".join(exc.value.problems)
    assert "initial: give either ranges (x, y, theta) or around = 'slots'" in got
    with pytest.raises(ScenarioError) as exc:
        load_scenario(DRAWN, ["initial={x = [1.0, 0.0], y = [0.0]}"])
    got = "\n".join(exc.value.problems)
    assert "initial.x: must be [lo, hi] with lo <= hi" in got
    assert "initial.y: must be a list of 2 numbers" in got
    assert "initial.theta: is required" in got
    import tomllib

    from scenarios.loader import build_scenario

    raw = tomllib.loads(DRAWN.read_text())
    del raw["reference"], raw["graph"]["pinned"]
    raw["initial"] = {"around": "slots", "spread_m": 1.0}
    with pytest.raises(ScenarioError) as exc:
        build_scenario(raw)
    assert "initial.around: 'slots' needs a [reference]" in "\n".join(exc.value.problems)


def test_the_sweep_says_when_seeds_change_nothing(
    tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    from formation import run_sweep
    from formation.experiments.sweep import what_the_seed_drives

    assert what_the_seed_drives(load_scenario("ch3_consensus")) == []
    assert what_the_seed_drives(load_scenario(DRAWN)) == ["the initial poses ([initial])"]
    assert what_the_seed_drives(load_scenario("ch3_consensus", ["network.loss=0.1"])) == [
        "the network's delays and losses"
    ]
    assert what_the_seed_drives(load_scenario("ch5_nn")) == [
        "agents.torque:NeuralTorque's random draws"
    ]
    run_sweep("ch3_consensus", ["controller.alpha=1"], 2, tmp_path / "a", ["time.duration_s=0.1"])
    assert "nothing in this scenario depends on the seed" in capfd.readouterr().err
    res = run_sweep(DRAWN, ["controller.alpha=1"], 2, tmp_path / "b", ["time.duration_s=0.1"])
    assert "nothing in this scenario depends on the seed" not in capfd.readouterr().err
    assert res["rows"][0]["pattern_m_final"] != res["rows"][1]["pattern_m_final"]


def test_an_empty_robot_id_is_refused_by_the_id_rule() -> None:
    """An empty id passed check and in-process runs and crashed every process of the processes
    layout with a zenoh key error."""
    with pytest.raises(ScenarioError) as info:
        load_scenario("ch3_consensus", ['robots.r1.id=""'])
    assert "robots[0].id: is empty: ids are zenoh key segments and file names" in str(info.value)


@pytest.mark.parametrize("law", ["../../etc/passwd:X", "os.path:", "a b:c", "mod:1x", "m:"])
def test_a_law_s_name_is_checked_before_anything_is_imported(law: str) -> None:
    """A name that is not ``package.module:Name`` is refused under its key, nothing imported
    (it crashed check and run with a TypeError)."""
    import sys

    before = set(sys.modules)
    with pytest.raises(ScenarioError) as info:
        load_scenario("ch3_consensus", [f'controller.law="{law}"'])
    assert f"controller.law: {law!r} is not a law's name: give 'package.module:Name'" in str(
        info.value
    )
    assert set(sys.modules) == before
