"""The time profiles' arithmetic (scenarios/profiles.py), compiled with the message path.

Every agent integrates the reference plan itself (its feed-forward), evaluating both profiles
at each RK4 stage: interpreted, that was about a tenth of a controller's instructions per tick.
``Profile.value`` and ``Profile.derivative`` call these functions, so there is one formula for
every caller, compiled or not; ``Curve`` holds one profile for the integrators, ``Held`` an
input held over a step (the plant's commands).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any


def profile_value(kind: str, p: Mapping[str, float], steps: Sequence[Any], t: float) -> float:
    """f(t) of the profile ``kind`` with parameters ``p`` (and ``steps`` for ``steps``)."""
    if kind == "constant":
        return p["value"]
    if kind == "sinusoid":
        return p["offset"] + p["amplitude"] * math.sin(p["omega_radps"] * t + p["phase_rad"])
    if kind == "exp_rise":
        return p["final"] * (1.0 - math.exp(-t / p["tau_s"]))
    total = p["base"]
    for s in steps:
        total += s.height * 0.5 * (1.0 + math.tanh((t - s.at_s) / s.width_s))
    return total


def profile_derivative(kind: str, p: Mapping[str, float], steps: Sequence[Any], t: float) -> float:
    """df/dt of the same profile."""
    if kind == "constant":
        return 0.0
    if kind == "sinusoid":
        w = p["omega_radps"]
        return p["amplitude"] * w * math.cos(w * t + p["phase_rad"])
    if kind == "exp_rise":
        return p["final"] / p["tau_s"] * math.exp(-t / p["tau_s"])
    total = 0.0
    for s in steps:
        c = math.cosh((t - s.at_s) / s.width_s)
        total += s.height * 0.5 / (s.width_s * c * c)
    return total


class Curve:
    """One profile, its fields read once: ``value`` and ``derivative`` as functions of time."""

    def __init__(self, kind: str, params: Mapping[str, float], steps: Sequence[Any]) -> None:
        self.kind = kind
        self.params = dict(params)
        self.steps = tuple(steps)

    def value(self, t: float) -> float:
        return profile_value(self.kind, self.params, self.steps, t)

    def derivative(self, t: float) -> float:
        return profile_derivative(self.kind, self.params, self.steps, t)


class Held(Curve):
    """An input held over a step (zero-order hold): ``level`` whatever the time."""

    def __init__(self, level: float = 0.0) -> None:
        super().__init__("held", {}, ())  # (no parameters: ``level`` is the one, set at each step)
        self.level = level

    def value(self, t: float) -> float:
        return self.level

    def derivative(self, t: float) -> float:
        return 0.0
