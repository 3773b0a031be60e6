"""A robot's ``fmu_map`` resolved against its FMU's model description, once per run: value
references, FMI types, each variable's unit, and the start values in the FMU's own units.

Units: a mapped variable's unit is the one its model description declares (``unit``, or its
declared type's; FMI 2 and 3 ``UnitDefinitions`` with their base unit's factor and offset), or,
where it declares none, the one the mapping gives it (``units``), or for angles and angular
speeds the shorthand ``angles = "deg"``; else the project's SI unit. A unit that does not fit
the quantity, a given unit that contradicts a declared one, and a declared unit that is
neither known nor defined are problems, each under its key.

Every problem is reported at once (``resolve`` returns them all).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from plant.fmu.instance import FLOAT64, INTEGERS, NUMERIC
from plant.fmu.units import UnitsOfVariables
from primitives.errors import PlantError
from primitives.units import (
    ANGULAR_SPEED,
    COUNT,
    INERTIA,
    LENGTH,
    MASS,
    TORQUE,
    Unit,
)
from scenarios.fmu_map import (
    DISPLACE,
    INPUTS,
    POSE,
    ROLE_QUANTITY,
    VELOCITY,
    FmuMapSpec,
    SetValue,
    input_quantities,
    read_fmu_map,
)
from scenarios.schema import RobotSpec

# what each section needs of a variable: its causality, and the types it may have
WANTED: Final[dict[str, tuple[tuple[str, ...], tuple[str, ...]]]] = {
    "inputs": (("input",), FLOAT64),
    "outputs": (("output",), FLOAT64),
    "displace": (("input",), FLOAT64),
    "initial": (("parameter", "input"), NUMERIC),
    "parameters": (("parameter",), NUMERIC),
    "substeps": (("parameter",), (*FLOAT64, "Float32", *INTEGERS)),
    "set": (("parameter", "input"), NUMERIC),
}
# the quantity of each robot parameter an FMU may take (friction coefficients have none the
# project converts: they go as the scenario gives them)
PARAM_QUANTITY: Final[dict[str, str]] = {
    "d_m": LENGTH,
    "wheel_radius_m": LENGTH,
    "half_axle_m": LENGTH,
    "mass_kg": MASS,
    "inertia_kgm2": INERTIA,
    "disturbance_v_nm": TORQUE,
    "disturbance_w_nm": TORQUE,
    "disturbance_v_omega_radps": ANGULAR_SPEED,
    "disturbance_w_omega_radps": ANGULAR_SPEED,
}
PLAIN: Final = Unit("", (0, 0, 0, 0))  # a value passed as it is
# where a variable's unit comes from


@dataclass(frozen=True)
class Variable:
    """A mapped FMU variable: its name, value reference, FMI type and unit."""

    name: str
    vr: int
    type: str
    unit: Unit


@dataclass(frozen=True)
class StartValue:
    """A value set before the FMU's initialisation ends, in the FMU's unit and type."""

    vr: int
    type: str
    value: float | int | bool
    name: str


@dataclass(frozen=True)
class ResolvedMap:
    """A robot's mapping, resolved: what the plant converts, and what the FMU is given."""

    robot: str
    path: Path
    fmi_version: str
    guid: str
    model_identifier: str
    kind: tuple[str, str]  # the input roles
    inputs: tuple[Variable, Variable]
    pose: tuple[Variable, Variable, Variable]
    velocity: tuple[Variable, Variable] | None  # None: not an output of the FMU
    initial: Mapping[str, Variable]
    displace: tuple[Variable, Variable, Variable] | None
    axle: bool
    start: tuple[StartValue, ...]
    units: Mapping[str, tuple[str, str]]  # variable -> (its unit, whence: declared, given, ...)
    unmapped: Mapping[str, Any] = field(default_factory=dict)  # FMU parameter -> start value

    @property
    def outputs(self) -> tuple[Variable, ...]:
        return self.pose + (self.velocity or ())

    def plan(self) -> dict[str, Any]:
        """What the process hosting the FMU needs to make the instance (plain data)."""
        return {
            "robot": self.robot,
            "path": str(self.path),
            "fmi": self.fmi_version,
            "guid": self.guid,
            "model_identifier": self.model_identifier,
            "start": [[s.vr, s.type, s.value, s.name] for s in self.start],
            "vr_in": [v.vr for v in self.inputs],
            "vr_out": [v.vr for v in self.outputs],
        }


def fmu_path(spec: RobotSpec) -> Path:
    ref = spec.fmu
    if ref.startswith("builtin:"):
        from plant.fmu.builtin import builtin_fmu

        return builtin_fmu(ref.split(":", 1)[1])
    return Path(ref)


def mapping_spec(spec: RobotSpec) -> FmuMapSpec:
    """The robot's mapping: the builtin one for builtin FMUs, the scenario's over it."""
    given, _ = read_fmu_map(spec.fmu_map, f"robots.{spec.id}.fmu_map", spec.model, spec.params)
    if spec.fmu.startswith("builtin:"):
        from plant.fmu.builtin import builtin_map

        return given.over(builtin_map(spec.fmu.split(":", 1)[1]))
    return given


