"""Robots as FMUs (FMI 2.0 and 3.0 co-simulation, through fmpy): the mapping of a robot's
quantities to an FMU's variables (``mapping``), the FMU robot the plant steps (``robot``), the
process that hosts FMUs apart from the plant (``host``), the check of a mapping by how the robot
moves (``motion``), the project's own FMUs (``builtin``) and ``formation fmu inspect``
(``inspect``). docs/fmus.md tells how to map an FMU."""

from plant.fmu.host import ISOLATION_ENV, LocalHost
from plant.fmu.isolated import FmuHost, make_host
from plant.fmu.mapping import ResolvedMap, describe_velocity, fmu_path, resolve
from plant.fmu.robot import FmuRobot, MotionGuard

__all__ = [
    "ISOLATION_ENV",
    "FmuHost",
    "FmuRobot",
    "LocalHost",
    "MotionGuard",
    "ResolvedMap",
    "describe_velocity",
    "fmu_path",
    "make_host",
    "resolve",
]
