"""Native (Python) robot backends: one object per robot, integrated over each tick."""

from __future__ import annotations

from typing import Protocol

from formation.curves import Held
from formation.integrate import integrate, rk4_unicycle
from plant.dynamics import DynamicParams, dynamic
from scenarios.schema import RobotSpec


class RobotBackend(Protocol):
    """One robot's dynamics, stepped by the plant.

    Implementers provide ``measure`` (x, y, theta, v, w of the front point) and ``step``,
    which integrates over [t0, t0 + h] with ``u`` (the command's two numbers) held; ``close``
    releases resources.
    """

    robot_id: str

    def measure(self) -> tuple[float, float, float, float, float]: ...

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None: ...

    def displace(self, dx: float, dy: float, dtheta: float) -> None: ...

    def close(self) -> None: ...


class KinematicRobot:
    """(2.2) with (v, w) as input; the measured velocity is the one applied last.

    The pose and velocity are plain float attributes (compiled: unboxed, not a tuple's objects
    read back at every step)."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        self.robot_id = spec.id
        self.d_m = spec.params["d_m"]
        self.substeps = substeps
        self.x, self.y, self.theta = (float(spec.initial[0]), float(spec.initial[1]), float(spec.initial[2]))
        self.v, self.w = (float(spec.initial_velocity[0]), float(spec.initial_velocity[1]))
        self._v, self._w = Held(), Held()  # the command over the step

    def measure(self) -> tuple[float, float, float, float, float]:
        return (self.x, self.y, self.theta, self.v, self.w)

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        v, w = u
        self._v.level, self._w.level = v, w
        self.x, self.y, self.theta = rk4_unicycle(self.x, self.y, self.theta, self.d_m, t0, h, self.substeps, self._v, self._w)
        self.v, self.w = v, w

    def displace(self, dx: float, dy: float, dtheta: float) -> None:
        self.x, self.y, self.theta = (self.x + dx, self.y + dy, self.theta + dtheta)

    def close(self) -> None:
        pass


class SingleIntegrator:
    """A point with velocity input (u_x, u_y), exact under the hold; theta stays as given."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        self.robot_id = spec.id
        self.pos = (float(spec.initial[0]), float(spec.initial[1]))
        self.theta = float(spec.initial[2])
        self.u: tuple[float, float] = (float(spec.initial_velocity[0]), float(spec.initial_velocity[1]))

    def measure(self) -> tuple[float, float, float, float, float]:
        return (self.pos[0], self.pos[1], self.theta, self.u[0], self.u[1])

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        self.pos = (self.pos[0] + h * u[0], self.pos[1] + h * u[1])
        self.u = (u[0], u[1])

    def displace(self, dx: float, dy: float, dtheta: float) -> None:
        self.pos = (self.pos[0] + dx, self.pos[1] + dy)
        self.theta += dtheta

    def close(self) -> None:
        pass


class DynamicRobot:
    """§4.2 / §5.2 with wheel torques held over each tick (RK4, ``substeps`` per tick)."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        self.robot_id = spec.id
        self.p = DynamicParams.of(spec.params)
        self.substeps = substeps
        self.state: tuple[float, ...] = (*map(float, spec.initial), float(spec.initial_velocity[0]), float(spec.initial_velocity[1]))

    def measure(self) -> tuple[float, float, float, float, float]:
        x, y, th, v, w = self.state
        return (x, y, th, v, w)

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        self.state = integrate(dynamic(self.p, u[0], u[1]), t0, self.state, h, self.substeps)

    def displace(self, dx: float, dy: float, dtheta: float) -> None:
        x, y, th, v, w = self.state
        self.state = (x + dx, y + dy, th + dtheta, v, w)

    def close(self) -> None:
        pass


def make_backend(spec: RobotSpec, substeps: int) -> RobotBackend:
    """The backend a robot spec asks for."""
    if spec.backend == "native" and spec.model == "kinematic":
        return KinematicRobot(spec, substeps)
    if spec.backend == "native" and spec.model == "single_integrator":
        return SingleIntegrator(spec, substeps)
    if spec.backend == "native" and spec.model == "dynamic":
        return DynamicRobot(spec, substeps)
    if spec.backend == "fmu":
        from plant.fmu import FmuRobot

        return FmuRobot(spec, substeps)
    raise ValueError(f"robot {spec.id}: no backend for model {spec.model!r} on {spec.backend!r}")
