"""FMU robot backend through fmpy: one FMI 2.0 or 3.0 co-simulation instance per robot.

The scenario maps the plant's quantities to FMU variables (``fmu_map``, docs/fmus.md):

- ``inputs``, one of: ``u1``, ``u2`` (the model's own command: (v, w) for kinematic robots,
  (tau_R, tau_L) for dynamic ones, (u_x, u_y) for the single integrator); ``v``, ``w``;
  ``tau_R``, ``tau_L``; ``omega_R``, ``omega_L`` (wheel angular speeds, from (v, w) with the
  robot's ``wheel_radius_m`` and ``half_axle_m``);
- ``outputs``: ``x``, ``y``, ``theta`` (required), ``v``, ``w`` (optional: without them the
  plant measures the commanded velocity, for kinematic inputs, or the one the pose moved at over
  the tick, for torques); without an ``outputs`` table, the FMU's outputs of those names;
- ``initial``: start values of x, y, theta, v, w (without a pose, the FMU must start at the
  scenario's initial pose, which is checked);
- ``parameters``: robot parameter -> FMU variable; ``displace``: inputs dx, dy, dtheta;
- flat keys: ``substeps`` (the FMU's parameter for its steps per tick), ``pose = "front" |
  "axle"`` (which point x, y are: the front point or the axle midpoint, ``d_m`` behind it),
  ``angles = "rad" | "deg"`` (every angle and angular speed the FMU exchanges).

Names are resolved to value references once, against the model description, and every problem
is reported at once (``check_fmu``), together with the FMU's parameters nothing maps (their
start values hold: ``Resolved.unmapped``). Every FMI call goes through one checked place that
turns a failure into an ``FmuCallError`` naming the robot, the FMU, the call and the tick. FMI
camelCase stays in this module.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from primitives.errors import FmuCallError, PlantError, ScenarioError
from primitives.geometry import wrap_angle
from scenarios.schema import RobotSpec

# the input conventions: the names of the two inputs, and the models each one serves
INPUTS: dict[tuple[str, str], tuple[str, ...]] = {
    ("u1", "u2"): ("kinematic", "dynamic", "single_integrator"),
    ("v", "w"): ("kinematic",),
    ("tau_R", "tau_L"): ("dynamic",),
    ("omega_R", "omega_L"): ("kinematic",),
}
POSE = ("x", "y", "theta")
VELOCITY = ("v", "w")
SECTIONS = ("inputs", "outputs", "initial", "parameters", "displace")
FLAT = {"substeps": None, "pose": ("front", "axle"), "angles": ("rad", "deg")}
WANTED = {
    "inputs": ("input",),
    "outputs": ("output",),
    "initial": ("parameter", "input"),
    "parameters": ("parameter",),
    "substeps": ("parameter",),
    "displace": ("input",),
}


def fmu_path(spec: RobotSpec) -> Path:
    ref = spec.fmu
    if ref.startswith("builtin:"):
        from plant.fmus import builtin_fmu

        return builtin_fmu(ref.split(":", 1)[1])
    return Path(ref)


def resolve_mapping(spec: RobotSpec) -> dict[str, Any]:
    """The robot's mapping: the builtin one for builtin FMUs, updated by the scenario's (a
    section of the scenario's replaces the builtin's where it names other roles)."""
    from plant.fmus import BUILTIN_MAP

    base: dict[str, Any] = {}
    if spec.fmu.startswith("builtin:"):
        model = spec.fmu.split(":", 1)[1].removesuffix("-fmi3")
        base = {k: dict(v) for k, v in BUILTIN_MAP.get(model, {}).items()}
    value: Any
    for key, value in (spec.fmu_map or {}).items():
        if key == "substeps" and isinstance(value, Mapping):  # {substeps = "name"}, as before
            value = value.get("substeps", "")
        if not isinstance(value, Mapping):
            base[key] = value
        elif key in base and set(value) <= set(base[key]):
            base[key].update(value)
        else:
            base[key] = dict(value)
    if isinstance(base.get("substeps"), Mapping):
        base["substeps"] = base["substeps"]["substeps"]
    return base


@dataclass
class Resolved:
    """A robot's mapping as value references, and what the plant converts."""

    inputs: tuple[str, str]
    vr_in: list[int]
    vr_pose: list[int]
    vr_velocity: list[int] | None  # None: not an output of the FMU
    initial: dict[str, int]
    parameters: list[tuple[int, float]]
    vr_substeps: int | None
    vr_displace: list[int] | None
    axle: bool
    degrees: bool
    unmapped: dict[str, Any] = field(default_factory=dict)  # FMU parameter -> its start value


