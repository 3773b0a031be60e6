"""``formation check`` tries each FMU robot's mapping by how it moves.

From its start pose, the robot's FMU is stepped one tick for a few test commands (straight
ahead and turns to the left; for torques, a push on both wheels and on the right one), each on a
fresh instance, through the very conversions a run makes, and its motion is compared with the
native model the scenario gives the robot. Where they differ, each likely mistake is simulated:
the native model behind an FMU whose variables really are as the mistake says (an angle in the
other unit, the inputs or wheels swapped, the turn's sign reversed, the axle midpoint taken for
the front point or the reverse, a wheel radius or half axle off by the factor that fits), seen
through the mapping as written. The mistake whose simulation moves as the FMU did is named,
with both figures. A start pose that is not applied shows when the instance is made.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Final

from plant.fmu.host import Host
from plant.fmu.mapping import ResolvedMap, Variable
from plant.fmu.robot import FmuRobot
from plant.fmu.simulated import SimulatedHost, Truth
from primitives.errors import FmuCallError, PlantError, ScenarioError
from primitives.units import ANGLE, ANGULAR_SPEED, Unit, lookup
from scenarios.schema import RobotSpec, Scenario

TOLERANCE: Final = 0.01  # a test matches within 1 % of the model's motion in the tick
ALTERNATIVE: Final = {"rad": "deg", "deg": "rad", "rad/s": "deg/s", "deg/s": "rad/s",
                      "1/s": "deg/s", "rpm": "rad/s"}  # fmt: skip


@dataclass(frozen=True)
class Test:
    name: str
    command: tuple[float, float]


def tests_for(spec: RobotSpec) -> list[Test]:
    """The test commands of a robot's model."""
    if spec.model == "dynamic":
        tau = 0.25 * spec.params["wheel_radius_m"] * spec.params["mass_kg"]
        return [
            Test("a push on both wheels", (tau, tau)),
            Test("a push on the right wheel", (tau, 0.0)),
        ]
    if spec.model == "single_integrator":
        return [Test("along x", (0.5, 0.0)), Test("along y", (0.0, 0.5))]
    return [
        Test("straight ahead", (0.5, 0.0)),
        Test("a turn to the left in place", (0.0, 0.5)),
        Test("a turn to the left", (0.5, 0.5)),
    ]


@dataclass
class Motion:
    """What a robot did in one tick: its front point's displacement, its turn, its velocity's
    change (where the FMU outputs velocities)."""

    dx: float
    dy: float
    dtheta: float
    dv: float | None = None
    dw: float | None = None

    def distance(self) -> float:
        return math.hypot(self.dx, self.dy)

    def describe(self) -> str:
        return f"moved {self.distance():.4g} m and turned {self.dtheta:+.4g} rad"


def motion_of(before: Sequence[float], after: Sequence[float], velocities: bool) -> Motion:
    return Motion(
        after[0] - before[0],
        after[1] - before[1],
        after[2] - before[2],
        after[3] - before[3] if velocities else None,
        after[4] - before[4] if velocities else None,
    )


def residual(got: Motion, model: Motion, d: float, dynamic: bool) -> float:
    """How far ``got`` is from ``model``, relative to the model's motion (0: the same)."""
    scale = model.distance() + (d + 1.0) * abs(model.dtheta) + 1e-12
    pose = max(math.hypot(got.dx - model.dx, got.dy - model.dy), abs(got.dtheta - model.dtheta))
    res = pose / scale
    if dynamic and got.dv is not None and model.dv is not None and got.dw is not None:
        assert model.dw is not None
        vscale = abs(model.dv) + abs(model.dw) + 1e-12
        res = min(res, max(abs(got.dv - model.dv), abs(got.dw - model.dw)) / vscale)
    return res


# --- a simulated FMU: the native model behind given conventions --------------------------------


# --- the hypotheses ----------------------------------------------------------------------------


