"""Chapter 2 (docs/controllers.md §2.9), every assertion from the trace.

Scenario A: L -> F (one follower). Scenario B, a V-shaped tree with a disturbance at 30 s:

        L
      /   \\
    F1     F2
    /        \\
  F3          F4
"""

from __future__ import annotations

import numpy as np
import pytest

from formation.observe.metrics import follower_summary, settling_time

FOLLOWERS = ("F1", "F2", "F3", "F4")
BIO3 = [f"robots.{f}.controller.law=agents.leader_follower:Bio3Backstepping" for f in FOLLOWERS]


def window(tr, lo: float, hi: float):  # type: ignore[no-untyped-def]
    return (tr.t >= lo) & (tr.t <= hi)


def within(x: float, target: float, rel: float) -> bool:
    return abs(x - target) <= rel * target


def test_scenario_a_naive_law_keeps_an_error_in_turns_and_2_25_does_not(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, naive = run_scenario("ch2_pair_naive")
    _, aux = run_scenario("ch2_pair")
    jn, ja = naive.column("F"), aux.column("F")
    en, ea = naive.telemetry["e_norm"][:, jn], aux.telemetry["e_norm"][:, ja]
    # initial commands of the table
    assert np.allclose(naive.command[0, jn], (1.63, -0.96), atol=0.01)
    assert np.allclose(aux.command[0, ja], (1.69, -0.68), atol=0.01)
    # straight part: (2.25) settles in 4.8 s, (2.16) not by 10 s; both converge on a straight line
    assert within(settling_time(aux.t[aux.t < 10], ea[aux.t < 10], 0.02), 4.8, 0.05)
    assert en[naive.t < 10][-1] > 0.02
    # turns: about 0.64 m (left) and 0.33 m (right) for (2.16); zero for (2.25)
    assert en[window(naive, 30, 38)].max() == pytest.approx(0.64, abs=0.03)
    assert en[window(naive, 60, 70)].max() == pytest.approx(0.33, abs=0.03)
    assert ea[window(aux, 30, 38)].max() < 1e-3 and ea[window(aux, 60, 70)].max() < 1e-6
    for lo, hi in ((30, 38), (60, 70)):  # the steady parts of the two turns
        assert np.abs(aux.telemetry["L_err"][window(aux, lo, hi), ja]).max() < 1e-3
        assert np.abs(aux.telemetry["psi_err"][window(aux, lo, hi), ja]).max() < 1e-3
    assert np.abs(naive.telemetry["L_err"][window(naive, 60, 70), jn]).max() == pytest.approx(
        0.31, abs=0.02
    )
    assert np.abs(naive.telemetry["psi_err"][window(naive, 30, 38), jn]).max() == pytest.approx(
        0.42, abs=0.02
    )
    # w^d of (2.25) converges to the leader's w after each turn transient
    wl = aux.state[:, aux.column("L"), 4]
    dw = np.abs(aux.telemetry["w_d"][:, ja] - wl)
    assert dw[window(aux, 30, 38)].max() == pytest.approx(3e-2, abs=1e-2)
    assert dw[window(aux, 60, 70)].max() < 1e-9
    theta_gap = (
        aux.telemetry["theta_d"][aux.t == 38.0, ja] - aux.state[aux.t == 38.0, aux.column("L"), 2]
    )
    assert theta_gap[0] == pytest.approx(-0.731, abs=0.01)


def test_scenario_b_backstepping_jumps_bio_starts_at_zero(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, bs = run_scenario("ch2_five_backstepping")
    _, bio = run_scenario("ch2_five")
    _, b3 = run_scenario("ch2_five", BIO3)
    cols = [bs.column(f) for f in FOLLOWERS]
    # the followers of the leader (at rest) jump at t = 0 exactly as in the table
    assert np.allclose(bs.command[0, cols[:2], 0], (-0.22, -1.14), atol=0.01)
    assert np.allclose(bs.command[0, cols[:2], 1], (-0.96, 0.59), atol=0.01)
    # the cascaded F3 sees F1's velocity one tick later (measured, held): its jump of about 7.9
    # rad/s comes at the first tick of motion
    w3 = np.abs(bs.command[:, bs.column("F3"), 1])
    assert w3.max() == pytest.approx(7.91, rel=0.02) and int(np.argmax(w3)) <= 2
    # bio-inspired: exactly zero at t = 0, smaller peaks
    for tr in (bio, b3):
        assert np.all(tr.command[0, cols] == 0.0)
    assert np.abs(bio.command[:, bio.column("F3"), 1]).max() == pytest.approx(5.49, rel=0.05)
    assert np.abs(b3.command[:, b3.column("F3"), 1]).max() == pytest.approx(2.67, rel=0.05)


def test_scenario_b_disturbance_jumps(run_scenario) -> None:  # type: ignore[no-untyped-def]
    _, bs = run_scenario("ch2_five_backstepping")
    _, bio = run_scenario("ch2_five")
    _, b3 = run_scenario("ch2_five", BIO3)
    k = 3000
    for tr in (bs, bio, b3):
        assert [ev["k"] for ev in tr.events] == [k] and tr.events[0]["robot"] == "F1"
        j = tr.column("F1")
        assert tr.state[k, j, 0] - tr.state[k - 1, j, 0] == pytest.approx(
            0.4 + tr.state[k, j, 3] * 0.01 * np.cos(tr.state[k - 1, j, 2]), abs=0.01
        )
    j = bs.column("F1")
    assert np.allclose(bs.command[k, j] - bs.command[k - 1, j], (0.13, 0.79), atol=0.02)
    j = bio.column("F1")
    d_bio = bio.command[k, j] - bio.command[k - 1, j]
    assert abs(d_bio[0]) < 1e-3 and d_bio[1] == pytest.approx(
        0.79, abs=0.02
    )  # delta v = 0 (neurons)
    j = b3.column("F1")
    assert np.abs(b3.command[k, j] - b3.command[k - 1, j]).max() < 1e-3  # bio3: no jump at all


TABLE = {
    "ch2_five_backstepping": (8.2, 8.6, 3.4, 7.7),
    "ch2_five": (8.5, 8.7, 5.9, 5.2),
    "bio3": (8.2, 8.7, 2.5, 7.8),
}
RECOVERY = {"ch2_five_backstepping": 7.2, "ch2_five": 7.5, "bio3": 7.2}


@pytest.mark.parametrize("case", list(TABLE))
def test_scenario_b_settling_and_recovery_times(run_scenario, case: str) -> None:  # type: ignore[no-untyped-def]
    _, tr = run_scenario("ch2_five", BIO3) if case == "bio3" else run_scenario(case)
    fs = follower_summary(tr)
    for f, target in zip(FOLLOWERS, TABLE[case]):
        assert within(fs[f]["settling_s<0.02"], target, 0.15), (
            case,
            f,
            fs[f]["settling_s<0.02"],
            target,
        )
    assert within(fs["F1"]["recovery_s<0.02"], RECOVERY[case], 0.15)
    assert max(fs[f]["max_last_quarter_m"] for f in FOLLOWERS) < 1e-3  # 50-60 s: no error left
