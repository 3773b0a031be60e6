"""The controller contract.

A law is a frozen dataclass holding its gains and this robot's geometry, built once by
``Law.build(scenario, robot_id)``. What it reads and returns are frozen structs (msgspec:
built in C, which matters on the per-message path; ``gc=False``: they hold numbers and the
containers the agent makes for each tick, so no reference cycle can pass through one and the
garbage collector need not track them); ``replace(obj, field=value)`` gives a changed copy.
Memory is explicit: ``init_state(own)`` returns the law's state and ``update(state, obs)``
returns the next state with the ``Output``. A law never sees anything but its
``Observation``: its own measurement, its neighbours' last-known shared states (with the tick
they were measured), and the reference if it receives it.

Implementers provide:
    PARAMS: dict of parameter name -> default (None when required), read by the loader.
    uses_reference_motion: True when every robot needs the reference feed-forward.
    build(scenario, robot_id) -> law    (classmethod)
    check(scenario, robot_id) -> list[str]   (classmethod, optional: extra validation)
    init_state(own) -> state
    shared(state, own) -> Mapping[str, float]   (law variables neighbours receive)
    update(state, obs) -> (state, Output)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Protocol

import msgspec
from msgspec.structs import replace

__all__ = ["Controller", "NeighbourState", "Observation", "Output", "ReferenceMotion", "ReferenceState", "RobotState",
           "Stateless", "replace"]


class RobotState(msgspec.Struct, frozen=True, gc=False):
    """Front-point pose (world frame, m, rad CCW) and the inputs applied (m/s, rad/s)."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float

    @classmethod
    def of(cls, values: tuple[float, ...]) -> RobotState:
        return cls(values[0], values[1], values[2], values[3], values[4])

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.x_m, self.y_m, self.theta_rad, self.v_mps, self.w_radps)


class NeighbourState(msgspec.Struct, frozen=True, gc=False):
    """A neighbour's last-known shared state; its age at tick k is ``k - stamp_tick``."""

    state: RobotState
    stamp_tick: int
    extra: Mapping[str, float] = msgspec.field(default_factory=dict)


class ReferenceState(msgspec.Struct, frozen=True, gc=False):
    """The virtual leader: front point r0 = (x_m, y_m), heading, velocities, derivatives."""

    x_m: float
    y_m: float
    theta_rad: float
    v_mps: float
    w_radps: float
    dv_mps2: float
    dw_radps2: float
    stamp_tick: int

    @classmethod
    def of(cls, values: tuple[float, ...], stamp_tick: int) -> ReferenceState:
        """From the seven numbers of a reference message, sent at ``stamp_tick``."""
        return cls(values[0], values[1], values[2], values[3], values[4], values[5], values[6], stamp_tick)


class ReferenceMotion(msgspec.Struct, frozen=True, gc=False):
    """The reference's heading, velocities and derivatives, without its position."""

    theta_rad: float
    v_mps: float
    w_radps: float
    dv_mps2: float
    dw_radps2: float
    stamp_tick: int


class Observation(msgspec.Struct, frozen=True, gc=False):
    """Everything a law may use at one tick."""

    tick: int
    t_s: float
    own: RobotState
    neighbours: Mapping[str, NeighbourState]
    reference: ReferenceState | None = None
    motion: ReferenceMotion | None = None


class Output(msgspec.Struct, frozen=True, gc=False):
    """The command (v, w) or wheel torques (tau_R, tau_L), and telemetry for the trace."""

    command: tuple[float, float]
    telemetry: Mapping[str, float] = msgspec.field(default_factory=dict)


class Stateless:
    """Mixin for laws without memory and without extra shared variables."""

    def init_state(self, own: RobotState) -> None:
        return None

    def shared(self, state: Any, own: RobotState) -> Mapping[str, float]:
        return {}


class Controller(Protocol):
    PARAMS: ClassVar[Mapping[str, Any]]
    uses_reference_motion: ClassVar[bool]

    def init_state(self, own: RobotState) -> Any: ...

    def shared(self, state: Any, own: RobotState) -> Mapping[str, float]: ...

    def update(self, state: Any, obs: Observation) -> tuple[Any, Output]: ...