@dataclass
class Hypothesis:
    """A likely mistake: what it says, and the truth that simulates it (``fit``: a factor fitted
    to the FMU's motion, for a wheel radius or half axle)."""

    says: Callable[[float], str]
    truth: Callable[[float], Truth]
    fit: Callable[[list[Motion], list[Motion]], float] | None = None


def _alternative(unit: Unit) -> Unit | None:
    name = ALTERNATIVE.get(unit.name)
    return None if name is None else lookup(name)


def _units_hypothesis(vars_: list[Variable], what: str) -> Hypothesis | None:
    alts = [(v, _alternative(v.unit)) for v in vars_]
    if not vars_ or any(a is None for _, a in alts):
        return None
    truth = Truth(units={v.vr: a for v, a in alts if a is not None})
    names = ", ".join(f'{v.name} = "{a.name}"' for v, a in alts if a is not None)
    mapped = ", ".join(sorted({v.unit.name for v in vars_}))
    really = ", ".join(sorted({a.name for _, a in alts if a is not None}))
    return Hypothesis(
        lambda _: (
            f"an angle in the wrong unit: {what} in {really} for the FMU, not {mapped} as mapped "
            f"(units = {{ {names} }})"
        ),
        lambda _: truth,
    )


def hypotheses(spec: RobotSpec, m: ResolvedMap) -> list[Hypothesis]:
    """The mistakes worth simulating for this robot's model and mapping."""
    out: list[Hypothesis] = []
    angle_in = [v for v in m.inputs if v.unit.fits(ANGULAR_SPEED) and not v.unit.fits(ANGLE)]
    if spec.model != "kinematic":
        angle_in = []
    elif m.kind in (("u1", "u2"), ("v", "w")):
        angle_in = [m.inputs[1]]
    heading = [m.pose[2], *([m.initial["theta"]] if "theta" in m.initial else [])]
    turn_out = [m.velocity[1]] if m.velocity is not None else []
    plural = len(angle_in) > 1
    turn_in = f"its turn input{'s' if plural else ''} ({', '.join(v.name for v in angle_in)})"
    for group, what in (
        (angle_in, f"{turn_in} {'are' if plural else 'is'}"),
        (heading, f"its heading ({', '.join(v.name for v in heading)}) is"),
        (turn_out, f"its turn rate output ({', '.join(v.name for v in turn_out)}) is"),
        (angle_in + heading + turn_out, "every angle and angular speed it exchanges is"),
    ):  # fmt: skip
        h = _units_hypothesis(group, what)
        if h is not None:
            out.append(h)
    names = f"{m.inputs[0].name}, {m.inputs[1].name}"
    if m.kind in (("omega_R", "omega_L"), ("tau_R", "tau_L")) or spec.model == "dynamic":
        out.append(Hypothesis(
            lambda _: f"the wheels swapped (or the turn's sign reversed): map {m.kind[0]} to "
            f"{m.inputs[1].name} and {m.kind[1]} to {m.inputs[0].name}",
            lambda _: Truth(swap=True),
        ))  # fmt: skip
    elif spec.model == "kinematic":
        out.append(Hypothesis(
            lambda _: f"the inputs swapped: {names} take (w, v), not (v, w): map "
            f"{m.kind[0]} to {m.inputs[1].name} and {m.kind[1]} to {m.inputs[0].name}",
            lambda _: Truth(swap=True),
        ))  # fmt: skip
        out.append(Hypothesis(
            lambda _: f"the turn's sign reversed: {m.inputs[1].name} turns right for a "
            "positive value (the project's w turns left, counter-clockwise)",
            lambda _: Truth(negate_turn=True),
        ))  # fmt: skip
    if "d_m" in spec.params and spec.params["d_m"] > 0:
        point = (
            ("the axle midpoint", "the front point")
            if not m.axle
            else ("the front point", "the axle midpoint")
        )
        fix = 'pose = "axle"' if not m.axle else 'pose = "front"'
        out.append(Hypothesis(
            lambda _: f"{point[0]} taken for {point[1]}: its x, y are {point[0]}'s ({fix})",
            lambda _: Truth(axle=not m.axle),
        ))  # fmt: skip
    wheels = m.kind == ("omega_R", "omega_L") or spec.model == "dynamic"
    if wheels and "wheel_radius_m" in spec.params:
        r = spec.params["wheel_radius_m"]
        out.append(Hypothesis(
            lambda f: f"a wheel radius off: the FMU's is {r * f:.4g} m, the robot's wheel_radius_m "
            f"{r:g} m (map it: parameters = {{ wheel_radius_m = ... }}, or set it right)",
            lambda f: Truth(radius=f),
            _fit_radius(spec.model == "dynamic"),
        ))  # fmt: skip
    if wheels and "half_axle_m" in spec.params:
        b = spec.params["half_axle_m"]
        out.append(Hypothesis(
            lambda f: f"a half axle off: the FMU's is {b * f:.4g} m, the robot's half_axle_m "
            f"{b:g} m (map it: parameters = {{ half_axle_m = ... }}, or set it right)",
            lambda f: Truth(half_axle=f),
            _fit_axle(spec.model == "dynamic"),
        ))  # fmt: skip
    return out