def read_description(spec: RobotSpec) -> tuple[Any, Path | None, list[str]]:
    """The FMU's model description (fmpy's), or the problems that keep it from being read."""
    from fmpy import read_model_description

    where = f"robots.{spec.id}.fmu"
    try:
        path = fmu_path(spec)
    except PlantError as exc:
        return None, None, [f"{where}: {exc}"]
    if not path.is_file():
        return None, path, [f"{where}: no such file {str(path)!r}"]
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises several types for a bad file
        problem = f"{where}: {path.name} is not a readable FMU ({type(exc).__name__}: {exc})"
        return None, path, [problem]
    problems = []
    if md.fmiVersion not in ("2.0", "3.0"):
        problems.append(f"{where}: FMI {md.fmiVersion} is not supported (2.0 or 3.0 co-simulation)")
    if md.coSimulation is None:
        problems.append(
            f"{where}: {path.name} has no co-simulation interface (model exchange only is not "
            "supported)"
        )
    return md, path, problems


def resolve(spec: RobotSpec, substeps: int) -> tuple[ResolvedMap | None, list[str]]:
    """The robot's resolved mapping (None where it has problems), and every problem."""
    md, path, problems = read_description(spec)
    if md is None or path is None or problems:
        return None, problems
    m = mapping_spec(spec)
    r = _Resolver(spec, m, path.name, md)
    resolved = r.resolve(path, substeps)
    return (None, r.problems) if r.problems or resolved is None else (resolved, [])


