"""Chapter-2 geometry and laws as pure functions, checked against (2.2) itself."""

from __future__ import annotations

import math
import random

import pytest

from agents import NeighbourState, Observation, RobotState
from agents.leader_follower import (
    AuxState,
    Backstepping,
    BioBackstepping,
    NaiveBackstepping,
    auxiliary_rates,
    formation_errors,
)
from primitives import Held, wrap_angle
from primitives.integrate import rk4_unicycle

D = 0.2


def moved(s: RobotState, v: float, w: float, h: float) -> RobotState:
    x, y, th = rk4_unicycle((s.x_m, s.y_m, s.theta_rad), D, 0.0, h, 20, Held(v), Held(w))
    return RobotState(x, y, th, v, w)


def test_error_dynamics_2_13_match_finite_differences_of_2_2() -> None:
    rnd = random.Random(1)
    h = 1e-5
    for _ in range(200):
        L_d, psi_d = rnd.uniform(0.5, 2.0), rnd.uniform(-math.pi, math.pi)
        vi, wi, vj, wj = (
            rnd.uniform(-1, 1),
            rnd.uniform(-1, 1),
            rnd.uniform(-1, 1),
            rnd.uniform(-1, 1),
        )
        li = RobotState(rnd.uniform(-3, 3), rnd.uniform(-3, 3), rnd.uniform(-3, 3), vi, wi)
        fj = RobotState(rnd.uniform(-3, 3), rnd.uniform(-3, 3), rnd.uniform(-3, 3), vj, wj)
        e0 = formation_errors(li, fj, L_d, psi_d, D)
        e1 = formation_errors(moved(li, vi, wi, h), moved(fj, vj, wj, h), L_d, psi_d, D)
        th = e0.theta_ij
        dx = vi * math.cos(th) + wj * e0.y_je - vj - L_d * wi * math.sin(psi_d + th)
        dy = vi * math.sin(th) - wj * e0.x_je - D * wj + L_d * wi * math.cos(psi_d + th)
        assert (e1.x_je - e0.x_je) / h == pytest.approx(dx, abs=1e-4)
        assert (e1.y_je - e0.y_je) / h == pytest.approx(dy, abs=1e-4)


def test_separation_and_bearing_at_the_desired_posture() -> None:
    li = RobotState(1.0, 2.0, 0.4, 0.5, 0.1)
    L_d, psi_d = 1.5, 3 * math.pi / 4
    xd = li.x_m - D * math.cos(li.theta_rad) + L_d * math.cos(psi_d + li.theta_rad)
    yd = li.y_m - D * math.sin(li.theta_rad) + L_d * math.sin(psi_d + li.theta_rad)
    e = formation_errors(li, RobotState(xd, yd, -1.0, 0.0, 0.0), L_d, psi_d, D)
    assert math.hypot(e.x_je, e.y_je) < 1e-12
    assert e.L == pytest.approx(L_d) and wrap_angle(e.psi - psi_d) == pytest.approx(0.0, abs=1e-12)


def test_auxiliary_law_makes_the_axle_errors_a_unicycle_tracking_error() -> None:
    """With x_bar, y_bar of §2.6: dx_bar/dt = v^d cos(th) + w_j y_bar - v_j,
    dy_bar/dt = v^d sin(th) - w_j x_bar."""
    rnd = random.Random(2)
    h = 1e-5
    for _ in range(200):
        L_d, psi_d = rnd.uniform(0.5, 2.0), rnd.uniform(-math.pi, math.pi)
        li = RobotState(
            rnd.uniform(-3, 3),
            rnd.uniform(-3, 3),
            rnd.uniform(-3, 3),
            rnd.uniform(-1, 1),
            rnd.uniform(-1, 1),
        )
        fj = RobotState(
            rnd.uniform(-3, 3),
            rnd.uniform(-3, 3),
            rnd.uniform(-3, 3),
            rnd.uniform(-1, 1),
            rnd.uniform(-1, 1),
        )
        theta_d = rnd.uniform(-3, 3)
        v_d, w_d = auxiliary_rates(li, theta_d, L_d, psi_d, D)

        def bars(l: RobotState, f: RobotState, td: float) -> tuple[float, float, float]:
            e = formation_errors(l, f, L_d, psi_d, D)  # noqa: B023 - called in this iteration
            th = td - f.theta_rad
            return e.x_je - D * (math.cos(th) - 1), e.y_je - D * math.sin(th), th

        xb0, yb0, th0 = bars(li, fj, theta_d)
        xb1, yb1, _ = bars(
            moved(li, li.v_mps, li.w_radps, h),
            moved(fj, fj.v_mps, fj.w_radps, h),
            theta_d + h * w_d,
        )
        assert (xb1 - xb0) / h == pytest.approx(
            v_d * math.cos(th0) + fj.w_radps * yb0 - fj.v_mps, abs=2e-4
        )
        assert (yb1 - yb0) / h == pytest.approx(v_d * math.sin(th0) - fj.w_radps * xb0, abs=2e-4)


def obs_with_leader(leader: RobotState, own: RobotState) -> Observation:
    return Observation(0, 0.0, own, {"L": NeighbourState(leader, 0)})


def test_bio_inspired_command_is_zero_when_the_leader_is_at_rest() -> None:
    law = BioBackstepping("L", 1.5, 3 * math.pi / 4, D, 1.0, 4.0, 2.0, 0.01)
    _, out = law.update(
        law.init_state(RobotState(0, 0, 0, 0, 0)),
        obs_with_leader(RobotState(0, 0, 0, 0, 0), RobotState(-2, 1, 0.5, 0, 0)),
    )
    assert out.command == (0.0, 0.0)
    plain = Backstepping("L", 1.5, 3 * math.pi / 4, D, 1.0, 4.0, 2.0, 0.01)
    _, out2 = plain.update(
        plain.init_state(RobotState(0, 0, 0, 0, 0)),
        obs_with_leader(RobotState(0, 0, 0, 0, 0), RobotState(-2, 1, 0.5, 0, 0)),
    )
    assert out2.command != (0.0, 0.0)  # the conventional law jumps


def test_theta_d_starts_at_the_leader_heading_and_no_leader_means_standing_still() -> None:
    law = Backstepping("L", 1.5, 3 * math.pi / 4, D, 1.0, 4.0, 2.0, 0.01)
    st, out = law.update(
        AuxState(), obs_with_leader(RobotState(0, 0, 0.3, 0.0, 0.0), RobotState(-2, 1, 0.5, 0, 0))
    )
    assert out.telemetry["theta_d"] == 0.3 and st.theta_d == pytest.approx(0.3)
    st2, out2 = law.update(AuxState(), Observation(0, 0.0, RobotState(0, 0, 0, 0, 0), {}))
    assert out2.command == (0.0, 0.0) and st2.theta_d is None
    naive = NaiveBackstepping("L", 1.5, 3 * math.pi / 4, D, 1.0, 4.0, 2.0, 0.01)
    assert naive.update(None, Observation(0, 0.0, RobotState(0, 0, 0, 0, 0), {}))[1].command == (
        0.0,
        0.0,
    )
