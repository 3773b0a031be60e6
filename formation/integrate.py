"""Fixed-step integration of small ODEs on tuples of floats.

The plant and the reference generator integrate over one tick with the input held
constant (zero-order hold); the same function serves both.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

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
