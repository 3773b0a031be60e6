"""Wire types: frozen structs, one per message kind, each tagged with its tick.

States are tuples of floats in SI units, world frame:
``RobotState`` fields are (x_m, y_m, theta_rad, v_mps, w_radps) of the robot's front point.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import msgspec

SCHEMA_VERSION = 1

# The lockstep kinds are ``gc=False``: they hold numbers, strings and tuples and dicts of those,
# never an object that could lead back to them, so no reference cycle can pass through one and
# the garbage collector need not track them (they are every message of every tick).

# Lengths of the float vectors carried by each kind.
STATE_LEN = 5  # x, y, theta, v, w
REFERENCE_LEN = 7  # x0, y0, theta0, v0, w0, dv0/dt, dw0/dt
COMMAND_LEN = 2


class Measurement(msgspec.Struct, frozen=True, gc=False):
    """plant -> agent: the robot's own state at ``tick``."""

    robot: str
    tick: int
    state: tuple[float, ...]
    KIND: ClassVar[str] = "meas"


class Shared(msgspec.Struct, frozen=True, gc=False):
    """agent -> neighbours: what the graph shares at ``tick`` (state and law variables)."""

    robot: str
    tick: int
    state: tuple[float, ...]
    extra: Mapping[str, float] = msgspec.field(default_factory=dict)
    KIND: ClassVar[str] = "shared"


class Reference(msgspec.Struct, frozen=True, gc=False):
    """reference -> pinned agents: the virtual leader's full state at ``tick``."""

    tick: int
    state: tuple[float, ...]
    KIND: ClassVar[str] = "ref"


class Command(msgspec.Struct, frozen=True, gc=False):
    """agent -> plant: the command held over [t_k, t_k+1) and the telemetry of ``tick``."""

    robot: str
    tick: int
    u: tuple[float, ...]
    telemetry: Mapping[str, float] = msgspec.field(default_factory=dict)
    KIND: ClassVar[str] = "cmd"


class Clock(msgspec.Struct, frozen=True, gc=False):
    """plant -> reference: tick ``tick`` has started."""

    tick: int
    KIND: ClassVar[str] = "clock"


class Control(msgspec.Struct, frozen=True):
    """plant -> everyone: ``event`` is "end" (good run), "abort" (with a reason), or "kill" (the
    fault plan kills the controller of the robot named in ``reason`` now)."""

    tick: int
    event: str
    reason: str = ""
    KIND: ClassVar[str] = "control"
    EVENTS: ClassVar[tuple[str, ...]] = ("end", "abort", "kill")


class Info(msgspec.Struct, frozen=True):
    """every process -> plant: identity, what it subscribes to and publishes, counters."""

    role: str
    ident: str
    data: Mapping[str, Any]
    KIND: ClassVar[str] = "info"


Message = Measurement | Shared | Reference | Command | Clock | Control | Info
