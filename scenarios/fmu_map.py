"""A robot's ``fmu_map``: how the plant's quantities map to an FMU's variables, as the scenario
gives it (docs/fmus.md). What can be checked without the FMU is checked here, with the rest of
the scenario; ``plant.fmu.mapping`` resolves the result against the FMU's model description.

- ``inputs``: one of ``u1, u2`` (the model's own command), ``v, w``, ``tau_R, tau_L``,
  ``omega_R, omega_L`` (wheel speeds from (v, w) with ``wheel_radius_m`` and ``half_axle_m``);
- ``outputs``: ``x, y, theta`` and optionally ``v, w``; ``initial``: their start values;
- ``parameters``: robot parameter -> FMU parameter; ``displace``: inputs ``dx, dy, dtheta``;
- ``units``: FMU variable -> its unit, for variables whose model description declares none;
- ``set``: FMU parameter -> a value of its own type (a switch, a count);
- flat keys: ``substeps`` (the FMU parameter of its steps per tick), ``pose = "front" | "axle"``,
  ``angles = "rad" | "deg"`` (the unit of every angle and angular speed that declares none).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

from primitives.units import ANGLE, ANGULAR_SPEED, KNOWN, LENGTH, SPEED, TORQUE, lookup

# the input conventions: the names of the two inputs, and the models each one serves
INPUTS: Final[dict[tuple[str, str], tuple[str, ...]]] = {
    ("u1", "u2"): ("kinematic", "dynamic", "single_integrator"),
    ("v", "w"): ("kinematic",),
    ("tau_R", "tau_L"): ("dynamic",),
    ("omega_R", "omega_L"): ("kinematic",),
}
POSE: Final = ("x", "y", "theta")
VELOCITY: Final = ("v", "w")
DISPLACE: Final = ("dx", "dy", "dtheta")
WHEELS: Final = ("wheel_radius_m", "half_axle_m")  # a kinematic FMU robot's, for wheel speeds
NAMES: Final = ("inputs", "outputs", "initial", "parameters", "displace", "units")
SECTIONS: Final = (*NAMES, "set")
FLAT: Final[dict[str, tuple[str, ...] | None]] = {
    "substeps": None,
    "pose": ("front", "axle"),
    "angles": ("rad", "deg"),
}

# the quantity of each role (inputs u1, u2 depend on the model: ``input_quantities``)
ROLE_QUANTITY: Final[dict[str, str]] = {
    "x": LENGTH,
    "y": LENGTH,
    "theta": ANGLE,
    "v": SPEED,
    "w": ANGULAR_SPEED,
    "dx": LENGTH,
    "dy": LENGTH,
    "dtheta": ANGLE,
    "tau_R": TORQUE,
    "tau_L": TORQUE,
    "omega_R": ANGULAR_SPEED,
    "omega_L": ANGULAR_SPEED,
}
MODEL_INPUTS: Final[dict[str, tuple[str, str]]] = {
    "kinematic": (SPEED, ANGULAR_SPEED),
    "dynamic": (TORQUE, TORQUE),
    "single_integrator": (SPEED, SPEED),
}


def input_quantities(kind: tuple[str, str], model: str) -> tuple[str, str]:
    if kind == ("u1", "u2"):
        return MODEL_INPUTS[model]
    return (ROLE_QUANTITY[kind[0]], ROLE_QUANTITY[kind[1]])


SetValue = bool | int | float


@dataclass(frozen=True)
class FmuMapSpec:
    """A robot's mapping as the scenario gives it (roles -> FMU variable names)."""

    inputs: Mapping[str, str] = field(default_factory=dict)
    outputs: Mapping[str, str] | None = None  # None: not given (the FMU's outputs by role name)
    initial: Mapping[str, str] = field(default_factory=dict)
    parameters: Mapping[str, str] = field(default_factory=dict)
    displace: Mapping[str, str] = field(default_factory=dict)
    units: Mapping[str, str] = field(default_factory=dict)
    sets: Mapping[str, SetValue] = field(default_factory=dict)  # the ``set`` table
    substeps: str | None = None
    pose: str = "front"
    angles: str = "rad"

    def over(self, base: FmuMapSpec) -> FmuMapSpec:
        """This mapping on top of ``base`` (a builtin FMU's): a section that only renames roles
        of the base's updates it, any other replaces it; flat keys given here win."""

        def section(mine: Mapping[str, Any] | None, theirs: Mapping[str, Any] | None) -> Any:
            if not mine:
                return theirs
            if theirs and set(mine) <= set(theirs):
                return {**theirs, **mine}
            return dict(mine)

        return FmuMapSpec(
            inputs=section(self.inputs, base.inputs) or {},
            outputs=section(self.outputs, base.outputs),
            initial=section(self.initial, base.initial) or {},
            parameters=section(self.parameters, base.parameters) or {},
            displace=section(self.displace, base.displace) or {},
            units={**base.units, **self.units},
            sets={**base.sets, **self.sets},
            substeps=self.substeps or base.substeps,
            pose=self.pose if self.pose != "front" else base.pose,
            angles=self.angles if self.angles != "rad" else base.angles,
        )

    def variables(self) -> set[str]:
        """Every FMU variable the mapping names."""
        names = {
            n
            for table in (self.inputs, self.outputs or {}, self.initial, self.parameters)
            for n in table.values()
        }
        names |= set(self.displace.values()) | set(self.sets)
        return names | ({self.substeps} if self.substeps else set())


