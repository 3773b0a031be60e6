"""FMU robot backend through fmpy: one FMI 2.0 co-simulation instance per robot.

The scenario maps plant roles to FMU variables (``fmu_map``): ``inputs`` u1, u2 (the command:
(v, w) or (tau_R, tau_L)), ``outputs`` x, y, theta, v, w (the measurement), ``initial`` (the
start values of the pose and velocities), ``parameters`` (robot parameter -> FMU variable) and
optionally ``substeps``. Names are resolved to value references once, against the model
description, and every problem (missing file, no co-simulation, missing variable, wrong
causality or type) is reported at once. Every FMI call goes through one checked place that
turns a failure into an ``FmuCallError`` naming the robot, the FMU, the call and the tick.
FMI camelCase stays in this module.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from primitives.errors import FmuCallError, PlantError, ScenarioError
from scenarios.schema import RobotSpec

ROLES = {
    "inputs": ("u1", "u2"),
    "outputs": ("x", "y", "theta", "v", "w"),
    "initial": ("x", "y", "theta", "v", "w"),
}


def fmu_path(spec: RobotSpec) -> Path:
    ref = spec.fmu
    if ref.startswith("builtin:"):
        from plant.fmus import builtin_fmu

        return builtin_fmu(ref.split(":", 1)[1])
    return Path(ref)


def resolve_mapping(spec: RobotSpec) -> dict[str, dict[str, str]]:
    """The robot's mapping: the builtin one for builtin FMUs, updated by the scenario's."""
    from plant.fmus import BUILTIN_MAP

    base: dict[str, dict[str, str]] = {}
    if spec.fmu.startswith("builtin:"):
        model = spec.fmu.split(":", 1)[1].removesuffix("-fmi3")
        base = {k: dict(v) for k, v in BUILTIN_MAP.get(model, {}).items()}
    for section, entries in (spec.fmu_map or {}).items():
        base.setdefault(section, {}).update(entries)
    return base


def check_fmu(spec: RobotSpec) -> list[str]:
    """Every problem of a robot's FMU and mapping, before the run."""
    from fmpy import read_model_description

    where = f"robots.{spec.id}"
    try:
        path = fmu_path(spec)
    except PlantError as exc:
        return [f"{where}.fmu: {exc}"]
    if not path.is_file():
        return [f"{where}.fmu: no such file {str(path)!r}"]
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises several types for a bad file
        return [f"{where}.fmu: {path.name} is not a readable FMU ({type(exc).__name__}: {exc})"]
    problems = []
    if md.fmiVersion not in ("2.0", "3.0"):
        problems.append(
            f"{where}.fmu: FMI {md.fmiVersion} is not supported (2.0 or 3.0 co-simulation)"
        )
    if md.coSimulation is None:
        problems.append(
            f"{where}.fmu: {path.name} has no co-simulation interface (model exchange only is not "
            "supported)"
        )
    variables = {v.name: v for v in md.modelVariables}
    mapping = resolve_mapping(spec)
    for section, roles in ROLES.items():
        entries = mapping.get(section, {})
        for role in roles:
            if role not in entries:
                problems.append(f"{where}.fmu_map.{section}.{role}: not mapped")
    wanted = {
        "inputs": ("input",),
        "outputs": ("output",),
        "initial": ("parameter", "input"),
        "parameters": ("parameter",),
        "substeps": ("parameter",),
        "displace": ("input",),
    }
    for section, entries in mapping.items():
        if section not in wanted:
            problems.append(
                f"{where}.fmu_map.{section}: unknown section (inputs, outputs, initial, "
                "parameters, substeps, displace)"
            )
            continue
        for role, name in entries.items():
            v = variables.get(name)
            if v is None:
                problems.append(
                    f"{where}.fmu_map.{section}.{role}: {path.name} has no variable {name!r}"
                )
            elif v.type not in ("Real", "Float64"):
                problems.append(
                    f"{where}.fmu_map.{section}.{role}: {name!r} is {v.type}, not Real (Float64)"
                )
            elif v.causality not in wanted[section]:
                problems.append(
                    f"{where}.fmu_map.{section}.{role}: {name!r} has causality {v.causality!r}, "
                    f"not {' or '.join(wanted[section])}"
                )
            if section == "parameters" and role not in spec.params:
                problems.append(
                    f"{where}.fmu_map.parameters.{role}: not a parameter of model {spec.model!r}"
                )
    return problems


