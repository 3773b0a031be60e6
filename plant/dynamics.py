"""Robot models as pure derivatives f(t, x) with the input held (zero-order hold).

No I/O here: numpy-free float code, so the plant, the reference generator and the tests
share one implementation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

State = tuple[float, ...]


def kinematic(d_m: float, v: float, w: float) -> Callable[[float, State], Sequence[float]]:
    """(2.2) for the front point at d_m ahead of the axle: state (x, y, theta), input (v, w)."""

    def f(t: float, s: State) -> tuple[float, float, float]:
        c = math.cos(s[2])
        sn = math.sin(s[2])
        return (v * c - d_m * w * sn, v * sn + d_m * w * c, w)

    return f
