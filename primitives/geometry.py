"""Planar geometry shared by the controllers, the plant and the analysis.

Angles are in radians, counter-clockwise positive; positions in metres, world frame.
"""

from __future__ import annotations

import math
from typing import Final

TWO_PI: Final = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, TWO_PI)
    if w <= 0.0:
        w += TWO_PI
    return w - math.pi


def rotate(theta: float, x: float, y: float) -> tuple[float, float]:
    """Return R(theta) @ (x, y)."""
    c = math.cos(theta)
    s = math.sin(theta)
    return c * x - s * y, s * x + c * y


def rotate_back(theta: float, x: float, y: float) -> tuple[float, float]:
    """Return R(theta)^T @ (x, y): a world vector expressed in the body frame."""
    c = math.cos(theta)
    s = math.sin(theta)
    return c * x + s * y, -s * x + c * y


def front_point_velocity(theta: float, v: float, w: float, d: float) -> tuple[float, float]:
    """World-frame velocity of the front point at distance d ahead of the axle, (2.2)."""
    return rotate(theta, v, d * w)


def velocities_for_front_point(theta: float, ux: float, uy: float, d: float) -> tuple[float, float]:
    """Invert (2.2): the (v, w) that move the front point with world velocity (ux, uy)."""
    c = math.cos(theta)
    s = math.sin(theta)
    return c * ux + s * uy, (-s * ux + c * uy) / d
