"""Named time profiles for reference and leader velocities: value and time derivative.

``s(tau) = (1 + tanh(tau / width)) / 2`` is the smooth step of the spec (controllers.md §2.9).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from formation.curves import profile_derivative, profile_value

# name -> {parameter: default or None when required}
PROFILE_PARAMS: Mapping[str, Mapping[str, float | None]] = {
    "constant": {"value": None},
    "sinusoid": {"offset": 0.0, "amplitude": None, "omega_radps": None, "phase_rad": 0.0},
    "steps": {"base": 0.0},
    "exp_rise": {"final": None, "tau_s": None},
}
STEP_PARAMS: Mapping[str, float | None] = {"at_s": None, "height": None, "width_s": 1.0}


class _ProfileParam:
    """Marks a law parameter that is a profile (a number or a profile table) and required."""

    def __repr__(self) -> str:
        return "PROFILE"


PROFILE = _ProfileParam()


@dataclass(frozen=True, slots=True)
class Step:
    """A smooth step of ``height`` centred at ``at_s`` with half-width ``width_s``."""

    at_s: float
    height: float
    width_s: float


@dataclass(frozen=True, slots=True)
class Profile:
    """A scalar function of time f(t), with its derivative."""

    kind: str
    params: Mapping[str, float]
    steps: tuple[Step, ...] = ()

    def value(self, t: float) -> float:
        return profile_value(self.kind, self.params, self.steps, t)

    def derivative(self, t: float) -> float:
        return profile_derivative(self.kind, self.params, self.steps, t)

    def bound(self) -> float:
        """An upper bound of |f(t)| over t >= 0."""
        p = self.params
        if self.kind == "constant":
            return abs(p["value"])
        if self.kind == "sinusoid":
            return abs(p["offset"]) + abs(p["amplitude"])
        if self.kind == "exp_rise":
            return abs(p["final"])
        return abs(p["base"]) + sum(abs(s.height) for s in self.steps)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"profile": self.kind, **self.params}
        if self.kind == "steps":
            out["steps"] = [
                {"at_s": s.at_s, "height": s.height, "width_s": s.width_s} for s in self.steps
            ]
        return out
