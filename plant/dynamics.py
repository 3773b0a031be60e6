"""The dynamic robot model of docs/controllers.md §4.1 and §5.1, as a pure derivative.

Reduced model (front point C at d ahead of the axle, C the centre of mass):

    m dv/dt - m d w^2 = (tau_R + tau_L) / r - F_1(v) - tau_d1(t)
    I0 dw/dt + m d w v = R (tau_R - tau_L) / r - F_2(w) - tau_d2(t)

with F(u) = F_v u + F_c tanh(u / 1e-3) (viscous and Coulomb friction) and the bounded
disturbance tau_d(t) = (a_v sin(omega_v t), a_w cos(omega_w t)); the pose follows (2.2).
State (x, y, theta, v, w); input the wheel torques (tau_R, tau_L), held over a tick.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final

COULOMB_SMOOTHING: Final = 1e-3

State = tuple[float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class DynamicParams:
    """True physical parameters (SI). R is half the axle length."""

    m: float
    I0: float
    r: float
    R: float
    d: float
    fv: tuple[float, float] = (0.0, 0.0)
    fc: tuple[float, float] = (0.0, 0.0)
    dist_amp: tuple[float, float] = (0.0, 0.0)
    dist_omega: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def of(cls, p: Mapping[str, float]) -> DynamicParams:
        return cls(
            p["mass_kg"],
            p["inertia_kgm2"],
            p["wheel_radius_m"],
            p["half_axle_m"],
            p["d_m"],
            (p["friction_viscous_v"], p["friction_viscous_w"]),
            (p["friction_coulomb_v"], p["friction_coulomb_w"]),
            (p["disturbance_v_nm"], p["disturbance_w_nm"]),
            (p["disturbance_v_omega_radps"], p["disturbance_w_omega_radps"]),
        )


def disturbance(p: DynamicParams, t: float) -> tuple[float, float]:
    return p.dist_amp[0] * math.sin(p.dist_omega[0] * t), p.dist_amp[1] * math.cos(
        p.dist_omega[1] * t
    )


def friction(p: DynamicParams, v: float, w: float) -> tuple[float, float]:
    return (
        p.fv[0] * v + p.fc[0] * math.tanh(v / COULOMB_SMOOTHING),
        p.fv[1] * w + p.fc[1] * math.tanh(w / COULOMB_SMOOTHING),
    )


def dynamic(
    p: DynamicParams, tau_r: float, tau_l: float
) -> Callable[[float, tuple[float, ...]], tuple[float, ...]]:
    """f(t, state) with the wheel torques held."""
    force = (tau_r + tau_l) / p.r
    torque = p.R * (tau_r - tau_l) / p.r

    def f(t: float, s: tuple[float, ...]) -> tuple[float, ...]:
        _, _, th, v, w = s
        fr_v, fr_w = friction(p, v, w)
        dv_, dw_ = disturbance(p, t)
        c, sn = math.cos(th), math.sin(th)
        return (
            v * c - p.d * w * sn,
            v * sn + p.d * w * c,
            w,
            (force - fr_v - dv_ + p.m * p.d * w * w) / p.m,
            (torque - fr_w - dw_ - p.m * p.d * w * v) / p.I0,
        )

    return f


def kinetic_energy(p: DynamicParams, v: float, w: float) -> float:
    """0.5 u^T M_bar u = 0.5 (m v^2 + I0 w^2)."""
    return 0.5 * (p.m * v * v + p.I0 * w * w)