def check_fmu(spec: RobotSpec) -> list[str]:
    """Every problem of a robot's FMU and mapping, before the run."""
    return inspect_mapping(spec)[1]


def inspect_mapping(spec: RobotSpec) -> tuple[Resolved | None, list[str]]:
    """The robot's resolved mapping (None where it has problems), and every problem."""
    from fmpy import read_model_description

    where = f"robots.{spec.id}"
    try:
        path = fmu_path(spec)
    except PlantError as exc:
        return None, [f"{where}.fmu: {exc}"]
    if not path.is_file():
        return None, [f"{where}.fmu: no such file {str(path)!r}"]
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises several types for a bad file
        return None, [
            f"{where}.fmu: {path.name} is not a readable FMU ({type(exc).__name__}: {exc})"
        ]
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
    m = resolve_mapping(spec)
    c = _MappingCheck(where, path.name, variables, problems)
    for key, value in m.items():
        if key in FLAT:
            if not isinstance(value, str):
                problems.append(f"{where}.fmu_map.{key}: must be a string")
            elif FLAT[key] is not None and value not in FLAT[key]:  # type: ignore[operator]
                problems.append(
                    f"{where}.fmu_map.{key}: {value!r} is not one of "
                    f"{', '.join(map(repr, FLAT[key] or ()))}"
                )
        elif key not in SECTIONS:
            problems.append(
                f"{where}.fmu_map.{key}: unknown key ({', '.join(SECTIONS)}; substeps, pose, "
                "angles)"
            )
        elif not isinstance(value, Mapping):
            problems.append(f"{where}.fmu_map.{key}: must be a table of FMU variable names")
    inputs = _inputs(c, spec, m.get("inputs", {}))
    outputs = dict(_table(m, "outputs"))
    if "outputs" not in m:  # none mapped: the FMU's outputs named x, y, theta (v, w)
        for role in (*POSE, *VELOCITY):
            v = variables.get(role)
            if v is not None and v.causality == "output":
                outputs[role] = role
    vr_pose = [c.ref("outputs", r, outputs.get(r)) for r in POSE]
    unknown = sorted(set(outputs) - {*POSE, *VELOCITY})
    problems += [f"{where}.fmu_map.outputs.{r}: not a role (x, y, theta, v, w)" for r in unknown]
    has_velocity = [r in outputs for r in VELOCITY]
    if any(has_velocity) and not all(has_velocity):
        missing = VELOCITY[has_velocity.index(False)]
        problems.append(f"{where}.fmu_map.outputs.{missing}: map both v and w, or neither")
    vr_velocity = [c.ref("outputs", r, outputs[r]) for r in VELOCITY] if all(has_velocity) else None
    initial = _table(m, "initial")
    problems += [
        f"{where}.fmu_map.initial.{r}: not a role (x, y, theta, v, w)"
        for r in sorted(set(initial) - {*POSE, *VELOCITY})
    ]
    initial_refs = {r: c.ref("initial", r, initial[r]) for r in (*POSE, *VELOCITY) if r in initial}
    if any(r in initial for r in POSE) and not all(r in initial for r in POSE):
        problems.append(f"{where}.fmu_map.initial: map all of x, y, theta, or none")
    parameters = []
    for role, name in _table(m, "parameters").items():
        ref = c.ref("parameters", role, name)
        if role not in spec.params:
            problems.append(
                f"{where}.fmu_map.parameters.{role}: not a parameter of model {spec.model!r}"
            )
        else:
            parameters.append((ref, float(spec.params[role])))
    substeps = m.get("substeps")
    vr_substeps = c.ref("substeps", "", substeps) if isinstance(substeps, str) else None
    disp = _table(m, "displace")
    vr_displace = (
        [c.ref("displace", r, disp[r]) for r in ("dx", "dy", "dtheta")]
        if all(r in disp for r in ("dx", "dy", "dtheta"))
        else None
    )
    axle = m.get("pose", "front") == "axle"
    if axle and "d_m" not in spec.params:
        problems.append(
            f"{where}.fmu_map.pose: 'axle' needs the robot's d_m (model {spec.model!r})"
        )
    if problems or inputs is None:
        return None, problems
    used = {
        name
        for table in (m.get(s) for s in SECTIONS)
        if isinstance(table, Mapping)
        for name in table.values()
    }
    used |= {outputs[r] for r in outputs} | ({substeps} if isinstance(substeps, str) else set())
    unmapped = {
        v.name: v.start
        for v in md.modelVariables
        if v.causality == "parameter" and v.variability != "constant" and v.name not in used
    }
    return (
        Resolved(
            inputs[0],
            inputs[1],
            vr_pose,
            vr_velocity,
            initial_refs,
            parameters,
            vr_substeps,
            vr_displace,
            axle,
            m.get("angles", "rad") == "deg",
            unmapped,
        ),
        [],
    )