def _ratio(a: float, b: float) -> float:
    return a / b if abs(b) > 1e-300 and math.isfinite(a / b) and a / b > 0 else 1.0


def _fit_radius(dynamic: bool) -> Callable[[list[Motion], list[Motion]], float]:
    def fit(got: list[Motion], model: list[Motion]) -> float:
        # straight ahead / a push on both: distance scales as the radius (wheel speeds) or as
        # its inverse (torques)
        ratio = _ratio(got[0].distance(), model[0].distance())
        return 1.0 / ratio if dynamic else ratio

    return fit


def _fit_axle(dynamic: bool) -> Callable[[list[Motion], list[Motion]], float]:
    def fit(got: list[Motion], model: list[Motion]) -> float:
        # a turn: its rate scales as the inverse of the half axle (wheel speeds), as it (torques)
        ratio = _ratio(abs(got[1].dtheta), abs(model[1].dtheta))
        return ratio if dynamic else 1.0 / ratio

    return fit


# --- the check ---------------------------------------------------------------------------------


@dataclass
class Verdict:
    """What the check found of one robot: ``problem`` (a mistake named), ``note`` (it moves
    otherwise than its model, for no known mistake), or a pass; ``line`` says it."""

    robot: str
    line: str
    problem: bool = False
    note: bool = False


def _tick(
    spec: RobotSpec,
    m: ResolvedMap,
    host: Host,
    command: tuple[float, float],
    dt: float,
    substeps: int,
    timeouts: tuple[float, float],
) -> Motion:
    robot = FmuRobot(spec, substeps, m, host, timeouts, guarded=False)
    try:
        before = robot.measure()
        robot.step(command, 0.0, dt)
        host.flush(0.0, dt)
        after = robot.measure()
    finally:
        robot.close()
    return motion_of(before, after, m.velocity is not None)


def _native(spec: RobotSpec, command: tuple[float, float], dt: float, substeps: int) -> Motion:
    from plant.backend import make_backend

    robot = make_backend(replace(spec, backend="native"), substeps)
    before = robot.measure()
    robot.step(command, 0.0, dt)
    return motion_of(before, robot.measure(), True)


