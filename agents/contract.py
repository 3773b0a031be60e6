"""The controller contract (``Controller``) and what a law reads and returns.

A law is a frozen dataclass holding its gains and this robot's geometry, built once by
``Law.build(scenario, robot_id)``, which reads the robot's parameters through ``LawParams``.
What it reads and returns are frozen structs (msgspec; ``gc=False``: they hold numbers and the
containers the agent makes for each tick, so no reference cycle can pass through one);
``replace(obj, field=value)`` gives a changed copy. Memory is explicit: ``init_state(own)``
returns the law's state and ``update(state, obs)`` returns the next state with the ``Output``.
A law never sees anything but its ``Observation``: its own measurement, its neighbours'
last-known shared states (with the tick they were measured), and the reference if it
receives it. ``agents.check.check_controller`` checks a law against this contract.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Protocol, Self

import msgspec
from msgspec.structs import replace

from primitives.profiles import Profile
from scenarios.schema import RobotSpec, Scenario

__all__ = [
    "Controller",
    "LawParams",
    "NeighbourState",
    "Observation",
    "Output",
    "ReferenceMotion",
    "ReferenceState",
    "RobotState",
    "Stateless",
    "replace",
]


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
        return cls(
            values[0], values[1], values[2], values[3], values[4], values[5], values[6], stamp_tick
        )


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
    """What a control law provides (named in a scenario as ``law = "module:Class"``).

    Attributes:
        PARAMS: parameter name -> default (None when required; ``PROFILE`` for a velocity
            profile), read by the loader: unknown names and wrong types are reported there.
        uses_reference_motion: True when the law needs the reference's planned motion (the
            feed-forward every robot holds), given to ``update`` as ``obs.motion``.
    """

    PARAMS: ClassVar[Mapping[str, Any]]
    uses_reference_motion: ClassVar[bool]

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> Self:
        """The law of robot ``robot_id``, its parameters read with ``LawParams``."""
        ...

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        """Problems of the resolved parameters against the whole scenario, one phrase each
        (the loader reports them with their robot); empty when there are none."""
        ...

    def init_state(self, own: RobotState) -> Any:
        """The law's memory at its first tick, from the robot's state then."""
        ...

    def shared(self, state: Any, own: RobotState) -> Mapping[str, float]:
        """The law's variables its neighbours receive with its state (empty for most laws)."""
        ...

    def update(self, state: Any, obs: Observation) -> tuple[Any, Output]:
        """The next state and this tick's command; must not change ``state`` or ``obs``."""
        ...


class LawParams:
    """One robot's controller parameters, as the loader resolved them, read by name."""

    def __init__(self, scenario: Scenario, robot_id: str) -> None:
        self.robot: RobotSpec = scenario.robot(robot_id)
        self.values: Mapping[str, Any] = self.robot.controller.params

    def number(self, name: str) -> float:
        return float(self.values[name])

    def integer(self, name: str) -> int:
        return int(self.values[name])

    def text(self, name: str) -> str:
        return str(self.values[name])

    def profile(self, name: str) -> Profile:
        value = self.values[name]
        if not isinstance(value, Profile):
            raise TypeError(f"parameter {name} is not a profile: {value!r}")
        return value

    def physical(self, name: str, default: float | None = None) -> float:
        """A parameter of the robot's model (``d_m``, ``wheel_radius_m``, ...), not of its law;
        ``default`` where the model has none of that name."""
        if default is not None and name not in self.robot.params:
            return default
        return float(self.robot.params[name])
