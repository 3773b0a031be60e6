"""The Grossberg shunting neuron (docs/controllers.md §2.5), one reusable piece.

    dV/dt = -A V + (B - V) f(e) - (D + V) g(e),   f(e) = max(e, 0), g(e) = max(-e, 0)

V stays in [-D, B]. With the input e held over a step of length h (zero-order hold, as every
command in the co-simulation), the equation is linear in V and is solved exactly:

    V(h) = V_inf + (V(0) - V_inf) exp(-(A + |e|) h),   V_inf = (B f(e) - D g(e)) / (A + |e|)
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Shunting:
    """Shunting model with passive decay A > 0 and bounds B, D > 0 (V in [-D, B])."""

    A: float
    B: float
    D: float

    def derivative(self, v: float, e: float) -> float:
        f = e if e > 0.0 else 0.0
        g = -e if e < 0.0 else 0.0
        return -self.A * v + (self.B - v) * f - (self.D + v) * g

    def step(self, v: float, e: float, h: float) -> float:
        """V after h seconds with input e held (exact)."""
        f = e if e > 0.0 else 0.0
        g = -e if e < 0.0 else 0.0
        rate = self.A + f + g
        v_inf = (self.B * f - self.D * g) / rate
        return v_inf + (v - v_inf) * math.exp(-rate * h)