def check_robot(
    spec: RobotSpec, m: ResolvedMap, scenario: Scenario, host: Callable[[], Host]
) -> Verdict:
    """Try one FMU robot's mapping by how it moves (each test on a fresh instance)."""
    dt, substeps = scenario.time.dt_s, scenario.time.substeps
    timeouts = (scenario.run.start_timeout_s, scenario.run.tick_timeout_s)
    where = f"robots.{spec.id}.fmu_map"
    tests = tests_for(spec)
    dynamic = spec.model == "dynamic"
    d = float(spec.params.get("d_m", 0.0))
    try:
        got = [_tick(spec, m, host(), t.command, dt, substeps, timeouts) for t in tests]
    except ScenarioError as exc:  # the start pose (the first instance says it)
        return Verdict(spec.id, "; ".join(exc.problems), problem=True)
    except (FmuCallError, PlantError) as exc:
        return Verdict(spec.id, f"robots.{spec.id}.fmu: {exc}", problem=True)
    model = [_native(spec, t.command, dt, substeps) for t in tests]
    res = [residual(g, n, d, dynamic) for g, n in zip(got, model)]
    worst = max(range(len(tests)), key=lambda i: res[i])
    if res[worst] <= TOLERANCE:
        return Verdict(
            spec.id,
            f"robot {spec.id}: its FMU moves as its model does ({len(tests)} test commands, "
            f"within {res[worst]:.1e} of the model's motion in a tick)",
        )
    figures = (
        f"for {tests[worst].name}, the FMU {got[worst].describe()} in one tick, the model "
        f"{model[worst].describe()}"
    )
    best: tuple[float, str] | None = None
    for h in hypotheses(spec, m):
        factor = h.fit(got, model) if h.fit is not None else 1.0
        simulated = SimulatedHost(spec, m, h.truth(factor), substeps)
        sim = [_tick(spec, m, simulated, t.command, dt, substeps, timeouts) for t in tests]
        score = max(residual(g, s, d, dynamic) for g, s in zip(got, sim))
        if score <= TOLERANCE and (best is None or score < best[0]):
            best = (score, h.says(factor))
    if best is not None:
        return Verdict(spec.id, f"{where}: likely {best[1]} ({figures})", problem=True)
    return Verdict(
        spec.id,
        f"robot {spec.id}: its FMU moves otherwise than its model ({figures}), and no known "
        "mapping mistake explains it: expected if the FMU models more than the scenario's model "
        "does; else check its mapping",
        note=True,
    )


class _Hosts:
    """The check's FMU host: one for every robot's tests, a new one after a failed one."""

    def __init__(self, capacity: int, timeout_s: float) -> None:
        self.capacity, self.timeout_s = capacity, timeout_s
        self.host: Any = None

    def __call__(self) -> Host:
        from plant.fmu.isolated import make_host

        if self.host is not None and getattr(self.host, "failed", None) is not None:
            self.close()
        if self.host is None:
            self.host = make_host(self.capacity, self.timeout_s)
        host: Host = self.host
        return host

    def close(self) -> None:
        if self.host is not None and hasattr(self.host, "shutdown"):
            self.host.shutdown()
        self.host = None


@dataclass
class FleetCheck:
    """``formation check``'s findings on a scenario's FMU robots."""

    problems: list[str] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)  # passes and notes, one line a robot
    unmapped: dict[str, dict[str, Any]] = field(default_factory=dict)
    units: dict[str, dict[str, tuple[str, str]]] = field(default_factory=dict)


def check_fleet(scenario: Scenario) -> FleetCheck:
    """Resolve every FMU robot's mapping (every problem at once), then make each robot's FMU as
    the run will (a start pose not applied, a failing call) and try it by how it moves."""
    from plant.fmu.mapping import resolve

    out = FleetCheck()
    robots = [r for r in scenario.robots if r.backend == "fmu"]
    resolved = {}
    for r in robots:
        m, problems = resolve(r, scenario.time.substeps)
        out.problems += problems
        if m is not None:
            resolved[r.id] = m
    if out.problems:
        return out
    capacity = sum(len(tests_for(r)) for r in robots)
    hosts = _Hosts(capacity, scenario.run.tick_timeout_s)
    try:
        for r in robots:
            m = resolved[r.id]
            out.unmapped[r.id] = dict(m.unmapped)
            out.units[r.id] = dict(m.units)
            verdict = check_robot(r, m, scenario, hosts)
            if verdict.problem:
                out.problems.append(verdict.line)
            else:
                out.lines.append(verdict.line)
    finally:
        hosts.close()
    return out
