"""The time profiles' arithmetic (scenarios/profiles.py), compiled with the message path.

Every agent integrates the reference plan itself (its feed-forward), evaluating both profiles
at each RK4 stage: interpreted, that was about a tenth of a controller's instructions per tick.
Each formula is one function of plain floats; ``Profile.value`` and ``Profile.derivative``
call them through ``profile_value`` and ``profile_derivative`` (parameters by name), ``Curve``
with its parameters read once into floats (compiled, a stage then reads no dict and boxes no
number); ``Held`` is an input held over a step (the plant's commands).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Final


def sinusoid(offset: float, amplitude: float, omega: float, phase: float, t: float) -> float:
    return offset + amplitude * math.sin(omega * t + phase)


def sinusoid_rate(amplitude: float, omega: float, phase: float, t: float) -> float:
    return amplitude * omega * math.cos(omega * t + phase)


def exp_rise(final: float, tau: float, t: float) -> float:
    return final * (1.0 - math.exp(-t / tau))


def exp_rise_rate(final: float, tau: float, t: float) -> float:
    return final / tau * math.exp(-t / tau)


def smooth_steps(base: float, steps: Sequence[Any], t: float) -> float:
    total = base
    for s in steps:
        total += s.height * 0.5 * (1.0 + math.tanh((t - s.at_s) / s.width_s))
    return total


def smooth_steps_rate(steps: Sequence[Any], t: float) -> float:
    total = 0.0
    for s in steps:
        c = math.cosh((t - s.at_s) / s.width_s)
        total += s.height * 0.5 / (s.width_s * c * c)
    return total


def profile_value(kind: str, p: Mapping[str, float], steps: Sequence[Any], t: float) -> float:
    """f(t) of the profile ``kind`` with parameters ``p`` (and ``steps`` for ``steps``)."""
    if kind == "constant":
        return p["value"]
    if kind == "sinusoid":
        return sinusoid(p["offset"], p["amplitude"], p["omega_radps"], p["phase_rad"], t)
    if kind == "exp_rise":
        return exp_rise(p["final"], p["tau_s"], t)
    return smooth_steps(p["base"], steps, t)


def profile_derivative(kind: str, p: Mapping[str, float], steps: Sequence[Any], t: float) -> float:
    """df/dt of the same profile."""
    if kind == "constant":
        return 0.0
    if kind == "sinusoid":
        return sinusoid_rate(p["amplitude"], p["omega_radps"], p["phase_rad"], t)
    if kind == "exp_rise":
        return exp_rise_rate(p["final"], p["tau_s"], t)
    return smooth_steps_rate(steps, t)


_CONSTANT: Final = 0
_SINUSOID: Final = 1
_EXP_RISE: Final = 2
_STEPS: Final = 3
_KINDS: Final = {"constant": _CONSTANT, "sinusoid": _SINUSOID, "exp_rise": _EXP_RISE}
# the parameters each formula takes, in the order of a Curve's _a, _b, _c, _d
_PARAMS: Final = {_CONSTANT: ("value",), _SINUSOID: ("offset", "amplitude", "omega_radps", "phase_rad"),
                  _EXP_RISE: ("final", "tau_s"), _STEPS: ("base",)}


class Curve:
    """One profile, its parameters read once: ``value`` and ``derivative`` as functions of time."""

    def __init__(self, kind: str, params: Mapping[str, float], steps: Sequence[Any]) -> None:
        self.kind = kind
        self.steps = tuple(steps)
        self._code = _KINDS.get(kind, _STEPS)
        names = _PARAMS[self._code]
        a = [float(params[n]) for n in names] + [0.0] * (4 - len(names))
        self._a, self._b, self._c, self._d = a[0], a[1], a[2], a[3]

    def value(self, t: float) -> float:
        code = self._code
        if code == _CONSTANT:
            return self._a
        if code == _SINUSOID:
            return sinusoid(self._a, self._b, self._c, self._d, t)
        if code == _EXP_RISE:
            return exp_rise(self._a, self._b, t)
        return smooth_steps(self._a, self.steps, t)

    def derivative(self, t: float) -> float:
        code = self._code
        if code == _CONSTANT:
            return 0.0
        if code == _SINUSOID:
            return sinusoid_rate(self._b, self._c, self._d, t)
        if code == _EXP_RISE:
            return exp_rise_rate(self._a, self._b, t)
        return smooth_steps_rate(self.steps, t)


class Held(Curve):
    """An input held over a step (zero-order hold): ``level`` whatever the time."""

    def __init__(self, level: float = 0.0) -> None:
        super().__init__("constant", {"value": level}, ())  # (``level`` is the one parameter, set at each step)
        self.level = level

    def value(self, t: float) -> float:
        return self.level

    def derivative(self, t: float) -> float:
        return 0.0
