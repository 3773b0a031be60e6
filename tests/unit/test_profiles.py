"""The velocity profiles (controllers.md §2.9) and the reference plan built on them."""

from __future__ import annotations

import math

import pytest

from agents.reference import ReferenceGenerator
from formation.curves import Curve, Held
from formation.integrate import rk4_unicycle
from scenarios.profiles import Profile, Step
from scenarios.schema import ReferenceSpec

PROFILES = {
    "constant": Profile("constant", {"value": 0.75}),
    "sinusoid": Profile("sinusoid", {"offset": 0.2, "amplitude": 0.5, "omega_radps": 0.3, "phase_rad": 0.4}),
    "exp_rise": Profile("exp_rise", {"final": 1.5, "tau_s": 2.0}),
    "steps": Profile("steps", {"base": 0.1}, (Step(2.0, 0.5, 1.0), Step(6.0, -0.3, 0.5))),
}
TIMES = [0.0, 0.01, 0.37, 1.0, 2.0, 5.5, 13.0, 60.0]


def closed_form(kind: str, t: float) -> float:
    if kind == "constant":
        return 0.75
    if kind == "sinusoid":
        return 0.2 + 0.5 * math.sin(0.3 * t + 0.4)
    if kind == "exp_rise":
        return 1.5 * (1.0 - math.exp(-t / 2.0))
    return 0.1 + 0.5 * (1 + math.tanh((t - 2.0) / 1.0)) / 2 - 0.3 * (1 + math.tanh((t - 6.0) / 0.5)) / 2


@pytest.mark.parametrize("kind", sorted(PROFILES))
def test_value_is_the_closed_form_and_derivative_its_slope(kind: str) -> None:
    p = PROFILES[kind]
    for t in TIMES:
        assert p.value(t) == pytest.approx(closed_form(kind, t), abs=1e-12)
        h = 1e-5
        slope = (closed_form(kind, t + h) - closed_form(kind, t - h)) / (2 * h)
        assert p.derivative(t) == pytest.approx(slope, abs=1e-7)
    assert all(abs(p.value(t)) <= p.bound() + 1e-12 for t in TIMES)


@pytest.mark.parametrize("kind", sorted(PROFILES))
def test_a_curve_is_its_profile_bit_for_bit(kind: str) -> None:
    """``Curve`` (its parameters read once into floats) and ``Profile`` (by name) are one formula."""
    p = PROFILES[kind]
    c = Curve(p.kind, p.params, p.steps)
    assert [c.value(t) for t in TIMES] == [p.value(t) for t in TIMES]
    assert [c.derivative(t) for t in TIMES] == [p.derivative(t) for t in TIMES]


def test_the_plan_is_the_one_step_at_a_time_integration_bit_for_bit() -> None:
    """The generator (chunks of ticks, its own copy of the profiles) gives exactly what
    stepping the unicycle one tick at a time gives, and its states carry the profiles' own values."""
    v, w = PROFILES["sinusoid"], PROFILES["steps"]
    cv, cw = Curve(v.kind, v.params, v.steps), Curve(w.kind, w.params, w.steps)
    spec = ReferenceSpec((0.5, -1.0, 0.3), v, w, 0.2)
    dt, substeps = 0.01, 2
    gen = ReferenceGenerator(spec, dt, substeps)
    x, y, th = 0.5, -1.0, 0.3
    for k in range(3 * gen.CHUNK + 5):  # (on the instance: compiled, CHUNK is an attribute)
        t = k * dt
        assert gen.state(k) == (x, y, th, v.value(t), w.value(t), v.derivative(t), w.derivative(t))
        x, y, th = rk4_unicycle(x, y, th, 0.2, t, dt, substeps, cv, cw)
    with pytest.raises(ValueError, match="after tick"):
        gen.state(0)


def test_a_held_input_is_its_level_at_every_time() -> None:
    h = Held(0.5)
    assert [h.value(t) for t in TIMES] == [0.5] * len(TIMES) and h.derivative(3.0) == 0.0
    h.level = -1.25
    assert h.value(0.0) == -1.25
    # a held command integrates as the constant profile of the same value does, bit for bit
    c = Curve("constant", {"value": -1.25}, ())
    assert rk4_unicycle(0.1, 0.2, 0.3, 0.2, 0.0, 0.01, 3, h, h) == rk4_unicycle(0.1, 0.2, 0.3, 0.2, 0.0, 0.01, 3, c, c)
