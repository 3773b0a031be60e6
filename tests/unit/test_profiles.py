"""The velocity profiles (docs/controllers.md §2.8) and the reference plan built on them."""

from __future__ import annotations

import math

import pytest

from agents import ReferenceGenerator
from primitives import Held, Profile, Step
from primitives.integrate import rk4_unicycle
from scenarios import ReferenceSpec

PROFILES = {
    "constant": Profile("constant", {"value": 0.75}),
    "sinusoid": Profile(
        "sinusoid", {"offset": 0.2, "amplitude": 0.5, "omega_radps": 0.3, "phase_rad": 0.4}
    ),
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
    return (
        0.1
        + 0.5 * (1 + math.tanh((t - 2.0) / 1.0)) / 2
        - 0.3 * (1 + math.tanh((t - 6.0) / 0.5)) / 2
    )


@pytest.mark.parametrize("kind", sorted(PROFILES))
def test_value_is_the_closed_form_and_derivative_its_slope(kind: str) -> None:
    p = PROFILES[kind]
    for t in TIMES:
        assert p.value(t) == pytest.approx(closed_form(kind, t), abs=1e-12)
        h = 1e-5
        slope = (closed_form(kind, t + h) - closed_form(kind, t - h)) / (2 * h)
        assert p.derivative(t) == pytest.approx(slope, abs=1e-7)
    assert all(abs(p.value(t)) <= p.bound() + 1e-12 for t in TIMES)


def test_a_profile_needs_a_known_kind_and_its_parameters() -> None:
    with pytest.raises(ValueError, match="unknown profile 'ramp'"):
        Profile("ramp", {"value": 1.0})
    with pytest.raises(ValueError, match="needs omega_radps"):
        Profile("sinusoid", {"amplitude": 1.0})
    assert Profile("sinusoid", {"amplitude": 1.0, "omega_radps": 2.0}).params == {
        "offset": 0.0,
        "amplitude": 1.0,
        "omega_radps": 2.0,
        "phase_rad": 0.0,
    }


def test_a_profile_round_trips_through_its_table() -> None:
    for p in PROFILES.values():
        d = p.to_dict()
        steps = tuple(Step(**s) for s in d.pop("steps", []))
        assert Profile(d.pop("profile"), d, steps) == p


def test_the_plan_is_the_one_step_at_a_time_integration_bit_for_bit() -> None:
    """The generator (chunks of ticks) gives exactly what stepping the unicycle one tick at a
    time gives, and its states carry the profiles' own values."""
    v, w = PROFILES["sinusoid"], PROFILES["steps"]
    spec = ReferenceSpec((0.5, -1.0, 0.3), v, w, 0.2)
    dt, substeps = 0.01, 2
    gen = ReferenceGenerator(spec, dt, substeps)
    x, y, th = 0.5, -1.0, 0.3
    for k in range(3 * gen.CHUNK + 5):  # (CHUNK read on the instance)
        t = k * dt
        assert gen.state(k) == (x, y, th, v.value(t), w.value(t), v.derivative(t), w.derivative(t))
        x, y, th = rk4_unicycle((x, y, th), 0.2, t, dt, substeps, v, w)
    with pytest.raises(ValueError, match="after tick"):
        gen.state(0)


def test_a_held_input_is_its_level_at_every_time() -> None:
    h = Held(0.5)
    assert [h.value(t) for t in TIMES] == [0.5] * len(TIMES) and h.derivative(3.0) == 0.0
    h.level = -1.25
    assert h.value(0.0) == -1.25
    # a held command integrates as the constant profile of the same value does, bit for bit
    c = Profile("constant", {"value": -1.25})
    assert rk4_unicycle((0.1, 0.2, 0.3), 0.2, 0.0, 0.01, 3, h, h) == rk4_unicycle(
        (0.1, 0.2, 0.3), 0.2, 0.0, 0.01, 3, c, c
    )