class FmuRobot:
    """A robot stepped through its FMU (FMI 2.0 or 3.0 co-simulation, via fmpy)."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        problems = check_fmu(spec)
        if problems:
            raise ScenarioError(problems, f"robot {spec.id}")
        from fmpy import extract, read_model_description

        self.robot_id = spec.id
        self.path = fmu_path(spec)
        self.md = read_model_description(str(self.path))
        self._dir = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix=f"fmu-{spec.id}-"))
        vr = {v.name: v.valueReference for v in self.md.modelVariables}
        m = resolve_mapping(spec)
        self.vr_in = [vr[m["inputs"][r]] for r in ROLES["inputs"]]
        self.vr_out = [vr[m["outputs"][r]] for r in ROLES["outputs"]]
        disp = m.get("displace", {})
        self.vr_displace = (
            [vr[disp[r]] for r in ("dx", "dy", "dtheta")]
            if all(r in disp for r in ("dx", "dy", "dtheta"))
            else None
        )
        self._pending: tuple[float, float, float] | None = None
        self.tick = 0
        self.fmu: Any = None
        cs = self.md.coSimulation
        kwargs = {
            "guid": self.md.guid,
            "unzipDirectory": self._dir,
            "modelIdentifier": cs.modelIdentifier,
            "instanceName": spec.id,
        }
        if self.md.fmiVersion == "3.0":
            from fmpy.fmi3 import FMU3Slave

            self.fmu = FMU3Slave(**kwargs)
            self._call("instantiate")
            self._call("enterInitializationMode", startTime=0.0)
        else:
            from fmpy.fmi2 import FMU2Slave

            self.fmu = FMU2Slave(**kwargs)
            self._call("instantiate")
            self._call("setupExperiment", startTime=0.0)
            self._call("enterInitializationMode")
        init = [*spec.initial, *spec.initial_velocity]
        refs = [vr[m["initial"][r]] for r in ROLES["initial"]]
        values = [float(x) for x in init]
        for role, name in m.get("parameters", {}).items():
            refs.append(vr[name])
            values.append(float(spec.params[role]))
        if "substeps" in m.get("substeps", {}):
            refs.append(vr[m["substeps"]["substeps"]])
            values.append(float(substeps))
        self._set(refs, values)
        self._call("exitInitializationMode")
        self._last = tuple(self._get(self.vr_out))

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """The one place FMI functions are called: failures become FmuCallError."""
        from fmpy.fmi1 import FMICallException

        try:
            return getattr(self.fmu, name)(*args, **kwargs)
        except FMICallException as exc:
            raise FmuCallError(
                f"robot {self.robot_id}: FMU {self.path.name}: {exc.function} returned status "
                f"{exc.status} at tick {self.tick}",
                function=str(exc.function),
                status=str(exc.status),
            ) from None
        except OSError as exc:
            raise FmuCallError(
                f"robot {self.robot_id}: FMU {self.path.name}: {name} failed at tick {self.tick}: "
                f"{exc}",
                function=name,
                status="error",
            ) from None

    def _set(self, refs: list[int], values: list[float]) -> None:
        self._call("setFloat64" if self.md.fmiVersion == "3.0" else "setReal", refs, values)

    def _get(self, refs: list[int]) -> list[float]:
        return list(self._call("getFloat64" if self.md.fmiVersion == "3.0" else "getReal", refs))

    def measure(self) -> tuple[float, float, float, float, float]:
        x, y, th, v, w = self._last
        return (x, y, th, v, w)

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        self._set(self.vr_in, [u[0], u[1]])
        if self._pending is not None and self.vr_displace is not None:
            self._set(self.vr_displace, list(self._pending))
            self._pending = None
        self._call("doStep", currentCommunicationPoint=t0, communicationStepSize=h)
        self.tick += 1
        self._last = tuple(self._get(self.vr_out))

    def displace(self, dx: float, dy: float, dtheta: float) -> None:
        """Move the robot: the FMU adds it to its pose at the start of its next step (the plant
        measures the displaced pose now, as it does for native robots)."""
        if self.vr_displace is None:
            raise PlantError(
                f"robot {self.robot_id}: its FMU {self.path.name} has no displacement inputs (map "
                "fmu_map.displace dx, dy, dtheta)"
            )
        x, y, th, v, w = self._last
        self._last = (x + dx, y + dy, th + dtheta, v, w)
        self._pending = (dx, dy, dtheta)

    def close(self) -> None:
        if self.fmu is not None:
            try:
                self._call("terminate")
                self._call("freeInstance")
            except FmuCallError:
                pass
            self.fmu = None
        shutil.rmtree(self._dir, ignore_errors=True)


def validate_mapping(specs: Mapping[str, RobotSpec]) -> list[str]:
    return [p for s in specs.values() if s.backend == "fmu" for p in check_fmu(s)]
