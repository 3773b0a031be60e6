"""Load a scenario file (TOML), apply ``--set`` overrides, validate, resolve.

Every problem is collected and reported at once, each with its file and dotted key::

    scenarios/bad.toml: 2 problems:
      - time.dt_s: must be > 0 (got -0.01)
      - graph.edges[3]: unknown robot 'r9' (robots: r1, r2, ...)

Each section has its reader: ``[time]``, ``[graph]``, ``[reference]``, ``[run]`` and
``[output]`` here; ``[[robots]]`` with ``[robot]`` and ``[controller]`` in ``scenarios.robots``;
``[[events]]`` in ``scenarios.events``; ``[network]`` in ``scenarios.network``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import tomllib
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from primitives.errors import ScenarioError
from primitives.profiles import Profile
from scenarios.checker import Checker, robot_names
from scenarios.controllers import check_laws, read_profile
from scenarios.events import check_lockstep_needs, check_outages, read_events
from scenarios.graph import components, unpinned_components
from scenarios.initial import drawn_initial
from scenarios.network import read_network
from scenarios.overrides import apply_overrides
from scenarios.robots import read_robots
from scenarios.schema import (
    CLOCKS,
    ON_MISSED_TICK,
    RUN_DEFAULTS,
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
    "name",
    "description",
    "seed",
    "time",
    "robot",
    "controller",
    "reference",
    "graph",
    "robots",
    "run",
    "output",
    "events",
    "network",
    "initial",
}


def scenario_path(name: str | Path | None = None) -> Path:
    """Path of a scenario: an existing file, or the name of one shipped in ``scenarios/``."""
    if name is None:
        name = DEFAULT_SCENARIO
    p = Path(name)
    if p.is_file():  # (a directory of that name, a run's say, is not a scenario)
        return p
    shipped = resources.files("scenarios")
    for candidate in (str(name), f"{name}.toml"):
        f = shipped / candidate
        if f.is_file():
            return Path(str(f))
    return p


def shipped_scenarios() -> list[Path]:
    """Every scenario file shipped with the package."""
    return sorted(
        Path(str(f)) for f in resources.files("scenarios").iterdir() if f.name.endswith(".toml")
    )


def build_scenario(
    raw: dict[str, Any], source: str = "<memory>", recorded: bool = False
) -> Scenario:
    """Validate raw scenario data (as read from TOML) and return the resolved ``Scenario``
    (``recorded``: data a run recorded, whose laws are not imported)."""
    c = Checker(recorded)
    top = c.table(raw, "", TOP_KEYS)
    time = _time(c, top.get("time", {}))
    file = Path(source)
    robots = read_robots(c, top, file.parent.resolve() if file.is_file() else None)
    ids = [r.id for r in robots]
    reference = _reference(c, top["reference"], robots) if "reference" in top else None
    if "initial" in top and isinstance(top.get("robots"), list):
        given = [
            isinstance(rr, dict) and rr.get("initial") is not None for rr in top.get("robots", [])
        ]
        seed = c.integer(top.get("seed"), "seed", minimum=0, default=0)
        start = reference.initial if reference is not None else None
        if len(given) == len(robots):
            robots = drawn_initial(c, top["initial"], robots, given, seed, start)
    graph = _graph(c, top.get("graph", {}), ids, reference is not None)
    run = _run(c, top.get("run", {}))
    events = read_events(c, top.get("events"), ids, time.dt_s, time.duration_s)
    check_outages(c, events, graph.edges)
    network = read_network(c, top.get("network", {}), [*ids, "reference", "plant"], time.dt_s)
    if run.free_running:
        if not network.perfect:
            c.add(
                "network",
                "simulated network effects need run.clock = 'lockstep' "
                "(free-running, the real network's own delay and loss apply)",
            )
        check_lockstep_needs(c, events)
    output = c.table(top.get("output", {}), "output", {"dir"})
    scenario = Scenario(
        name=c.string(top.get("name"), "name", default=Path(source).stem),
        description=c.string(top.get("description"), "description", default=""),
        seed=c.integer(top.get("seed"), "seed", minimum=0, default=0),
        time=time,
        robots=tuple(robots),
        graph=graph,
        reference=reference,
        run=run,
        output=OutputSpec(dir=c.string(output.get("dir"), "output.dir", default="runs")),
        events=tuple(sorted(events, key=lambda e: e.at_s)),
        network=network,
        source=source,
        raw=raw,
    )
    if not c.problems and not recorded:
        check_laws(c, scenario)
    if c.problems:
        raise ScenarioError(c.problems, source)
    return dataclasses.replace(scenario, notes=tuple(c.notes)) if c.notes else scenario


def _time(c: Checker, raw: Any) -> TimeSpec:
    t = c.table(raw, "time", {"dt_s", "duration_s", "substeps"})
    dt = c.number(t.get("dt_s"), "time.dt_s", positive=True)
    duration = c.number(t.get("duration_s"), "time.duration_s", positive=True)
    substeps = c.integer(t.get("substeps"), "time.substeps", minimum=1, default=1)
    if dt > 0 and duration > 0:
        c.on_tick(duration, dt, "time.duration_s")
        ticks = duration / dt
        if ticks > MAX_TICKS:
            c.add("time", f"{ticks:.3g} ticks (duration_s / dt_s): at most {MAX_TICKS:.0e}")
        elif ticks > LONG_TICKS:
            hours = ticks / 10_000 / 3600
            c.note("time", f"{ticks:.3g} ticks: about {hours:.3g} hours at 10,000 ticks/s")
    return TimeSpec(dt, duration, substeps)


def _graph(c: Checker, raw: Any, ids: Sequence[str], has_reference: bool) -> GraphSpec:
    """The undirected graph (edges between known robots, no loops, no duplicates), the robots
    pinned to the reference, and the checks that make the formation possible: connected, and
    with a reference, a pinned robot in every component (lambda_min(L + B) > 0)."""
    g = c.table(raw, "graph", {"edges", "pinned"})
    edges: list[tuple[str, str]] = []
    seen: set[frozenset[str]] = set()
    known = set(ids)
    raw_edges = g.get("edges", [])
    if not isinstance(raw_edges, list):
        c.add("graph.edges", "must be a list of [id, id] pairs")
        raw_edges = []
    for i, e in enumerate(raw_edges):
        if not (isinstance(e, list) and len(e) == 2 and all(isinstance(x, str) for x in e)):
            c.add(f"graph.edges[{i}]", f"must be a pair of robot ids (got {e!r})")
            continue
        u, v = e
        bad = [x for x in (u, v) if x not in known]
        for x in bad:
            c.add(f"graph.edges[{i}]", f"unknown robot {x!r} (robots: {robot_names(ids)})")
        if u == v:
            c.add(f"graph.edges[{i}]", f"self-loop on {u!r}")
        elif not bad and frozenset((u, v)) in seen:
            c.add(f"graph.edges[{i}]", f"duplicate edge {u}-{v}")
        elif not bad:
            seen.add(frozenset((u, v)))
            edges.append((u, v))
    pinned = _pinned(c, g.get("pinned", []), ids)
    ids_ok = len(set(ids)) == len(ids) and all(ids)
    parts = components(ids, edges) if len(ids) > 1 and ids_ok else [list(ids)]
    if len(parts) > 1 and not has_reference:
        c.add("graph.edges", "graph is not connected; components: " + _sets(parts))
    elif len(parts) > 1 and not unpinned_components(ids, edges, pinned):
        # the theory allows it: L + B is positive definite when every component is pinned
        c.note(
            "graph.edges",
            f"the graph has {len(parts)} components ({_sets(parts)}), each with a pinned robot: "
            "each forms its part of the pattern around the reference on its own",
        )
    if has_reference and not pinned:
        c.add(
            "graph.pinned",
            "no robot is pinned to the reference: "
            "at least one robot must measure it (lambda_min(L+B) > 0)",
        )
    elif has_reference and ids_ok:
        blind = unpinned_components(ids, edges, pinned)
        if blind:
            c.add("graph", "lambda_min(L+B) = 0: no pinned robot in the component " + _sets(blind))
    elif pinned and not has_reference:
        c.add("graph.pinned", "robots are pinned but the scenario has no [reference]")
    return GraphSpec(tuple(edges), tuple(pinned))


def _pinned(c: Checker, raw: Any, ids: Sequence[str]) -> list[str]:
    if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
        c.add("graph.pinned", f"must be a list of robot ids (got {raw!r})")
        return []
    pinned: list[str] = []
    known, seen = set(ids), set()  # (sets: thousands of robots pinned among thousands)
    for x in raw:
        if x not in known:
            c.add("graph.pinned", f"unknown robot {x!r} (robots: {robot_names(ids)})")
        elif x not in seen:
            seen.add(x)
            pinned.append(x)
    return pinned


SETS_SHOWN = 10  # components a message names; the rest are counted


def _sets(groups: Sequence[Sequence[str]]) -> str:
    """Components as ``{r1, r2}; {r3}``, a large one's first robots named and the rest counted."""
    text = "; ".join("{" + robot_names(g) + "}" for g in groups[:SETS_SHOWN])
    if len(groups) > SETS_SHOWN:
        text += f"; and {len(groups) - SETS_SHOWN} more components"
    return text


