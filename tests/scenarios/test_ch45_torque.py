"""Chapters 4 and 5 (docs/controllers.md §4.4, §5.4): the ch. 3 formation with robot dynamics,
adaptive (4.3), robust adaptive (5.44) and neural-network (5.60) torque control. From traces."""

from __future__ import annotations

import numpy as np
import pytest

from formation.observe.metrics import consensus_errors, settling_time, velocity_error

TRUE = {"m": 10.0, "I0": 5.0, "md": 2.0}


def within(x: float, target: float, rel: float = 0.15) -> bool:
    return abs(x - target) <= rel * target


def check(
    tr,
    ut_settle: float,
    ut_late: tuple[float, float],
    pattern_settle: float,
    pattern_late: float,
    heading_late: float,
    peak: float,
):  # type: ignore[no-untyped-def]
    t = tr.t
    late = t > 20
    ut = velocity_error(tr)
    assert within(settling_time(t, ut, 0.01), ut_settle), settling_time(t, ut, 0.01)
    assert np.abs(tr.telemetry["ut_v"][late]).max() <= ut_late[0] * 1.15
    assert np.abs(tr.telemetry["ut_w"][late]).max() <= ut_late[1] * 1.15
    e = consensus_errors(tr)
    assert within(settling_time(t, e["pattern_m"], 0.02), pattern_settle)
    assert e["pattern_m"][late].max() <= pattern_late * 1.15
    assert e["heading_rad"][late].max() <= heading_late * 1.15
    assert np.isfinite(tr.command).all()
    assert np.abs(tr.command).max() <= peak * 1.15


def test_adaptive_computed_torque_4_4(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch4_adaptive")
    check(tr, 24.9, (1.5e-3, 1.5e-2), 13.5, 6e-3, 1e-3, 10.0)
    assert np.abs(tr.command[tr.t > 5]).max() < 0.02  # torque peaks at t ~ 0, then tiny
    assert consensus_errors(tr)["turn_rate_radps"][tr.t > 20].max() <= 4e-4 * 1.15
    # no persistent excitation: the estimates do not converge to the truth (spec: 4.06, 5.25, -0.01)
    end = [tr.telemetry[k][-1].mean() for k in ("m_hat", "I0_hat", "md_hat")]
    assert end == pytest.approx([4.06, 5.25, -0.01], abs=0.05)


def test_adaptive_law_lyapunov_function_is_non_increasing_and_estimates_stay_in_the_box(
    run_scenario,
) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch4_adaptive")
    tel = tr.telemetry
    gamma = 2.0
    V = 0.5 * (TRUE["m"] * tel["ut_v"] ** 2 + TRUE["I0"] * tel["ut_w"] ** 2) + 0.5 / gamma * (
        (tel["m_hat"] - TRUE["m"]) ** 2
        + (tel["I0_hat"] - TRUE["I0"]) ** 2
        + (tel["md_hat"] - TRUE["md"]) ** 2
    )
    rises = np.diff(V, axis=0)
    assert (rises <= 1e-5 * V[0]).all()  # non-increasing up to the hold's O(dt^2)
    assert (V[-1] < V[0]).all()
    kinetic = 0.5 * (TRUE["m"] * tel["ut_v"] ** 2 + TRUE["I0"] * tel["ut_w"] ** 2)
    assert (
        kinetic[-1].max() < 1e-3 * kinetic[0].max()
    )  # u~ -> 0; the estimate error need not (no PE)
    for k, lo, hi in (("m_hat", 1, 50), ("I0_hat", 0.5, 20), ("md_hat", -5, 5)):
        assert tel[k].min() >= lo and tel[k].max() <= hi


def test_robust_adaptive_5_44(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch5_robust")
    check(tr, 2.9, (7.7e-3, 7.4e-3), 13.8, 1.3e-2, 8e-4, 11.0)


def test_neural_network_5_60(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch5_nn")
    check(tr, 5.9, (4.0e-3, 2.7e-3 * 1.1), 14.8, 4.9e-3, 1.2e-3, 21.0)
    assert np.abs(tr.command[tr.t > 5]).max() < 0.1
    assert np.isfinite(tr.telemetry["W_norm"]).all() and tr.telemetry["W_norm"].max() <= 100.0 * (
        1 + 1e-12
    )  # projected


def test_no_true_parameter_reaches_an_agent() -> None:
    from agents import AgentNode
    from bus import InMemoryBus
    from formation.run.inprocess import make_plant
    from scenarios import load_scenario
    from scenarios.schema import PLANT_ONLY_PARAMS

    s = load_scenario("ch5_robust", ["time.duration_s=0.01"])
    agent = AgentNode(s, "r1", "run", "p")
    assert not any(k in PLANT_ONLY_PARAMS for r in agent.scenario.robots for k in r.params)
    law = agent.law.law  # (the law itself, inside what calls it)
    assert "mass_kg" not in repr(law) and "10.0" not in repr(law.theta0)
    # and nothing on the wire: every payload the agent receives, decoded, is state only
    import tempfile
    from pathlib import Path

    bus = InMemoryBus()
    seen: list[bytes] = []
    with tempfile.TemporaryDirectory() as tmp:
        plant = make_plant(s, "run", "p", Path(tmp), None)
        ep = bus.endpoint("spy")
        ep.subscribe(agent.keys.measurement("r1"), lambda k, b: seen.append(b))
        nodes = [AgentNode(s, r, "run", "p") for r in s.ids]
        from agents import ReferenceNode

        nodes.append(ReferenceNode(s, "run", "p"))
        for n in (*nodes, plant):
            n.start(bus.endpoint(n.name))
        while bus.pump():
            pass
        plant.writer.close()
    import msgpack

    assert seen
    for b in seen:
        body = msgpack.unpackb(b)[5]
        assert body[0] == "r1" and len(body[1]) == 5  # (x, y, theta, v, w): no parameters
