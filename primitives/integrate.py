"""Fixed-step RK4 integration of small ODEs on tuples of floats.

The plant integrates each robot over one tick with its command held (zero-order hold); the
reference generator integrates the virtual leader with its velocity profiles.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from primitives.profiles import Profile

State = tuple[float, ...]
Derivative = Callable[[float, State], Sequence[float]]


def rk4_step(f: Derivative, t: float, x: State, h: float) -> State:
    """One classical Runge-Kutta step of size h from (t, x)."""
    k1 = f(t, x)
    half = 0.5 * h
    x2 = tuple(xi + half * ki for xi, ki in zip(x, k1))
    k2 = f(t + half, x2)
    x3 = tuple(xi + half * ki for xi, ki in zip(x, k2))
    k3 = f(t + half, x3)
    x4 = tuple(xi + h * ki for xi, ki in zip(x, k3))
    k4 = f(t + h, x4)
    sixth = h / 6.0
    return tuple(
        xi + sixth * (a + 2.0 * b + 2.0 * c + e) for xi, a, b, c, e in zip(x, k1, k2, k3, k4)
    )


def integrate(f: Derivative, t0: float, x: State, h: float, substeps: int) -> State:
    """Integrate over [t0, t0 + h] with ``substeps`` RK4 steps.

    Substep times are computed from the integer index, never accumulated.
    """
    step = h / substeps
    for i in range(substeps):
        x = rk4_step(f, t0 + i * step, x, step)
    return x


def rk4_unicycle(
    pose: tuple[float, float, float],
    d: float,
    t0: float,
    h: float,
    substeps: int,
    v_of_t: Profile,
    w_of_t: Profile,
) -> tuple[float, float, float]:
    """RK4 of the front-point unicycle (2.2) from ``pose`` (x, y, theta) over [t0, t0 + h],
    inputs as functions of time.

    The same arithmetic as ``integrate`` on ``(x, y, theta)``, on plain floats: the plant (its
    commands held: ``Held``) and the reference (its velocity profiles) both step with it.
    """
    x, y, th = pose
    step = h / substeps
    half = 0.5 * step
    sixth = step / 6.0
    for i in range(substeps):
        t = t0 + i * step
        v1, w1 = v_of_t.value(t), w_of_t.value(t)
        c, s = math.cos(th), math.sin(th)
        a1, b1, c1 = v1 * c - d * w1 * s, v1 * s + d * w1 * c, w1
        v2, w2 = v_of_t.value(t + half), w_of_t.value(t + half)
        th2 = th + half * c1
        c, s = math.cos(th2), math.sin(th2)
        a2, b2, c2 = v2 * c - d * w2 * s, v2 * s + d * w2 * c, w2
        th3 = th + half * c2
        c, s = math.cos(th3), math.sin(th3)
        a3, b3, c3 = v2 * c - d * w2 * s, v2 * s + d * w2 * c, w2
        v4, w4 = v_of_t.value(t + step), w_of_t.value(t + step)
        th4 = th + step * c3
        c, s = math.cos(th4), math.sin(th4)
        a4, b4, c4 = v4 * c - d * w4 * s, v4 * s + d * w4 * c, w4
        x = x + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        y = y + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        th = th + sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
    return x, y, th
