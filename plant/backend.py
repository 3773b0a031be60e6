"""The robot backend contract, and the factory that picks a robot's backend from its spec.

A backend is one robot's dynamics: native (``plant.native``: the kinematic unicycle, the single
integrator, the dynamic robot of chapters 4-5) or an FMU instance (``plant.fmu``).
"""

from __future__ import annotations

from typing import Protocol

from plant.native import DynamicRobot, KinematicRobot, SingleIntegrator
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


def make_backend(spec: RobotSpec, substeps: int) -> RobotBackend:
    """The backend a robot spec asks for."""
    if spec.backend == "native" and spec.model == "kinematic":
        return KinematicRobot(spec, substeps)
    if spec.backend == "native" and spec.model == "single_integrator":
        return SingleIntegrator(spec, substeps)
    if spec.backend == "native" and spec.model == "dynamic":
        return DynamicRobot(spec, substeps)
    if spec.backend == "fmu":
        from plant.fmu import FmuRobot  # (fmpy is imported by FMU runs only)

        return FmuRobot(spec, substeps)
    raise ValueError(f"robot {spec.id}: no backend for model {spec.model!r} on {spec.backend!r}")