def _reference(c: Checker, raw: Any, robots: Sequence[RobotSpec]) -> ReferenceSpec:
    """The virtual leader: its initial pose, its velocity profiles and its front-point offset
    (by default the first robot's)."""
    t = c.table(raw, "reference", {"initial", "v", "w", "d_m"})
    if "v" not in t:
        c.add("reference.v", "is required (a number or a profile table)")
    initial = c.vector(t.get("initial"), "reference.initial", 3, default=(0.0, 0.0, 0.0))
    d_default = robots[0].params.get("d_m", 0.2) if robots else 0.2
    return ReferenceSpec(
        initial=(initial[0], initial[1], initial[2]),
        v=read_profile(c, t["v"], "reference.v")
        if "v" in t
        else Profile("constant", {"value": 0.0}),
        w=read_profile(c, t["w"], "reference.w")
        if "w" in t
        else Profile("constant", {"value": 0.0}),
        d_m=c.number(t.get("d_m"), "reference.d_m", positive=True, default=d_default),
    )


def _run(c: Checker, raw: Any) -> RunSpec:
    t = c.table(raw, "run", set(RUN_DEFAULTS))
    clock = c.string(t.get("clock"), "run.clock", default=RUN_DEFAULTS["clock"], choices=CLOCKS)
    factor = c.number(
        t.get("realtime_factor"),
        "run.realtime_factor",
        positive=True,
        default=RUN_DEFAULTS["realtime_factor"],
    )
    if "realtime_factor" in t and clock != "paced":
        c.add("run.realtime_factor", "needs run.clock = 'paced' (it paces a lockstep run)")
    return RunSpec(
        start_timeout_s=c.number(
            t.get("start_timeout_s"),
            "run.start_timeout_s",
            positive=True,
            default=RUN_DEFAULTS["start_timeout_s"],
        ),
        tick_timeout_s=c.number(
            t.get("tick_timeout_s"),
            "run.tick_timeout_s",
            positive=True,
            default=RUN_DEFAULTS["tick_timeout_s"],
        ),
        on_missed_tick=c.string(
            t.get("on_missed_tick"),
            "run.on_missed_tick",
            default=RUN_DEFAULTS["on_missed_tick"],
            choices=ON_MISSED_TICK,
        ),
        clock=clock,
        realtime_factor=factor,
    )


