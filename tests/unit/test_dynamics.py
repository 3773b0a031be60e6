"""The dynamic model of §4.2: energy, skew symmetry, linear parametrisation."""

from __future__ import annotations

import random

import numpy as np
import pytest

from agents.torque import regressor, wheel_torques
from plant.dynamics import DynamicParams, dynamic, kinetic_energy
from primitives import integrate

P = DynamicParams(m=10.0, I0=5.0, r=0.05, R=0.5, d=0.2)


def test_kinetic_energy_is_constant_without_torque_and_friction() -> None:
    s: tuple[float, ...] = (0.0, 0.0, 0.3, 0.8, -0.6)
    e0 = kinetic_energy(P, s[3], s[4])
    for k in range(2000):
        s = integrate(dynamic(P, 0.0, 0.0), k * 1e-3, s, 1e-3, 1)
    assert kinetic_energy(P, s[3], s[4]) == pytest.approx(e0, rel=1e-9)
    assert (s[3], s[4]) != pytest.approx((0.8, -0.6))  # the velocities did change (coupling m d w)


def test_v_bar_is_skew_symmetric_and_bounded() -> None:
    rnd = random.Random(0)
    for _ in range(100):
        w = rnd.uniform(-5, 5)
        Vb = np.array([[0.0, -P.m * P.d * w], [P.m * P.d * w, 0.0]])
        assert np.allclose(Vb, -Vb.T)  # so dM/dt - 2 V_bar is skew (M_bar is constant)
        assert np.linalg.norm(Vb, 2) <= P.m * P.d * abs(w) + 1e-12


def test_linear_parametrisation() -> None:
    rnd = random.Random(1)
    theta = np.array([P.m, P.I0, P.m * P.d])
    for _ in range(100):
        a = (rnd.uniform(-3, 3), rnd.uniform(-3, 3))
        b = (rnd.uniform(-3, 3), rnd.uniform(-3, 3))
        w = rnd.uniform(-3, 3)
        lhs = np.diag([P.m, P.I0]) @ np.array(a) + np.array(
            [[0, -P.m * P.d * w], [P.m * P.d * w, 0]]
        ) @ np.array(b)
        assert np.allclose(np.array(regressor(a, b, w)) @ theta, lhs)


def test_wheel_torques_invert_b_bar() -> None:
    tr, tl = wheel_torques((3.0, -1.5), P.r, P.R)
    assert (tr + tl) / P.r == pytest.approx(3.0) and P.R * (tr - tl) / P.r == pytest.approx(-1.5)