def _table(m: Mapping[str, Any], key: str) -> Mapping[str, str]:
    value = m.get(key, {})
    return value if isinstance(value, Mapping) else {}


@dataclass
class _MappingCheck:
    """Resolves names to value references, recording each problem with its key."""

    where: str
    fmu: str
    variables: Mapping[str, Any]
    problems: list[str]

    def ref(self, section: str, role: str, name: Any) -> int:
        key = f"{self.where}.fmu_map.{section}" + (f".{role}" if role else "")
        if name is None:
            self.problems.append(f"{key}: not mapped")
            return -1
        v = self.variables.get(name)
        if v is None:
            self.problems.append(f"{key}: {self.fmu} has no variable {name!r}")
        elif v.type not in ("Real", "Float64"):
            self.problems.append(f"{key}: {name!r} is {v.type}, not Real (Float64)")
        elif v.causality not in WANTED[section]:
            self.problems.append(
                f"{key}: {name!r} has causality {v.causality!r}, not {' or '.join(WANTED[section])}"
            )
        else:
            return int(v.valueReference)
        return -1


def _inputs(
    c: _MappingCheck, spec: RobotSpec, table: Any
) -> tuple[tuple[str, str], list[int]] | None:
    key = f"{c.where}.fmu_map.inputs"
    names = tuple(table) if isinstance(table, Mapping) else ()
    kind = next((k for k in INPUTS if set(k) == set(names)), None)
    if kind is None:
        choices = "; ".join(", ".join(k) for k in INPUTS)
        c.problems.append(
            f"{key}: {'got ' + ', '.join(names) if names else 'not mapped'}: map one of: {choices}"
        )
        return None
    if spec.model not in INPUTS[kind]:
        c.problems.append(
            f"{key}: {', '.join(kind)} are inputs of {' or '.join(INPUTS[kind])} robots, not of "
            f"model {spec.model!r}"
        )
        return None
    if kind == ("omega_R", "omega_L"):
        for p in ("wheel_radius_m", "half_axle_m"):
            if p not in spec.params:
                c.problems.append(
                    f"robots.{spec.id}.{p}: wheel-speed inputs need the robot's {p} (converting "
                    "(v, w) to wheel speeds)"
                )
    refs = [c.ref("inputs", r, table[r]) for r in kind]
    return kind, refs


def describe_velocity(spec: RobotSpec, r: Resolved) -> str:
    """Where the plant's measured v, w of this robot come from (for the manifest)."""
    if r.vr_velocity is not None:
        return "fmu outputs"
    if spec.model == "dynamic":  # (torques: nothing else says how fast it goes)
        return "from the pose over each tick"
    return "commanded"