def load_scenario(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override, validate and resolve a scenario file.

    Args:
        path: a file, or the name of a scenario shipped in ``scenarios/``; None for the default.
            A ``.json`` file is a resolved scenario, as a launcher writes it into a run directory.
        overrides: ``dotted.key=value`` strings, applied before validation.

    Raises:
        ScenarioError: listing every problem found, with the file and dotted key of each.
    """
    p = scenario_path(path)
    source = str(path) if path is not None else str(p)
    text = _read_text(p, path, source)
    try:
        raw = json.loads(text) if p.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(
            [f"not valid {'JSON' if p.suffix == '.json' else 'TOML'}: {exc}"], source
        ) from None
    problems = apply_overrides(raw, overrides)
    try:
        scenario = build_scenario(raw, source)
    except ScenarioError as exc:
        raise ScenarioError([*problems, *exc.problems], source) from None
    if problems:
        raise ScenarioError(problems, source)
    return scenario


LONG_TICKS = 1e7  # a run longer than this gets a note of how long it will take
MAX_TICKS = 1e10  # and one longer than this is refused (its trace alone would not fit a disk)
MAX_FILE_BYTES = 16 * 1024 * 1024  # a scenario file larger than this is refused, unread


def _read_text(p: Path, asked: str | Path | None, source: str) -> str:
    """The scenario file's text, or a ScenarioError that says what the path is instead."""
    if not p.exists():
        where = f"no such file {str(p.resolve())!r}"
        if asked is not None and Path(asked).parent == Path(".") and not Path(asked).suffix:
            names = ", ".join(f.stem for f in shipped_scenarios())
            where += f", and no shipped scenario named {str(asked)!r} (shipped: {names})"
        raise ScenarioError([where], source)
    if not p.is_file():  # a directory, a FIFO, a device: reading it could hang or mislead
        raise ScenarioError([f"{str(p)!r} is not a regular file"], source)
    size = p.stat().st_size
    if size > MAX_FILE_BYTES:
        limit = MAX_FILE_BYTES >> 20
        raise ScenarioError(
            [f"the file is {size / 2**20:.0f} MiB: scenario files above {limit} MiB are refused"],
            source,
        )
    try:
        return p.read_bytes().decode("utf-8")
    except OSError as exc:
        raise ScenarioError([f"cannot read the file: {exc.strerror or exc}"], source) from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            [f"not UTF-8 text: byte {exc.object[exc.start]:#04x} at offset {exc.start}"], source
        ) from None


def scenario_from_dict(data: Mapping[str, Any], source: str = "<resolved>") -> Scenario:
    """Rebuild a scenario from ``Scenario.to_dict()`` output (as a trace header stores it): a
    run's record, read where the laws it ran may not be importable (they are not imported; the
    laws' parameters are the recorded ones)."""
    return build_scenario(copy.deepcopy(dict(data)), source, recorded=True)
