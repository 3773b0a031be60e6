"""Scheduled faults (events): a cut link, a biased or frozen sensor. All in the trace."""

from __future__ import annotations

import numpy as np

from formation.observe.metrics import consensus_errors


def test_cut_link_loses_exactly_the_scheduled_messages_and_recovers(run_scenario) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='cut_link', at_s=10.0, until_s=15.0, robot='r2', from='r1'}]"
    _, tr = run_scenario("ch3_consensus", [ev, "time.duration_s=30"])
    rows = [r for r in tr.links if r[0] == "r2" and r[1] == "r1"]
    lost = [r[2] for r in rows if r[3] == -1]
    assert lost == list(range(1000, 1500))
    assert all(
        r[3] == r[2]
        for r in tr.links
        if not (r[0] == "r2" and r[1] == "r1" and 1000 <= r[2] < 1500)
    )
    assert [e["kind"] for e in tr.events] == ["cut_link"] and tr.events[0]["from"] == "r1"
    _, clean = run_scenario("ch3_consensus", ["time.duration_s=30"])
    assert tr.state[:1000].tobytes() == clean.state[:1000].tobytes()  # identical before the cut
    assert not np.array_equal(
        tr.state[1001:1500], clean.state[1001:1500]
    )  # r2 holds r1's last state
    e = consensus_errors(tr)["pattern_m"]
    assert e[-1] < 0.02 * 3  # the formation recovers after the link is restored


def test_a_biased_sensor_shifts_the_formation_and_the_trace_keeps_the_truth(run_scenario) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='bias_sensor', at_s=20.0, robot='r3', dx_m=0.5}]"
    _, tr = run_scenario("ch3_consensus", [ev, "time.duration_s=60"])
    _, clean = run_scenario("ch3_consensus", ["time.duration_s=60"])
    assert tr.state[:2000].tobytes() == clean.state[:2000].tobytes()
    j = tr.column("r3")
    # r3 believes it is 0.5 m further in x: its true position settles about 0.5 m short of its slot
    off = tr.state[-1, j, 0] - clean.state[-1, j, 0]
    assert -0.6 < off < -0.1
    assert (
        consensus_errors(tr)["pattern_m"][-1] > 0.05
    )  # the trace records the true (biased) formation


def test_a_frozen_sensor_repeats_its_last_reading(run_scenario) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='freeze_sensor', at_s=5.0, until_s=6.0, robot='r1'}]"
    _, tr = run_scenario("ch3_consensus", [ev, "time.duration_s=20"])
    _, clean = run_scenario("ch3_consensus", ["time.duration_s=20"])
    assert tr.state[:500].tobytes() == clean.state[:500].tobytes()
    assert not np.array_equal(tr.state[600], clean.state[600])  # r1 acted on stale readings
    assert consensus_errors(tr)["pattern_m"][-1] < 0.5


KILL_R3 = "events=[{kind='kill_agent', at_s=10.0, until_s=15.0, robot='r3'}]"


def test_a_killed_controller_stops_its_robot_and_a_restarted_one_rejoins(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch3_consensus", [KILL_R3, "time.duration_s=40"])
    _, clean = run_scenario("ch3_consensus", ["time.duration_s=40"])
    j = tr.column("r3")
    assert tr.state[:1001].tobytes() == clean.state[:1001].tobytes()  # identical up to the kill
    assert np.all(tr.command[1000:1500, j] == 0.0)  # policy "zero": the robot stands still
    assert np.all(
        tr.state[1000:1501, j, :3] == tr.state[1000, j, :3]
    )  # the pose stays where it was
    assert np.all(np.isnan(tr.telemetry["s_x"][1000:1500, j]))  # no controller, no telemetry
    assert not np.isnan(tr.telemetry["s_x"][1500, j])
    assert [(e["kind"], e["k"], e["robot"]) for e in tr.events] == [
        ("kill_agent", 1000, "r3"),
        ("rejoined", 1500, "r3"),
    ]
    nb = tr.column("r2")  # a neighbour of r3 held r3's last shared state: its commands differ
    assert not np.array_equal(tr.command[1001:1500, nb], clean.command[1001:1500, nb])
    e = consensus_errors(tr)["pattern_m"]
    assert e[1499] > 0.5  # the formation broke while r3 stood still
    assert e[-1] < 0.05  # and formed again after r3's controller came back


def test_hold_policy_and_a_controller_that_never_comes_back(run_scenario) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='kill_agent', at_s=5.0, robot='r6', policy='hold'}]"
    res, tr = run_scenario("ch3_consensus", [ev, "time.duration_s=8"])
    assert res.ok, res.error
    j = tr.column("r6")
    assert np.all(tr.command[500:, j] == tr.command[499, j])  # the last command, held to the end
    assert [e["kind"] for e in tr.events] == ["kill_agent"] and tr.events[0]["policy"] == "hold"


def test_a_restarted_pinned_controller_gets_the_reference_again(run_scenario) -> None:  # type: ignore[no-untyped-def]
    ev = "events=[{kind='kill_agent', at_s=3.0, until_s=4.0, robot='r1'}]"
    res, tr = run_scenario("ch3_consensus", [ev, "time.duration_s=30"])
    assert res.ok, res.error
    assert consensus_errors(tr)["centroid_m"][-1] < 0.05  # it tracks the virtual leader again
