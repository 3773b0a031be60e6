"""The base of formation-cosim: what every other package shares, importing none of them.

- ``primitives.errors``: the error hierarchy (``CosimError`` and its subclasses);
- ``primitives.geometry``: planar geometry (angles, rotations, the front point of (2.2));
- ``primitives.integrate``: fixed-step RK4 over one tick;
- ``primitives.profiles``: named velocity profiles of time (``Profile``, ``Held``);
- ``primitives.stats``: percentiles of plain lists.
"""

from primitives.errors import (
    BusError,
    BusTimeout,
    CosimError,
    DecodeError,
    FmuCallError,
    MissingExtra,
    OutputError,
    PlantError,
    RunError,
    ScenarioError,
    TraceError,
)
from primitives.geometry import (
    front_point_velocity,
    rotate,
    rotate_back,
    velocities_for_front_point,
    wrap_angle,
)
from primitives.integrate import integrate, rk4_step, rk4_unicycle
from primitives.profiles import Held, Profile, Step
from primitives.stats import Histogram

__all__ = [
    "BusError",
    "BusTimeout",
    "CosimError",
    "DecodeError",
    "FmuCallError",
    "Held",
    "Histogram",
    "MissingExtra",
    "OutputError",
    "PlantError",
    "Profile",
    "RunError",
    "ScenarioError",
    "Step",
    "TraceError",
    "front_point_velocity",
    "integrate",
    "rk4_step",
    "rk4_unicycle",
    "rotate",
    "rotate_back",
    "velocities_for_front_point",
    "wrap_angle",
]