def read_fmu_map(
    raw: Any, where: str, model: str, params: Mapping[str, float]
) -> tuple[FmuMapSpec, list[str]]:
    """The typed mapping of ``raw`` and every problem it has that shows without the FMU, each
    under its key (``where`` is ``robots.<id>.fmu_map``)."""
    problems: list[str] = []
    if raw is None:
        return FmuMapSpec(), problems
    if not isinstance(raw, Mapping):
        return FmuMapSpec(), [f"{where}: must be a table ({', '.join(SECTIONS)}; flat keys)"]
    tables: dict[str, dict[str, Any]] = {}
    flat: dict[str, str] = {}
    for key, value in raw.items():
        if key == "substeps" and isinstance(value, Mapping):  # {substeps = "name"}, as before
            value = value.get("substeps", "")
        if key in FLAT:
            choices = FLAT[key]
            if not isinstance(value, str) or not value:
                problems.append(f"{where}.{key}: must be a string (got {value!r})")
            elif choices is not None and value not in choices:
                problems.append(
                    f"{where}.{key}: {value!r} is not one of {', '.join(map(repr, choices))}"
                )
            else:
                flat[key] = value
        elif key not in SECTIONS:
            problems.append(
                f"{where}.{key}: unknown key ({', '.join(SECTIONS)}; {', '.join(FLAT)})"
            )
        elif not isinstance(value, Mapping):
            problems.append(f"{where}.{key}: must be a table")
        else:
            tables[key] = _section(key, value, f"{where}.{key}", problems)
    _check_roles(tables, where, model, params, problems)
    spec = FmuMapSpec(
        inputs=tables.get("inputs", {}),
        outputs=tables.get("outputs"),
        initial=tables.get("initial", {}),
        parameters=tables.get("parameters", {}),
        displace=tables.get("displace", {}),
        units=tables.get("units", {}),
        sets=tables.get("set", {}),
        substeps=flat.get("substeps"),
        pose=flat.get("pose", "front"),
        angles=flat.get("angles", "rad"),
    )
    return spec, problems


def _section(key: str, table: Mapping[str, Any], where: str, problems: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in table.items():
        if key == "set":
            if isinstance(value, bool) or (
                isinstance(value, (int, float)) and math.isfinite(value)
            ):
                out[name] = value
            else:
                problems.append(
                    f"{where}.{name}: must be true, false or a finite number (got {value!r})"
                )
        elif not isinstance(value, str) or not value:
            problems.append(f"{where}.{name}: must be the name of an FMU variable (got {value!r})")
        elif key == "units" and lookup(value) is None:
            problems.append(f"{where}.{name}: unknown unit {value!r} (known: {', '.join(KNOWN)})")
        else:
            out[name] = value
    return out


def _check_roles(
    tables: Mapping[str, Mapping[str, Any]],
    where: str,
    model: str,
    params: Mapping[str, float],
    problems: list[str],
) -> None:
    if "inputs" in tables:  # (a builtin FMU's may be renamed in part: completed in the plant)
        names = tuple(tables["inputs"])
        kind = next((k for k in INPUTS if names and set(names) <= set(k)), None)
        if kind is None:
            choices = "; ".join(", ".join(k) for k in INPUTS)
            got = f"got {', '.join(names)}" if names else "empty"
            problems.append(f"{where}.inputs: {got}: map one of: {choices}")
        elif model not in INPUTS[kind]:
            problems.append(
                f"{where}.inputs: {', '.join(kind)} are inputs of {' or '.join(INPUTS[kind])} "
                f"robots, not of model {model!r}"
            )
    roles = {"outputs": (*POSE, *VELOCITY), "initial": (*POSE, *VELOCITY), "displace": DISPLACE}
    for section, allowed in roles.items():
        for role in tables.get(section, {}):
            if role not in allowed:
                problems.append(f"{where}.{section}.{role}: not a role ({', '.join(allowed)})")
    outputs = tables.get("outputs", {})
    if outputs and sum(r in outputs for r in VELOCITY) == 1:
        missing = next(r for r in VELOCITY if r not in outputs)
        problems.append(f"{where}.outputs.{missing}: map both v and w, or neither")
    initial = tables.get("initial", {})
    if any(r in initial for r in POSE) and not all(r in initial for r in POSE):
        problems.append(f"{where}.initial: map all of x, y, theta, or none")
    displace = tables.get("displace", {})
    if displace and not all(r in displace for r in DISPLACE):
        problems.append(f"{where}.displace: map all of dx, dy, dtheta, or none")
    for role in tables.get("parameters", {}):
        robot = where.removesuffix(".fmu_map")
        if role in WHEELS and model == "kinematic" and role not in params:
            problems.append(
                f"{where}.parameters.{role}: the robot has no {role}: give it ({robot}.{role})"
            )
        elif role not in params:
            problems.append(
                f"{where}.parameters.{role}: not a parameter of model {model!r} "
                f"({', '.join(params) or 'it has none'})"
            )
