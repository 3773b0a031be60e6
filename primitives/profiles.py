"""Named time profiles: the reference's and the leaders' velocities as functions of time.

A ``Profile`` is f(t) with its derivative, of one of four kinds (parameters in SI units, t in
seconds):

    constant   f = value
    sinusoid   f = offset + amplitude sin(omega_radps t + phase_rad)
    exp_rise   f = final (1 - exp(-t / tau_s))
    steps      f = base + sum_i height_i s(t - at_s_i),  s(tau) = (1 + tanh(tau / width_s)) / 2

(the smooth step of the thesis's chapter-2 scenarios). ``Held`` is an input held over a step
(zero-order hold): the plant's commands, integrated by the same RK4 as the profiles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

# kind -> {parameter: default, or None when required}; the order is the one of the formula
PROFILE_PARAMS: Mapping[str, Mapping[str, float | None]] = {
    "constant": {"value": None},
    "sinusoid": {"offset": 0.0, "amplitude": None, "omega_radps": None, "phase_rad": 0.0},
    "steps": {"base": 0.0},
    "exp_rise": {"final": None, "tau_s": None},
}
STEP_PARAMS: Mapping[str, float | None] = {"at_s": None, "height": None, "width_s": 1.0}

_CONSTANT: Final = 0
_SINUSOID: Final = 1
_EXP_RISE: Final = 2
_STEPS: Final = 3
_CODES = {"constant": _CONSTANT, "sinusoid": _SINUSOID, "exp_rise": _EXP_RISE, "steps": _STEPS}


class _ProfileParam:
    """Marks a law parameter that is a profile (a number or a profile table) and required."""

    def __repr__(self) -> str:
        return "PROFILE"


PROFILE = _ProfileParam()


@dataclass(frozen=True)
class Step:
    """A smooth step of ``height`` centred at ``at_s`` with half-width ``width_s``."""

    at_s: float
    height: float
    width_s: float


class Profile:
    """A scalar function of time f(t) and its derivative.

    The parameters are read once into floats (``a``..``d``, in the order of
    ``PROFILE_PARAMS[kind]``): the reference plan evaluates both profiles at every RK4 stage.
    """

    def __init__(self, kind: str, params: Mapping[str, float], steps: Sequence[Step] = ()) -> None:
        if kind not in _CODES:
            raise ValueError(f"unknown profile {kind!r} (profiles: {', '.join(_CODES)})")
        spec = PROFILE_PARAMS[kind]
        missing = [name for name, default in spec.items() if default is None and name not in params]
        if missing:
            raise ValueError(f"profile {kind!r} needs {', '.join(missing)}")
        self.kind = kind
        self.params: dict[str, float] = {
            name: float(params.get(name, default or 0.0)) for name, default in spec.items()
        }
        self.steps: tuple[Step, ...] = tuple(steps)
        self._code = _CODES[kind]
        values = [*self.params.values(), 0.0, 0.0, 0.0]
        self._a, self._b, self._c, self._d = values[0], values[1], values[2], values[3]

    def value(self, t: float) -> float:
        code = self._code
        if code == _CONSTANT:
            return self._a
        if code == _SINUSOID:
            return self._a + self._b * math.sin(self._c * t + self._d)
        if code == _EXP_RISE:
            return self._a * (1.0 - math.exp(-t / self._b))
        total = self._a
        for s in self.steps:
            total += s.height * 0.5 * (1.0 + math.tanh((t - s.at_s) / s.width_s))
        return total

    def derivative(self, t: float) -> float:
        code = self._code
        if code == _CONSTANT:
            return 0.0
        if code == _SINUSOID:
            return self._b * self._c * math.cos(self._c * t + self._d)
        if code == _EXP_RISE:
            return self._a / self._b * math.exp(-t / self._b)
        total = 0.0
        for s in self.steps:
            c = math.cosh((t - s.at_s) / s.width_s)
            total += s.height * 0.5 / (s.width_s * c * c)
        return total

    def bound(self) -> float:
        """An upper bound of |f(t)| over t >= 0."""
        code = self._code
        if code == _CONSTANT:
            return abs(self._a)
        if code == _SINUSOID:
            return abs(self._a) + abs(self._b)
        if code == _EXP_RISE:
            return abs(self._a)
        return abs(self._a) + sum(abs(s.height) for s in self.steps)

    def to_dict(self) -> dict[str, Any]:
        """The profile as a scenario file writes it."""
        out: dict[str, Any] = {"profile": self.kind, **self.params}
        if self.kind == "steps":
            out["steps"] = [
                {"at_s": s.at_s, "height": s.height, "width_s": s.width_s} for s in self.steps
            ]
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Profile):
            return NotImplemented
        return (self.kind, self.params, self.steps) == (other.kind, other.params, other.steps)

    def __repr__(self) -> str:
        return f"Profile({self.kind!r}, {self.params!r}, {self.steps!r})"


class Held(Profile):
    """An input held over a step (zero-order hold): ``level`` whatever the time."""

    def __init__(self, level: float = 0.0) -> None:
        super().__init__("constant", {"value": level})
        self.level = level

    def value(self, t: float) -> float:
        return self.level

    def derivative(self, t: float) -> float:
        return 0.0
