"""Wire types: frozen dataclasses, one per message kind, each tagged with its tick.

States are tuples of floats in SI units, world frame:
``RobotState`` fields are (x_m, y_m, theta_rad, v_mps, w_radps) of the robot's front point.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

SCHEMA_VERSION = 1

# Lengths of the float vectors carried by each kind.
STATE_LEN = 5  # x, y, theta, v, w
REFERENCE_LEN = 7  # x0, y0, theta0, v0, w0, dv0/dt, dw0/dt
COMMAND_LEN = 2


@dataclass(frozen=True, slots=True)
class Measurement:
    """plant -> agent: the robot's own state at ``tick``."""

    robot: str
    tick: int
    state: tuple[float, ...]
    KIND = "meas"


@dataclass(frozen=True, slots=True)
class Shared:
    """agent -> neighbours: what the graph shares at ``tick`` (state and law variables)."""

    robot: str
    tick: int
    state: tuple[float, ...]
    extra: Mapping[str, float] = field(default_factory=dict)
    KIND = "shared"


@dataclass(frozen=True, slots=True)
class Reference:
    """reference -> pinned agents: the virtual leader's full state at ``tick``."""

    tick: int
    state: tuple[float, ...]
    KIND = "ref"


@dataclass(frozen=True, slots=True)
class Command:
    """agent -> plant: the command held over [t_k, t_k+1) and the telemetry of ``tick``."""

    robot: str
    tick: int
    u: tuple[float, ...]
    telemetry: Mapping[str, float] = field(default_factory=dict)
    KIND = "cmd"


@dataclass(frozen=True, slots=True)
class Clock:
    """plant -> reference: tick ``tick`` has started."""

    tick: int
    KIND = "clock"


@dataclass(frozen=True, slots=True)
class Control:
    """plant -> everyone: ``event`` is "end" (good run), "abort" (with a reason), or "kill" (the
    fault plan kills the controller of the robot named in ``reason`` now)."""

    tick: int
    event: str
    reason: str = ""
    KIND = "control"


@dataclass(frozen=True, slots=True)
class Info:
    """every process -> plant: identity, what it subscribes to and publishes, counters."""

    role: str
    ident: str
    data: Mapping[str, Any]
    KIND = "info"


Message = Measurement | Shared | Reference | Command | Clock | Control | Info