class _Resolver(UnitsOfVariables):
    """Resolves names to typed variables with units, recording each problem with its key."""

    def __init__(self, spec: RobotSpec, m: FmuMapSpec, fmu: str, md: Any) -> None:
        self.spec = spec
        self.m = m
        self.fmu = fmu
        self.md = md
        self.where = f"robots.{spec.id}.fmu_map"
        self.variables = {v.name: v for v in md.modelVariables}
        self.defined = {u.name: u for u in md.unitDefinitions}
        self.problems: list[str] = []
        self.units: dict[str, tuple[str, str]] = {}

    def add(self, key: str, message: str) -> None:
        problem = f"{key}: {message}"
        if problem not in self.problems:
            self.problems.append(problem)

    def resolve(self, path: Path, substeps: int) -> ResolvedMap | None:
        m, spec = self.m, self.spec
        kind = next((k for k in INPUTS if set(k) == set(m.inputs)), None)
        if kind is None:
            choices = "; ".join(", ".join(k) for k in INPUTS)
            got = f"got {', '.join(m.inputs)}" if m.inputs else "not mapped"
            self.add(f"{self.where}.inputs", f"{got}: map one of: {choices}")
        elif spec.model not in INPUTS[kind]:
            self.add(
                f"{self.where}.inputs",
                f"{', '.join(kind)} are inputs of {' or '.join(INPUTS[kind])} robots, not of "
                f"model {spec.model!r}",
            )
            kind = None
        if kind == ("omega_R", "omega_L"):
            for p in ("wheel_radius_m", "half_axle_m"):
                if p not in spec.params:
                    self.add(
                        f"robots.{spec.id}.{p}",
                        f"wheel-speed inputs need the robot's {p} (converting (v, w) to wheel "
                        "speeds)",
                    )
        quantities = input_quantities(kind, spec.model) if kind else (COUNT, COUNT)
        inputs = tuple(
            self.var("inputs", r, m.inputs.get(r), q)
            for r, q in zip(kind or ("u1", "u2"), quantities)
        )
        outputs = dict(m.outputs or {})
        if m.outputs is None:  # none mapped: the FMU's outputs named x, y, theta (v, w)
            for role in (*POSE, *VELOCITY):
                v = self.variables.get(role)
                if v is not None and v.causality == "output":
                    outputs[role] = role
        pose = tuple(self.var("outputs", r, outputs.get(r), ROLE_QUANTITY[r]) for r in POSE)
        has_velocity = [r in outputs for r in VELOCITY]
        if any(has_velocity) and not all(has_velocity):
            missing = VELOCITY[has_velocity.index(False)]
            self.add(f"{self.where}.outputs.{missing}", "map both v and w, or neither")
        velocity = (
            tuple(self.var("outputs", r, outputs[r], ROLE_QUANTITY[r]) for r in VELOCITY)
            if all(has_velocity)
            else None
        )
        initial = {
            r: self.var("initial", r, m.initial[r], ROLE_QUANTITY[r])
            for r in (*POSE, *VELOCITY)
            if r in m.initial
        }
        displace = (
            tuple(self.var("displace", r, m.displace[r], ROLE_QUANTITY[r]) for r in DISPLACE)
            if m.displace
            else None
        )
        axle = m.pose == "axle"
        if axle and "d_m" not in spec.params:
            self.add(f"{self.where}.pose", f"'axle' needs the robot's d_m (model {spec.model!r})")
        start = self.start_values(initial, axle, substeps)
        self.check_units_table(outputs)
        if self.problems or kind is None:
            return None
        cs = self.md.coSimulation
        return ResolvedMap(
            robot=spec.id,
            path=path,
            fmi_version=self.md.fmiVersion,
            guid=self.md.guid if self.md.fmiVersion == "2.0" else self.md.instantiationToken,
            model_identifier=cs.modelIdentifier,
            kind=kind,
            inputs=(inputs[0], inputs[1]),
            pose=(pose[0], pose[1], pose[2]),
            velocity=None if velocity is None else (velocity[0], velocity[1]),
            initial=initial,
            displace=None if displace is None else (displace[0], displace[1], displace[2]),
            axle=axle,
            start=start,
            units=dict(self.units),
            unmapped=self.unmapped(outputs),
        )

    # --- variables -----------------------------------------------------------------------
    def var(self, section: str, role: str, name: Any, quantity: str | None) -> Variable:
        key = f"{self.where}.{section}" + (f".{role}" if role else "")
        causalities, types = WANTED[section]
        if name is None:
            self.add(key, "not mapped")
            return Variable("", -1, "", PLAIN)
        v = self.variables.get(name)
        if v is None:
            self.add(key, f"{self.fmu} has no variable {name!r}")
        elif v.type not in types:
            wanted = "Real (Float64)" if types == FLOAT64 else ", ".join(types)
            self.add(key, f"{name!r} is {v.type}, not {wanted}")
        elif v.causality not in causalities:
            self.add(key, f"{name!r} has causality {v.causality!r}, not {' or '.join(causalities)}")
        else:
            unit = self.unit(v, quantity, role or section) if quantity else PLAIN
            if quantity is None and name in self.m.units:
                self.add(
                    f"{self.where}.units.{name}",
                    f"the robot's {role or section} has no unit the project converts (it is "
                    "given as the scenario has it)",
                )
            return Variable(name, int(v.valueReference), v.type, unit)
        return Variable(str(name), -1, "", PLAIN)

    # --- start values ----------------------------------------------------------------------
    def start_values(
        self, initial: Mapping[str, Variable], axle: bool, substeps: int
    ) -> tuple[StartValue, ...]:
        spec, m = self.spec, self.m
        out: list[StartValue] = []
        x, y, th = spec.initial
        if axle:
            d = float(spec.params.get("d_m", 0.0))
            x, y = x - d * math.cos(th), y - d * math.sin(th)
        v0, w0 = spec.initial_velocity
        pose = {"x": x, "y": y, "theta": th, "v": v0, "w": w0}
        for role, var in initial.items():
            out.append(self.typed("initial", role, var, var.unit.to_unit(pose[role])))
        for role, name in m.parameters.items():
            quantity = PARAM_QUANTITY.get(role)
            var = self.var("parameters", role, name, quantity)
            if role in spec.params:
                out.append(
                    self.typed("parameters", role, var, var.unit.to_unit(float(spec.params[role])))
                )
        if m.substeps:
            var = self.var("substeps", "", m.substeps, None)
            out.append(self.typed("substeps", "", var, substeps))
        for name, value in m.sets.items():
            var = self.var("set", name, name, None)
            out.append(self.typed("set", name, var, value))
        return tuple(out)

    def typed(self, section: str, role: str, var: Variable, value: SetValue) -> StartValue:
        """``value`` as the variable's FMI type takes it (a problem where it cannot)."""
        key = f"{self.where}.{section}" + (f".{role}" if role else "")
        if var.vr < 0:
            return StartValue(-1, "", 0.0, var.name)
        if var.type == "Boolean":
            if isinstance(value, bool) or value in (0, 1):
                return StartValue(var.vr, var.type, bool(value), var.name)
            self.add(key, f"{var.name!r} is Boolean: {value!r} is neither true nor false")
        elif var.type in INTEGERS:
            lo, hi = INTEGERS[var.type]
            if isinstance(value, bool):
                value = int(value)
            if not float(value).is_integer():
                self.add(key, f"{var.name!r} is {var.type}: {value!r} is not a whole number")
            elif not lo <= int(value) <= hi:
                self.add(key, f"{var.name!r} is {var.type}: {int(value)} is outside {lo}..{hi}")
            else:
                return StartValue(var.vr, var.type, int(value), var.name)
        elif isinstance(value, bool) and section == "set":
            self.add(key, f"{var.name!r} is {var.type}, not Boolean: give a number")
        else:
            return StartValue(var.vr, var.type, float(value), var.name)
        return StartValue(-1, "", 0.0, var.name)

    def unmapped(self, outputs: Mapping[str, str]) -> dict[str, Any]:
        used = self.m.variables() | set(outputs.values())
        return {
            v.name: v.start
            for v in self.md.modelVariables
            if v.causality == "parameter" and v.variability != "constant" and v.name not in used
        }


def describe_velocity(model: str, resolved: ResolvedMap) -> str:
    """Where the plant's measured v, w of this robot come from (for the manifest)."""
    if resolved.velocity is not None:
        return "fmu outputs"
    if model == "dynamic":  # (torques: nothing else says how fast it goes)
        return "from the pose over each tick"
    return "commanded"