class FmuRobot:
    """A robot stepped through its FMU (FMI 2.0 or 3.0 co-simulation, via fmpy)."""

    def __init__(self, spec: RobotSpec, substeps: int) -> None:
        resolved, problems = inspect_mapping(spec)
        if problems or resolved is None:
            raise ScenarioError(problems, f"robot {spec.id}")
        from fmpy import extract, read_model_description

        self.robot_id = spec.id
        self.spec = spec
        self.map = resolved
        self.velocity_source = describe_velocity(spec, resolved)
        self.path = fmu_path(spec)
        self.md = read_model_description(str(self.path))
        self._dir = extract(str(self.path), unzipdir=tempfile.mkdtemp(prefix=f"fmu-{spec.id}-"))
        self.k = 180.0 / math.pi if resolved.degrees else 1.0  # plant's radians -> the FMU's
        self.d = float(spec.params.get("d_m", 0.0))
        self.vr_in = resolved.vr_in
        self.vr_out = resolved.vr_pose + (resolved.vr_velocity or [])
        self.vr_displace = resolved.vr_displace
        # the FMU speaks the plant's own quantities: no conversion on the way in or out
        self._plain_in = resolved.inputs == ("u1", "u2") or (
            resolved.inputs == ("v", "w") and not resolved.degrees
        )
        self._plain_out = (
            resolved.vr_velocity is not None and not resolved.axle and not resolved.degrees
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
        x, y, th = spec.initial
        if resolved.axle:
            x, y = x - self.d * math.cos(th), y - self.d * math.sin(th)
        v0, w0 = spec.initial_velocity
        start = {"x": x, "y": y, "theta": th * self.k, "v": v0, "w": w0 * self.k}
        refs = [resolved.initial[r] for r in start if r in resolved.initial]
        values = [start[r] for r in start if r in resolved.initial]
        for ref, value in resolved.parameters:
            refs.append(ref)
            values.append(value)
        if resolved.vr_substeps is not None:
            refs.append(resolved.vr_substeps)
            values.append(float(substeps))
        self._set(refs, values)
        self._call("exitInitializationMode")
        self._velocity = (v0, w0)
        self._last = self._read()
        self._fast = _stepper(self.fmu, self.md.fmiVersion, self.vr_in, self.vr_out)
        if "x" not in resolved.initial:  # nothing sets the start: it must be the scenario's
            got = self._last[:3]
            if any(abs(a - b) > 1e-9 * max(1.0, abs(b)) for a, b in zip(got, spec.initial)):
                self.close()
                wanted = ", ".join(f"{v:g}" for v in spec.initial)
                problem = (
                    f"robots.{spec.id}.fmu_map.initial: not mapped, and {self.path.name} starts "
                    f"at ({got[0]:g}, {got[1]:g}, {got[2]:g}), not at the scenario's initial "
                    f"({wanted}): map the FMU's start values (x, y, theta)"
                )
                raise ScenarioError([problem], f"robot {spec.id}")

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """The one place FMI functions are called through fmpy: failures become FmuCallError."""
        from fmpy.fmi1 import FMICallException

        try:
            return getattr(self.fmu, name)(*args, **kwargs)
        except FMICallException as exc:
            raise self._failure(str(exc.function), exc.status) from None
        except OSError as exc:
            raise FmuCallError(
                f"robot {self.robot_id}: FMU {self.path.name}: {name} failed at tick {self.tick}: "
                f"{exc}",
                function=name,
                status="error",
            ) from None

    def _failure(self, function: str, status: int) -> FmuCallError:
        return FmuCallError(
            f"robot {self.robot_id}: FMU {self.path.name}: {function} returned status {status} "
            f"at tick {self.tick}",
            function=function,
            status=str(status),
        )

    def _set(self, refs: list[int], values: list[float]) -> None:
        self._call("setFloat64" if self.md.fmiVersion == "3.0" else "setReal", refs, values)

    def _get(self, refs: list[int]) -> list[float]:
        return list(self._call("getFloat64" if self.md.fmiVersion == "3.0" else "getReal", refs))

    def _read(self) -> tuple[float, float, float, float, float]:
        """The FMU's outputs as the plant's front-point pose and velocities (radians)."""
        return self._convert(self._get(self.vr_out))

    def _convert(self, out: list[float]) -> tuple[float, float, float, float, float]:
        if self._plain_out:
            return (out[0], out[1], out[2], out[3], out[4])
        th = out[2] / self.k
        x, y = out[0], out[1]
        if self.map.axle:
            x, y = x + self.d * math.cos(th), y + self.d * math.sin(th)
        v, w = (out[3], out[4] / self.k) if len(out) == 5 else self._velocity
        return (x, y, th, v, w)

    def measure(self) -> tuple[float, float, float, float, float]:
        x, y, th, v, w = self._last
        return (x, y, th, v, w)

    def _command(self, u: tuple[float, ...]) -> list[float]:
        if self.map.inputs == ("omega_R", "omega_L"):
            r, b = self.spec.params["wheel_radius_m"], self.spec.params["half_axle_m"]
            return [(u[0] + b * u[1]) / r * self.k, (u[0] - b * u[1]) / r * self.k]
        if self.map.inputs == ("v", "w"):
            return [u[0], u[1] * self.k]
        return [u[0], u[1]]

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        inputs = [u[0], u[1]] if self._plain_in else self._command(u)
        fast = self._fast
        if fast is not None and self._pending is None:  # the tick's three calls in one
            out = fast.step(inputs[0], inputs[1], t0, h)
            if out is None:
                raise self._failure(*fast.failed)
            self.tick += 1
            if self._plain_out:
                self._last = out
                return
            raw: list[float] | None = list(out)
        else:
            self._set(self.vr_in, inputs)
            if self._pending is not None and self.vr_displace is not None:
                self._set(self.vr_displace, list(self._pending))
                self._pending = None
            self._call("doStep", currentCommunicationPoint=t0, communicationStepSize=h)
            self.tick += 1
            raw = None
        self._outputs_after_step(raw, u, h)

    def _outputs_after_step(self, raw: list[float] | None, u: tuple[float, ...], h: float) -> None:
        """The measurement after a step from the FMU's outputs (``raw``, or read now)."""
        if raw is None:
            raw = self._get(self.vr_out)
        if self.map.vr_velocity is not None:
            self._last = self._convert(raw)
            return
        before = self._last
        if self.velocity_source == "commanded":
            self._velocity = (u[0], u[1])
            self._last = self._convert(raw)
        else:  # the axle midpoint's velocity over the tick just stepped
            self._velocity = (0.0, 0.0)
            self._last = self._convert(raw)
            self._velocity = self._axle_velocity(before, self._last, h)
            self._last = (*self._last[:3], *self._velocity)

    def _axle_velocity(
        self, before: tuple[float, ...], after: tuple[float, ...], h: float
    ) -> tuple[float, float]:
        (x0, y0, th0), (x1, y1, th1) = before[:3], after[:3]
        x0, y0 = x0 - self.d * math.cos(th0), y0 - self.d * math.sin(th0)
        x1, y1 = x1 - self.d * math.cos(th1), y1 - self.d * math.sin(th1)
        dth = wrap_angle(th1 - th0)
        mid = th0 + dth / 2
        return (((x1 - x0) * math.cos(mid) + (y1 - y0) * math.sin(mid)) / h, dth / h)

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
        if self.map.axle:  # the front point moves by (dx, dy): the axle midpoint by this
            dx -= self.d * (math.cos(th + dtheta) - math.cos(th))
            dy -= self.d * (math.sin(th + dtheta) - math.sin(th))
        self._pending = (dx, dy, dtheta * self.k)

    def close(self) -> None:
        if self.fmu is not None:
            try:
                self._call("terminate")
                self._call("freeInstance")
            except FmuCallError:
                pass
            self.fmu = None
        shutil.rmtree(self._dir, ignore_errors=True)


def _stepper(fmu: Any, version: str, vr_in: list[int], vr_out: list[int]) -> Any:
    """``plant._fmi_step``'s one-call tick for this instance, or None where it is not built (the
    tick then takes fmpy's three calls: the same calls and values, slower)."""
    try:
        from plant import _fmi_step  # type: ignore[attr-defined]  # (a C extension, no stub)
    except ImportError:
        return None
    import ctypes

    names = (
        ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal")
        if version == "2.0"
        else ("fmi3SetFloat64", "fmi3DoStep", "fmi3GetFloat64")
    )
    functions = [ctypes.cast(getattr(fmu.dll, n), ctypes.c_void_p).value for n in names]
    instance = fmu.component.value if hasattr(fmu.component, "value") else fmu.component
    return _fmi_step.Stepper(2 if version == "2.0" else 3, *functions, instance, vr_in, vr_out)


def validate_mapping(specs: Mapping[str, RobotSpec]) -> list[str]:
    return [p for s in specs.values() if s.backend == "fmu" for p in check_fmu(s)]


def validate_instances(
    specs: Mapping[str, RobotSpec], substeps: int
) -> tuple[list[str], dict[str, dict[str, Any]]]:
    """Every problem that shows once each FMU is instantiated and initialised as the run will
    (a start pose that is not the scenario's, a failing call), and each robot's FMU parameters
    that nothing maps, with their start values: for ``formation check``."""
    problems: list[str] = []
    unmapped: dict[str, dict[str, Any]] = {}
    for spec in specs.values():
        if spec.backend != "fmu":
            continue
        try:
            robot = FmuRobot(spec, substeps)
        except ScenarioError as exc:
            problems += exc.problems
            continue
        except (FmuCallError, PlantError) as exc:
            problems.append(f"robots.{spec.id}.fmu: {exc}")
            continue
        unmapped[spec.id] = robot.map.unmapped
        robot.close()
    return problems, unmapped
