"""Native robot models: one object per robot, integrated over each tick (``plant.backend``)."""

from __future__ import annotations

from plant.dynamics import DynamicParams, dynamic
from primitives.integrate import integrate, rk4_unicycle
from primitives.profiles import Held
from scenarios.schema import RobotSpec


class KinematicRobot:
    """(2.2) with (v, w) as input; the measured velocity is the one applied last."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        self.robot_id = spec.id
        self.d_m = spec.params["d_m"]
        self.substeps = substeps
        self.x, self.y, self.theta = (
            float(spec.initial[0]),
            float(spec.initial[1]),
            float(spec.initial[2]),
        )
        self.v, self.w = (float(spec.initial_velocity[0]), float(spec.initial_velocity[1]))
        self._v, self._w = Held(), Held()  # the command over the step

    def measure(self) -> tuple[float, float, float, float, float]:
        return (self.x, self.y, self.theta, self.v, self.w)

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        v, w = u
        self._v.level, self._w.level = v, w
        self.x, self.y, self.theta = rk4_unicycle(
            (self.x, self.y, self.theta), self.d_m, t0, h, self.substeps, self._v, self._w
        )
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
        self.u: tuple[float, float] = (
            float(spec.initial_velocity[0]),
            float(spec.initial_velocity[1]),
        )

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
    """docs/controllers.md §4.1 / §5.1, wheel torques held over each tick (RK4, ``substeps``)."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        self.robot_id = spec.id
        self.p = DynamicParams.of(spec.params)
        self.substeps = substeps
        self.state: tuple[float, ...] = (
            *map(float, spec.initial),
            float(spec.initial_velocity[0]),
            float(spec.initial_velocity[1]),
        )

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
