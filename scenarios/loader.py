"""Load a scenario file (TOML), apply ``--set`` overrides, validate, resolve.

Every problem is collected and reported at once, each with its file and dotted key::

    scenarios/bad.toml: 2 problems:
      - time.dt_s: must be > 0 (got -0.01)
      - graph.edges[3]: unknown robot 'r9' (robots: r1, r2, ...)
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from bus.impair import DelayModel, LinkSpec, NetworkSpec, parse_delay, parse_loss
from formation.errors import ScenarioError
from scenarios import graph as graphs
from scenarios.profiles import PROFILE, PROFILE_PARAMS, STEP_PARAMS, Profile, Step
from scenarios.schema import (
    BACKENDS,
    CLOCKS,
    MODEL_PARAMS,
    ON_MISSED_TICK,
    RUN_DEFAULTS,
    ControllerSpec,
    EventSpec,
    GraphSpec,
    OutputSpec,
    ReferenceSpec,
    RobotSpec,
    RunSpec,
    Scenario,
    TimeSpec,
)

DEFAULT_SCENARIO = "ch3_consensus.toml"

TOP_KEYS = {
    "name", "description", "seed", "time", "robot", "controller", "reference", "graph",
    "robots", "run", "output", "events", "network",
}
NETWORK_KEYS = {"delay", "delay_s", "loss", "missing", "own_via_network", "range_m", "links"}
LINK_KEYS = {"from", "to", "delay", "delay_s", "loss"}
EVENT_KINDS: Mapping[str, Mapping[str, float | None]] = {
    # kind -> its parameters (None: required)
    "displace": {"dx_m": 0.0, "dy_m": 0.0, "dtheta_rad": 0.0},
    # messages from `from` to `robot` are lost from at_s until until_s (-1: to the end)
    "cut_link": {"until_s": -1.0},
    # the robot's own measurement is offset / held from at_s until until_s
    "bias_sensor": {"dx_m": 0.0, "dy_m": 0.0, "dtheta_rad": 0.0, "until_s": -1.0},
    "freeze_sensor": {"until_s": -1.0},
    # the robot's controller process is killed at at_s and restarted at until_s (-1: never)
    "kill_agent": {"until_s": -1.0},
}
OUTAGE_POLICIES = ("zero", "hold")  # what drives a robot while its controller is down
ROBOT_KEYS = {"id", "initial", "model", "backend", "controller", "offset", "initial_velocity", "fmu", "fmu_map"}


def _check_outages(c: _Checker, events: list[EventSpec], edges: list[tuple[str, str]]) -> None:
    """Controller outages of one robot must not overlap, nor those of two graph neighbours (a
    restarted controller joins through its neighbours)."""
    spans = [(i, e.robot, e.at_s, e.params.get("until_s", -1.0)) for i, e in enumerate(events) if e.kind == "kill_agent"]
    linked = {frozenset(e) for e in edges}
    for a in range(len(spans)):
        for b in range(a + 1, len(spans)):
            (i, ra, sa, ua), (j, rb, sb, ub) = spans[a], spans[b]
            ua_, ub_ = (math.inf if ua < 0 else ua), (math.inf if ub < 0 else ub)
            if sa < ub_ and sb < ua_ and (ra == rb or frozenset((ra, rb)) in linked):
                who = f"robot {ra}" if ra == rb else f"neighbours {ra} and {rb}"
                c.add(f"events[{j}]", f"controller outage overlaps that of events[{i}] ({who})")


def scenario_path(name: str | Path | None = None) -> Path:
    """Path of a scenario: an existing file, or the name of one shipped in ``scenarios/``."""
    if name is None:
        name = DEFAULT_SCENARIO
    p = Path(name)
    if p.exists():
        return p
    # (imported here, not at the top: a controller process reads a file by its path)
    from importlib import resources

    shipped = resources.files("scenarios")
    for candidate in (str(name), f"{name}.toml"):
        f = shipped / candidate
        if f.is_file():
            return Path(str(f))
    return p


def shipped_scenarios() -> list[Path]:
    """Every scenario file shipped with the package."""
    from importlib import resources

    return sorted(Path(str(f)) for f in resources.files("scenarios").iterdir() if f.name.endswith(".toml"))


def resolve_entry_point(entry: str) -> Any:
    """Import ``"module:attr"`` and return the attribute."""
    module_name, _, attr = entry.partition(":")
    if not module_name or not attr:
        raise ValueError(f"entry point must look like 'module:Name' (got {entry!r})")
    module = importlib.import_module(module_name)
    obj: Any = module
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``dotted.key=value``; the value is read as TOML, else taken as a string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"--set {text!r}: expected dotted.key=value")
    value = value.strip()
    import tomllib  # (here: a controller process reads the launcher's JSON, rarely with overrides)

    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> list[str]:
    """Apply ``--set`` overrides to the raw file data in place; return the problems."""
    problems: list[str] = []
    for text in overrides:
        try:
            key, value = parse_override(text)
        except ValueError as exc:
            problems.append(str(exc))
            continue
        parts = key.split(".")
        node: Any = raw
        ok = True
        i = 0
        while i < len(parts) - 1:
            part = parts[i]
            if isinstance(node, dict) and part == "robots" and isinstance(node.get("robots"), list):
                rid = parts[i + 1]
                match = [r for r in node["robots"] if isinstance(r, dict) and r.get("id") == rid]
                if not match:
                    ids = [r.get("id") for r in node["robots"] if isinstance(r, dict)]
                    problems.append(f"--set {key}: no robot {rid!r} (robots: {', '.join(map(str, ids))})")
                    ok = False
                    break
                node = match[0]
                i += 2
                continue
            if not isinstance(node, dict):
                problems.append(f"--set {key}: {'.'.join(parts[:i])} is not a table")
                ok = False
                break
            node = node.setdefault(part, {})
            i += 1
        if not ok:
            continue
        if i != len(parts) - 1:
            problems.append(f"--set {key}: names a robot, not one of its keys")
            continue
        if not isinstance(node, dict):
            problems.append(f"--set {key}: {'.'.join(parts[:-1])} is not a table")
            continue
        node[parts[-1]] = value
    return problems


class _Checker:
    """Collects problems while reading raw data."""

    def __init__(self) -> None:
        self.problems: list[str] = []

    def add(self, path: str, message: str) -> None:
        self.problems.append(f"{path}: {message}" if path else message)

    def table(self, raw: Any, path: str, allowed: set[str] | None) -> dict[str, Any]:
        if not isinstance(raw, dict):
            self.add(path, f"must be a table (got {type(raw).__name__})")
            return {}
        if allowed is not None:
            for k in raw:
                if k not in allowed:
                    self.add(_join(path, k), f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return raw

    def tables(self, raw: Any, path: str) -> list[Any]:
        """A list of tables (``[[path]]``); anything else is a problem and an empty list."""
        if raw is None:
            return []
        if not isinstance(raw, list):
            self.add(path, f"must be a list of [[{path}]] tables")
            return []
        return raw

    def number(
        self,
        raw: Any,
        path: str,
        *,
        positive: bool = False,
        nonneg: bool = False,
        default: float | None = None,
    ) -> float:
        if raw is None:
            if default is None:
                self.add(path, "is required")
                return math.nan
            return default
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            self.add(path, f"must be a number (got {type(raw).__name__} {raw!r})")
            return math.nan
        x = float(raw)
        if not math.isfinite(x):
            self.add(path, f"must be finite (got {raw!r})")
        elif positive and x <= 0:
            self.add(path, f"must be > 0 (got {raw!r})")
        elif nonneg and x < 0:
            self.add(path, f"must be >= 0 (got {raw!r})")
        return x

    def integer(self, raw: Any, path: str, *, minimum: int | None = None, default: int | None = None) -> int:
        if raw is None:
            if default is None:
                self.add(path, "is required")
                return 0
            return default
        if isinstance(raw, bool) or not isinstance(raw, int):
            self.add(path, f"must be an integer (got {type(raw).__name__} {raw!r})")
            return 0
        if minimum is not None and raw < minimum:
            self.add(path, f"must be >= {minimum} (got {raw})")
        return raw

    def string(self, raw: Any, path: str, *, default: str | None = None, choices: Sequence[str] | None = None) -> str:
        if raw is None:
            if default is None:
                self.add(path, "is required")
                return ""
            return default
        if not isinstance(raw, str):
            self.add(path, f"must be a string (got {type(raw).__name__} {raw!r})")
            return ""
        if choices is not None and raw not in choices:
            self.add(path, f"must be one of {', '.join(choices)} (got {raw!r})")
        return raw

    def vector(self, raw: Any, path: str, n: int, *, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
        if raw is None:
            if default is None:
                self.add(path, f"is required (a list of {n} numbers)")
                return (math.nan,) * n
            return default
        if not isinstance(raw, list) or len(raw) != n:
            self.add(path, f"must be a list of {n} numbers (got {raw!r})")
            return (math.nan,) * n
        return tuple(self.number(x, f"{path}[{i}]") for i, x in enumerate(raw))


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _profile(c: _Checker, raw: Any, path: str) -> Profile:
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return Profile("constant", {"value": c.number(raw, path)})
    t = c.table(raw, path, None)
    kind = c.string(t.get("profile"), _join(path, "profile"), choices=tuple(PROFILE_PARAMS))
    spec = PROFILE_PARAMS.get(kind)
    if spec is None:
        return Profile("constant", {"value": 0.0})
    allowed = {"profile", *spec} | ({"steps"} if kind == "steps" else set())
    c.table(t, path, allowed)
    params = {
        k: c.number(t.get(k), _join(path, k), default=d, positive=(k in ("tau_s",)))
        for k, d in spec.items()
    }
    steps: list[Step] = []
    if kind == "steps":
        rs = t.get("steps", [])
        if not isinstance(rs, list):
            c.add(_join(path, "steps"), "must be a list of tables")
            rs = []
        for i, s in enumerate(rs):
            sp = f"{path}.steps[{i}]"
            st = c.table(s, sp, set(STEP_PARAMS))
            vals = {
                k: c.number(st.get(k), _join(sp, k), default=d, positive=(k == "width_s"))
                for k, d in STEP_PARAMS.items()
            }
            steps.append(Step(vals["at_s"], vals["height"], vals["width_s"]))
    return Profile(kind, params, tuple(steps))


def _law_params(c: _Checker, raw: Mapping[str, Any], path: str) -> ControllerSpec:
    law = c.string(raw.get("law"), _join(path, "law"))
    params = {k: v for k, v in raw.items() if k != "law"}
    if not law:
        return ControllerSpec(law, params)
    try:
        cls = resolve_entry_point(law)
    except (ImportError, AttributeError, ValueError) as exc:
        c.add(_join(path, "law"), f"cannot load {law!r}: {exc}")
        return ControllerSpec(law, params)
    declared: Mapping[str, Any] | None = getattr(cls, "PARAMS", None)
    if declared is None:
        c.add(_join(path, "law"), f"{law!r} is not a controller law (it has no PARAMS)")
        return ControllerSpec(law, params)
    resolved: dict[str, Any] = {}
    for k, v in params.items():
        if k not in declared:
            c.add(_join(path, k), f"unknown parameter of {law} (allowed: {', '.join(sorted(declared))})")
    for k, default in declared.items():
        v = params.get(k)
        if default is PROFILE:
            if v is None:
                c.add(_join(path, k), f"is required by {law} (a number or a profile table)")
            else:
                resolved[k] = v if isinstance(v, Profile) else _profile(c, v, _join(path, k))
            continue
        if v is None and default is None:
            c.add(_join(path, k), f"is required by {law}")
            continue
        if v is None:
            resolved[k] = default
            continue
        if isinstance(default, str) or (default is None and isinstance(v, str)):
            resolved[k] = c.string(v, _join(path, k))
        elif isinstance(default, bool):
            if not isinstance(v, bool):
                c.add(_join(path, k), f"must be true or false (got {v!r})")
            resolved[k] = bool(v)
        elif isinstance(default, int) and not isinstance(default, bool) and isinstance(v, int):
            resolved[k] = c.integer(v, _join(path, k))
        else:
            resolved[k] = c.number(v, _join(path, k))
    return ControllerSpec(law, resolved)


def build_scenario(raw: dict[str, Any], source: str = "<memory>") -> Scenario:
    """Validate raw scenario data (as read from TOML) and return the resolved ``Scenario``."""
    c = _Checker()
    top = c.table(raw, "", TOP_KEYS)
    name = c.string(top.get("name"), "name", default=Path(source).stem)
    description = c.string(top.get("description"), "description", default="")
    seed = c.integer(top.get("seed"), "seed", minimum=0, default=0)

    tt = c.table(top.get("time", {}), "time", {"dt_s", "duration_s", "substeps"})
    dt = c.number(tt.get("dt_s"), "time.dt_s", positive=True)
    duration = c.number(tt.get("duration_s"), "time.duration_s", positive=True)
    substeps = c.integer(tt.get("substeps"), "time.substeps", minimum=1, default=1)
    if dt > 0 and duration > 0 and math.isfinite(dt) and math.isfinite(duration):
        n_ticks = duration / dt
        if abs(n_ticks - round(n_ticks)) > 1e-6 * max(1.0, n_ticks):
            c.add("time.duration_s", f"must be a whole number of ticks of dt_s (got {n_ticks:.6g} ticks)")
    time = TimeSpec(dt, duration, substeps)

    robot_defaults = c.table(top.get("robot", {}), "robot", (ROBOT_KEYS - {"id", "initial", "offset"}) | _all_model_params())
    ctrl_default = c.table(top.get("controller", {}), "controller", None)

    raw_robots = top.get("robots")
    robots: list[RobotSpec] = []
    if not isinstance(raw_robots, list) or not raw_robots:
        c.add("robots", "at least one robot is required ([[robots]] tables)")
        raw_robots = []
    seen: set[str] = set()
    for i, rr in enumerate(raw_robots):
        path = f"robots[{i}]"
        r = c.table(rr, path, ROBOT_KEYS | _all_model_params())
        rid = c.string(r.get("id"), f"{path}.id")
        if rid:
            path = f"robots.{rid}"
            if rid in seen:
                c.add(path, "duplicate robot id")
            if rid in ("reference", "plant") or "/" in rid or "*" in rid or " " in rid:
                c.add(f"{path}.id", "must not be 'reference' or 'plant' nor contain '/', '*' or spaces")
            seen.add(rid)
        merged = {**robot_defaults, **r}
        model = c.string(merged.get("model"), f"{path}.model", default="kinematic", choices=tuple(MODEL_PARAMS))
        backend = c.string(merged.get("backend"), f"{path}.backend", default="native", choices=BACKENDS)
        spec = MODEL_PARAMS.get(model, {})
        for k in _all_model_params() - set(spec):
            if k in merged:
                c.add(_join(path, k), f"is not a parameter of model {model!r}")
        params = {
            k: c.number(merged.get(k), _join(path, k), default=d, positive=k not in _NONNEG, nonneg=k in _NONNEG)
            for k, d in spec.items()
        }
        initial = c.vector(r.get("initial"), f"{path}.initial", 3)
        offset_raw = r.get("offset")
        offset = None if offset_raw is None else c.vector(offset_raw, f"{path}.offset", 2)
        iv = c.vector(merged.get("initial_velocity"), f"{path}.initial_velocity", 2, default=(0.0, 0.0))
        ctrl_raw = merged.get("controller", {})
        ctrl_raw = c.table(ctrl_raw, f"{path}.controller", None)
        ctrl = _law_params(c, {**ctrl_default, **ctrl_raw}, f"{path}.controller")
        fmu = c.string(merged.get("fmu"), f"{path}.fmu", default=f"builtin:{model}")
        fmu_map = merged.get("fmu_map")
        if fmu_map is not None and not (
            isinstance(fmu_map, dict) and all(isinstance(v, dict) and all(isinstance(n, str) for n in v.values()) for v in fmu_map.values())
        ):
            c.add(f"{path}.fmu_map", "must be a table of tables of FMU variable names")
            fmu_map = None
        if backend != "fmu" and ("fmu" in merged or "fmu_map" in merged) and "fmu" in r:
            c.add(f"{path}.fmu", "is given but the backend is not 'fmu'")
        robots.append(
            RobotSpec(rid, initial, model, backend, params, ctrl, offset, (iv[0], iv[1]),  # type: ignore[arg-type]
                      fmu if backend == "fmu" else "", fmu_map if backend == "fmu" else None)
        )
    ids = [r.id for r in robots]

    gt = c.table(top.get("graph", {}), "graph", {"edges", "pinned"})
    edges: list[tuple[str, str]] = []
    raw_edges = gt.get("edges", [])
    if not isinstance(raw_edges, list):
        c.add("graph.edges", "must be a list of [id, id] pairs")
        raw_edges = []
    for i, e in enumerate(raw_edges):
        if not (isinstance(e, list) and len(e) == 2 and all(isinstance(x, str) for x in e)):
            c.add(f"graph.edges[{i}]", f"must be a pair of robot ids (got {e!r})")
            continue
        u, v = e
        bad = [x for x in (u, v) if x not in ids]
        for x in bad:
            c.add(f"graph.edges[{i}]", f"unknown robot {x!r} (robots: {', '.join(ids)})")
        if u == v:
            c.add(f"graph.edges[{i}]", f"self-loop on {u!r}")
        if not bad and u != v:
            if (u, v) in edges or (v, u) in edges:
                c.add(f"graph.edges[{i}]", f"duplicate edge {u}-{v}")
            else:
                edges.append((u, v))
    pinned_raw = gt.get("pinned", [])
    pinned: list[str] = []
    if not isinstance(pinned_raw, list) or not all(isinstance(x, str) for x in pinned_raw):
        c.add("graph.pinned", f"must be a list of robot ids (got {pinned_raw!r})")
    else:
        for x in pinned_raw:
            if x not in ids:
                c.add("graph.pinned", f"unknown robot {x!r} (robots: {', '.join(ids)})")
            elif x not in pinned:
                pinned.append(x)

    reference: ReferenceSpec | None = None
    if "reference" in top:
        rt = c.table(top["reference"], "reference", {"initial", "v", "w", "d_m"})
        ref_d_default = robots[0].params.get("d_m", 0.2) if robots else 0.2
        reference = ReferenceSpec(
            initial=c.vector(rt.get("initial"), "reference.initial", 3, default=(0.0, 0.0, 0.0)),  # type: ignore[arg-type]
            v=_profile(c, rt.get("v"), "reference.v") if "v" in rt else _missing(c, "reference.v"),
            w=_profile(c, rt.get("w"), "reference.w") if "w" in rt else Profile("constant", {"value": 0.0}),
            d_m=c.number(rt.get("d_m"), "reference.d_m", positive=True, default=ref_d_default),
        )

    if len(ids) > 1 and not c.problems or (len(ids) > 1 and len(set(ids)) == len(ids) and all(ids)):
        comps = graphs.components(ids, edges)
        if len(comps) > 1:
            c.add("graph.edges", "graph is not connected; components: " + "; ".join("{" + ", ".join(x) + "}" for x in comps))
    if reference is not None:
        if not pinned:
            c.add("graph.pinned", "no robot is pinned to the reference: at least one robot must measure it (lambda_min(L+B) > 0)")
        elif len(set(ids)) == len(ids) and all(ids):
            blind = graphs.unpinned_components(ids, edges, pinned)
            if blind:
                c.add("graph", "lambda_min(L+B) = 0: no pinned robot in the component " + "; ".join("{" + ", ".join(x) + "}" for x in blind))
    elif pinned:
        c.add("graph.pinned", "robots are pinned but the scenario has no [reference]")

    rt_run = c.table(top.get("run", {}), "run", set(RUN_DEFAULTS))
    run = RunSpec(
        start_timeout_s=c.number(rt_run.get("start_timeout_s"), "run.start_timeout_s", positive=True, default=RUN_DEFAULTS["start_timeout_s"]),
        tick_timeout_s=c.number(rt_run.get("tick_timeout_s"), "run.tick_timeout_s", positive=True, default=RUN_DEFAULTS["tick_timeout_s"]),
        on_missed_tick=c.string(rt_run.get("on_missed_tick"), "run.on_missed_tick", default=RUN_DEFAULTS["on_missed_tick"], choices=ON_MISSED_TICK),
        clock=c.string(rt_run.get("clock"), "run.clock", default=RUN_DEFAULTS["clock"], choices=CLOCKS),
    )
    events: list[EventSpec] = []
    for i, ev in enumerate(c.tables(top.get("events"), "events")):
        path = f"events[{i}]"
        et = c.table(ev, path, None)
        kind = c.string(et.get("kind"), f"{path}.kind", choices=tuple(EVENT_KINDS))
        spec_e = EVENT_KINDS.get(kind, {})
        extra_keys = ("from",) if kind == "cut_link" else ("policy",) if kind == "kill_agent" else ()
        c.table(et, path, {"kind", "at_s", "robot", *spec_e, *extra_keys})
        at = c.number(et.get("at_s"), f"{path}.at_s", nonneg=True)
        robot = c.string(et.get("robot"), f"{path}.robot")
        if robot and robot not in ids:
            c.add(f"{path}.robot", f"unknown robot {robot!r} (robots: {', '.join(ids)})")
        if math.isfinite(at) and math.isfinite(duration) and math.isfinite(dt) and dt > 0:
            if at > duration:
                c.add(f"{path}.at_s", f"is after the end of the run ({at:g} s > {duration:g} s)")
            elif abs(at / dt - round(at / dt)) > 1e-6 * max(1.0, at / dt):
                c.add(f"{path}.at_s", f"must fall on a tick of dt_s = {dt:g} s (got {at:g})")
        params_e = {k: c.number(et.get(k), _join(path, k), default=d) for k, d in spec_e.items()}
        peer = ""
        if kind == "cut_link":
            peer = c.string(et.get("from"), f"{path}.from")
            if peer and peer not in ids and peer != "reference":
                c.add(f"{path}.from", f"unknown sender {peer!r} (robots or reference)")
        until = params_e.get("until_s", -1.0)
        if until >= 0 and math.isfinite(at) and until < at:
            c.add(f"{path}.until_s", f"is before at_s ({until:g} < {at:g})")
        policy = ""
        if kind == "kill_agent":
            policy = c.string(et.get("policy"), f"{path}.policy", default="zero", choices=OUTAGE_POLICIES)
            if math.isfinite(at) and at <= 0:
                c.add(f"{path}.at_s", "must be after the start (a controller is killed during the run, from tick 1)")
            if until >= 0 and math.isfinite(at) and until <= at:
                c.add(f"{path}.until_s", f"the restart must come after the kill ({until:g} <= {at:g})")
            if math.isfinite(duration) and until > duration:
                c.add(f"{path}.until_s", f"is after the end of the run ({until:g} s > {duration:g} s)")
        events.append(EventSpec(kind, at, robot, params_e, peer, policy))
    _check_outages(c, events, edges)

    network = _network(c, top.get("network", {}), ids + ["reference", "plant"], dt)
    if run.free_running:
        if not network.perfect:
            c.add("network", "simulated network effects need run.clock = 'lockstep' (free-running, the real network's own delay and loss apply)")
        for i, e in enumerate(events):
            if e.kind in ("cut_link", "kill_agent"):
                c.add(f"events[{i}].kind", f"{e.kind} needs run.clock = 'lockstep'")
    ot = c.table(top.get("output", {}), "output", {"dir"})
    output = OutputSpec(dir=c.string(ot.get("dir"), "output.dir", default="runs"))

    scenario = Scenario(
        name=name,
        description=description,
        seed=seed,
        time=time,
        robots=tuple(robots),
        graph=GraphSpec(tuple(edges), tuple(pinned)),
        reference=reference,
        run=run,
        output=output,
        events=tuple(sorted(events, key=lambda e: e.at_s)),
        network=network,
        source=source,
        raw=raw,
    )
    if not c.problems:
        _check_laws(c, scenario)
    if c.problems:
        raise ScenarioError(c.problems, source)
    return scenario


def _link_spec(c: _Checker, raw: dict[str, Any], path: str, dt: float, base: LinkSpec) -> LinkSpec:
    delay, loss = base.delay, base.loss
    if "delay" in raw and "delay_s" in raw:
        c.add(path, "give delay (ticks) or delay_s (seconds), not both")
    if "delay_s" in raw:
        secs = c.number(raw["delay_s"], _join(path, "delay_s"), nonneg=True)
        if math.isfinite(secs) and dt > 0 and math.isfinite(dt):
            n = secs / dt
            if abs(n - round(n)) > 1e-6 * max(1.0, n):
                c.add(_join(path, "delay_s"), f"must be a whole number of ticks of {dt:g} s (got {n:.4g} ticks)")
            delay = DelayModel("constant", ticks=int(round(n)))
    if "delay" in raw:
        d, probs = parse_delay(raw["delay"])
        for p in probs:
            c.add(_join(path, "delay"), p)
        delay = d or delay
    if "loss" in raw:
        m, probs = parse_loss(raw["loss"])
        for p in probs:
            c.add(_join(path, "loss"), p)
        loss = m or loss
    return LinkSpec(delay, loss)


def _network(c: _Checker, raw: Any, names: list[str], dt: float) -> NetworkSpec:
    t = c.table(raw, "network", NETWORK_KEYS)
    default = _link_spec(c, t, "network", dt, LinkSpec())
    missing = c.string(t.get("missing"), "network.missing", default="hold", choices=("hold", "drop"))
    own = t.get("own_via_network", False)
    if not isinstance(own, bool):
        c.add("network.own_via_network", f"must be true or false (got {own!r})")
        own = False
    range_m = None if "range_m" not in t else c.number(t["range_m"], "network.range_m", positive=True)
    links: dict[tuple[str, str], LinkSpec] = {}
    for i, rl in enumerate(c.tables(t.get("links"), "network.links")):
        path = f"network.links[{i}]"
        lt = c.table(rl, path, LINK_KEYS)
        src, dst = c.string(lt.get("from"), f"{path}.from"), c.string(lt.get("to"), f"{path}.to")
        for key, v in (("from", src), ("to", dst)):
            if v and v not in names:
                c.add(f"{path}.{key}", f"unknown participant {v!r} (robots, reference, plant)")
        links[(src, dst)] = _link_spec(c, lt, path, dt, default)
    return NetworkSpec(default, links, missing, own, range_m)


def _missing(c: _Checker, path: str) -> Profile:
    c.add(path, "is required (a number or a profile table)")
    return Profile("constant", {"value": 0.0})


_NONNEG = {
    "friction_viscous_v", "friction_viscous_w", "friction_coulomb_v", "friction_coulomb_w",
    "disturbance_v_nm", "disturbance_v_omega_radps", "disturbance_w_nm", "disturbance_w_omega_radps",
}


def _all_model_params() -> set[str]:
    return {k for spec in MODEL_PARAMS.values() for k in spec}


def _check_laws(c: _Checker, scenario: Scenario) -> None:
    """Let each law check its resolved parameters against the whole scenario."""
    for r in scenario.robots:
        cls = resolve_entry_point(r.controller.law)
        check: Callable[[Scenario, str], list[str]] | None = getattr(cls, "check", None)
        if check is not None:
            for p in check(scenario, r.id):
                c.add(f"robots.{r.id}.controller", p)


def load_scenario(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override, validate and resolve a scenario file.

    Args:
        path: a file, or the name of a scenario shipped in ``scenarios/``; None for the default.
        overrides: ``dotted.key=value`` strings, applied before validation.

    Raises:
        ScenarioError: listing every problem found, with the file and dotted key of each.
    """
    p = scenario_path(path)
    source = str(path) if path is not None else str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError([f"cannot read the file: {exc.strerror or exc}"], source) from None
    if p.suffix == ".json":  # a resolved scenario, as a launcher writes it into a run directory
        import json

        try:
            raw = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ScenarioError([f"not valid JSON: {exc}"], source) from None
    else:
        import tomllib

        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError([f"not valid TOML: {exc}"], source) from None
    problems = apply_overrides(raw, overrides)
    try:
        scenario = build_scenario(raw, source)
    except ScenarioError as exc:
        raise ScenarioError([*problems, *exc.problems], source) from None
    if problems:
        raise ScenarioError(problems, source)
    return scenario


def scenario_from_dict(data: Mapping[str, Any], source: str = "<resolved>") -> Scenario:
    """Rebuild a scenario from ``Scenario.to_dict()`` output (as stored in a trace header)."""
    import copy

    return build_scenario(copy.deepcopy(dict(data)), source)
