"""The shunting neuron on its own: bounded, silent without input, monotone, exact under hold."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.neuro import Shunting

pos = st.floats(0.1, 20.0)
inputs = st.floats(-50.0, 50.0)


@settings(max_examples=300)
@given(pos, pos, pos, st.lists(inputs, min_size=1, max_size=50), st.floats(1e-4, 1.0))
def test_state_stays_within_minus_d_and_b(
    a: float, b: float, d: float, es: list[float], h: float
) -> None:
    n = Shunting(a, b, d)
    v = 0.0
    for e in es:
        v = n.step(v, e, h)
        assert -d - 1e-12 <= v <= b + 1e-12


@given(pos, pos, pos, st.floats(1e-4, 10.0))
def test_zero_input_gives_zero_response(a: float, b: float, d: float, h: float) -> None:
    assert Shunting(a, b, d).step(0.0, 0.0, h) == 0.0


@settings(max_examples=300)
@given(pos, pos, pos, inputs, inputs, st.floats(-1, 1), st.floats(1e-3, 1.0))
def test_monotone_in_its_input(
    a: float, b: float, d: float, e1: float, e2: float, v0: float, h: float
) -> None:
    n = Shunting(a, b, d)
    v0 = v0 * min(b, d)
    lo, hi = sorted((e1, e2))
    assert n.step(v0, lo, h) <= n.step(v0, hi, h) + 1e-12


def test_exact_step_matches_a_fine_integration_of_the_ode() -> None:
    n = Shunting(5.0, 5.0, 5.0)
    for e in (-3.0, -0.2, 0.0, 0.7, 4.0):
        v = 0.3
        steps = 10000
        for _ in range(steps):  # RK4 on the derivative, h = 1e-5
            k1 = n.derivative(v, e)
            k2 = n.derivative(v + 0.5e-5 * k1, e)
            k3 = n.derivative(v + 0.5e-5 * k2, e)
            k4 = n.derivative(v + 1e-5 * k3, e)
            v += 1e-5 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        assert math.isclose(n.step(0.3, e, 0.1), v, rel_tol=1e-9, abs_tol=1e-12)


def test_with_b_equal_d_it_is_a_bounded_first_order_filter() -> None:
    n = Shunting(5.0, 5.0, 5.0)
    for v, e in ((0.2, 1.5), (-1.0, -2.0), (0.0, 0.3)):
        assert math.isclose(n.derivative(v, e), -(5.0 + abs(e)) * v + 5.0 * e)
