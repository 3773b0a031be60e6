"""The resolved, validated form of a scenario: frozen dataclasses, SI units.

Files are TOML (see ``scenarios/*.toml``); ``scenarios.loader.load_scenario`` turns one into a
``Scenario`` or raises a ``ScenarioError`` that lists every problem. A default is defined here
and nowhere else (the network's in ``bus.links``, the profiles' in ``primitives.profiles``).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal, get_args

from bus.links import NetworkSpec
from primitives.profiles import Profile
from scenarios.graph import neighbours as graph_neighbours
from scenarios.network import network_to_dict

# Robot models and their physical parameters, with defaults (None: required).
MODEL_PARAMS: Mapping[str, Mapping[str, float | None]] = {
    # (2.2): front point at d_m ahead of the axle midpoint; input (v, w).
    "kinematic": {"d_m": 0.2},
    # a point moving with its input: state (x, y), input (u_x, u_y); for validation against
    # consensus theory. Its trace columns v, w hold u_x, u_y.
    "single_integrator": {},
    # §4.2 / §5.2: wheel torques as inputs; friction and a bounded disturbance (0 by default)
    "dynamic": {
        "d_m": 0.2,
        "wheel_radius_m": 0.05,
        "half_axle_m": 0.5,
        "mass_kg": 10.0,
        "inertia_kgm2": 5.0,
        "friction_viscous_v": 0.0,
        "friction_viscous_w": 0.0,
        "friction_coulomb_v": 0.0,
        "friction_coulomb_w": 0.0,
        "disturbance_v_nm": 0.0,
        "disturbance_v_omega_radps": 0.0,
        "disturbance_w_nm": 0.0,
        "disturbance_w_omega_radps": 0.0,
    },
}
# Friction and disturbance: they may be zero (every other physical parameter must be > 0).
FRICTION_AND_DISTURBANCE = frozenset(
    {
        "friction_viscous_v",
        "friction_viscous_w",
        "friction_coulomb_v",
        "friction_coulomb_w",
        "disturbance_v_nm",
        "disturbance_v_omega_radps",
        "disturbance_w_nm",
        "disturbance_w_omega_radps",
    }
)
# What only the plant knows (never given to a controller): the true dynamics.
PLANT_ONLY_PARAMS = frozenset({"mass_kg", "inertia_kgm2"}) | FRICTION_AND_DISTURBANCE
Model = Literal[
    "kinematic", "dynamic", "single_integrator"
]  # a robot's model (the keys of MODEL_PARAMS)
Backend = Literal["native", "fmu"]  # what steps a robot: the plant's own numerics, or an FMU
BACKENDS: tuple[Backend, ...] = get_args(Backend)

RUN_DEFAULTS: Mapping[str, Any] = {
    "start_timeout_s": 30.0,
    "tick_timeout_s": 5.0,
    "on_missed_tick": "stop",
    "clock": "lockstep",
    "realtime_factor": 1.0,
}
ON_MISSED_TICK = ("stop",)
CLOCKS = ("lockstep", "paced", "wall")


def _plain(value: Any) -> Any:
    """A parameter value as plain data (profiles become their tables)."""
    return value.to_dict() if isinstance(value, Profile) else value


@dataclass(frozen=True, slots=True)
class TimeSpec:
    """Integer ticks of period ``dt_s``; ``ticks`` is K, so ticks 0..K run."""

    dt_s: float
    duration_s: float
    substeps: int = 1

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    def t(self, tick: int) -> float:
        """Time of a tick, from the integer (never accumulated)."""
        return tick * self.dt_s


@dataclass(frozen=True, slots=True)
class ControllerSpec:
    """A law by entry point (``"module:Class"``) and its parameters."""

    law: str
    params: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class RobotSpec:
    """One robot: initial front-point pose, model and parameters, controller, pattern slot."""

    id: str
    initial: tuple[float, float, float]
    model: Model
    backend: Backend
    params: Mapping[str, float]
    controller: ControllerSpec
    offset: tuple[float, float] | None = None
    initial_velocity: tuple[float, float] = (0.0, 0.0)
    fmu: str = ""  # backend "fmu": "builtin:<model>" or a path to an .fmu
    # backend "fmu": tables of FMU variable names (inputs, outputs, ...) and flat keys
    # (substeps, pose, angles); plant/fmu.py reads it
    fmu_map: Mapping[str, Mapping[str, str] | str] | None = None


@dataclass(frozen=True, slots=True)
class ReferenceSpec:
    """The virtual leader (ch. 3-5): a unicycle whose front point is r0 = (x0, y0)."""

    initial: tuple[float, float, float]
    v: Profile
    w: Profile
    d_m: float


@dataclass(frozen=True, slots=True)
class GraphSpec:
    """Undirected communication graph and the robots that measure the reference."""

    edges: tuple[tuple[str, str], ...]
    pinned: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class EventSpec:
    """A fault at a tick: ``displace`` moves a robot (a sudden error); ``cut_link`` loses the
    messages of ``peer`` to ``robot``; ``bias_sensor`` / ``freeze_sensor`` falsify its own
    measurement; ``kill_agent`` kills the robot's controller process (restarted at ``until_s``),
    its robot meanwhile driven by ``policy``: ``zero`` (stopped) or ``hold`` (last command)."""

    kind: str
    at_s: float
    robot: str
    params: Mapping[str, float]
    peer: str = ""  # cut_link / restore_link: the sender whose messages to ``robot`` are cut
    policy: str = ""  # kill_agent: what drives the robot while its controller is down

    def tick(self, dt_s: float) -> int:
        return int(round(self.at_s / dt_s))

    def until_tick(self, dt_s: float) -> int | None:
        u = self.params.get("until_s", -1.0)
        return None if u < 0 else int(round(u / dt_s))


@dataclass(frozen=True, slots=True)
class Outage:
    """Robot ``robot``'s controller is down for ticks ``start <= k < until`` (None: to the end)."""

    robot: str
    start: int
    until: int | None
    policy: str = "zero"

    def covers(self, k: int) -> bool:
        return k >= self.start and (self.until is None or k < self.until)


def is_down(outages: Sequence[Outage], robot: str, k: int) -> bool:
    """Is ``robot``'s controller down at tick ``k`` under these outages?"""
    return any(o.robot == robot and o.covers(k) for o in outages)


@dataclass(frozen=True, slots=True)
class RunSpec:
    """Wall-clock policies of a distributed run. They never change the trace, except ``clock``:

    ``lockstep`` (default): the plant waits for every command of a tick (deterministic; network
    effects are simulated). ``paced``: lockstep, and tick k starts no earlier than
    k*dt/realtime_factor after tick 0 (1.0: wall time), for nodes and devices that expect real
    time; the trace is the lockstep run's, byte for byte. ``wall``: free-running: tick k starts
    at k*dt of real time, every controller computes at once from the newest messages it has,
    and the plant applies the newest command it has at the end of the tick: real network timing
    changes the result (not deterministic; the processes layout only)."""

    start_timeout_s: float = RUN_DEFAULTS["start_timeout_s"]
    tick_timeout_s: float = RUN_DEFAULTS["tick_timeout_s"]
    on_missed_tick: str = RUN_DEFAULTS["on_missed_tick"]
    clock: str = RUN_DEFAULTS["clock"]
    realtime_factor: float = RUN_DEFAULTS["realtime_factor"]  # (paced runs)

    @property
    def free_running(self) -> bool:
        return self.clock == "wall"

    @property
    def pace(self) -> float | None:
        """Simulated seconds per wall second of a paced run; None if the run is not paced."""
        return self.realtime_factor if self.clock == "paced" else None


@dataclass(frozen=True, slots=True)
class OutputSpec:
    dir: str = "runs"


@dataclass(frozen=True)
class Scenario:
    """A complete, validated scenario."""

    name: str
    description: str
    seed: int
    time: TimeSpec
    robots: tuple[RobotSpec, ...]
    graph: GraphSpec
    reference: ReferenceSpec | None
    run: RunSpec = field(default_factory=RunSpec)
    output: OutputSpec = field(default_factory=OutputSpec)
    events: tuple[EventSpec, ...] = ()
    network: NetworkSpec = field(default_factory=NetworkSpec)
    source: str = "<memory>"
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)
    # what the loader allowed but says (a graph in parts, a run of absurd length)
    notes: tuple[str, ...] = field(default=(), compare=False, repr=False)

    # derived once (a scenario is immutable): laws and checks ask for them per robot
    @functools.cached_property
    def ids(self) -> tuple[str, ...]:
        return tuple(r.id for r in self.robots)

    @functools.cached_property
    def _by_id(self) -> Mapping[str, RobotSpec]:
        by_id: dict[str, RobotSpec] = {}
        for r in self.robots:
            by_id.setdefault(r.id, r)  # (the first, where a bad file repeats an id)
        return by_id

    def robot(self, robot_id: str) -> RobotSpec:
        return self._by_id[robot_id]

    @functools.cached_property
    def neighbours(self) -> Mapping[str, tuple[str, ...]]:
        return graph_neighbours(self.ids, self.graph.edges)

    @functools.cached_property
    def _pinned(self) -> frozenset[str]:
        return frozenset(self.graph.pinned)

    def is_pinned(self, robot_id: str) -> bool:
        return robot_id in self._pinned  # (a set: every robot asks, in a formation of thousands)

    def link_cuts(self) -> list[tuple[str, str, int, int | None]]:
        """Scheduled cuts: (sender, receiver, from tick, until tick or None)."""
        dt = self.time.dt_s
        return [
            (e.peer, e.robot, e.tick(dt), e.until_tick(dt))
            for e in self.events
            if e.kind == "cut_link"
        ]

    def outages(self) -> list[Outage]:
        """Planned controller outages (``kill_agent`` events), in time order."""
        dt = self.time.dt_s
        return [
            Outage(e.robot, e.tick(dt), e.until_tick(dt), e.policy or "zero")
            for e in self.events
            if e.kind == "kill_agent"
        ]

    def start_ticks(self, robot_id: str) -> tuple[int, ...]:
        """The ticks at which a controller process of ``robot_id`` may start: 0 and each restart."""
        return (
            0,
            *(o.until for o in self.outages() if o.robot == robot_id and o.until is not None),
        )

    @property
    def network_is_perfect(self) -> bool:
        return self.network.perfect and not self.link_cuts()

    def agent_view(self) -> Scenario:
        """The scenario as controllers may see it: every plant-only parameter removed (made
        once: every agent of a run in one process asks for it)."""
        return self._agent_view

    @functools.cached_property
    def _agent_view(self) -> Scenario:
        robots = tuple(
            replace(r, params={k: v for k, v in r.params.items() if k not in PLANT_ONLY_PARAMS})
            for r in self.robots
        )
        view = replace(self, robots=robots, raw={})
        view.__dict__["_agent_view"] = view  # (the view's own view is itself)
        return view

    def to_dict(self) -> dict[str, Any]:
        """The resolved scenario as plain data (TOML/JSON/msgpack friendly)."""
        out: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "seed": self.seed,
            "time": {
                "dt_s": self.time.dt_s,
                "duration_s": self.time.duration_s,
                "substeps": self.time.substeps,
            },
            "graph": {
                "edges": [list(e) for e in self.graph.edges],
                "pinned": list(self.graph.pinned),
            },
            "run": {
                "start_timeout_s": self.run.start_timeout_s,
                "tick_timeout_s": self.run.tick_timeout_s,
                "on_missed_tick": self.run.on_missed_tick,
                "clock": self.run.clock,
                **({"realtime_factor": self.run.realtime_factor} if self.run.pace else {}),
            },
            "output": {"dir": self.output.dir},
            "robots": [],
        }
        for r in self.robots:
            rd: dict[str, Any] = {
                "id": r.id,
                "initial": list(r.initial),
                "model": r.model,
                "backend": r.backend,
                **dict(r.params),
                "controller": {
                    "law": r.controller.law,
                    **{k: _plain(v) for k, v in r.controller.params.items()},
                },
                "initial_velocity": list(r.initial_velocity),
            }
            if r.offset is not None:
                rd["offset"] = list(r.offset)
            if r.backend == "fmu":
                rd["fmu"] = r.fmu
                if r.fmu_map:
                    rd["fmu_map"] = {
                        k: v if isinstance(v, str) else dict(v) for k, v in r.fmu_map.items()
                    }
            out["robots"].append(rd)
        if not self.network.perfect or self.network.missing != "hold":
            out["network"] = network_to_dict(self.network)
        if self.events:
            out["events"] = [
                {
                    "kind": e.kind,
                    "at_s": e.at_s,
                    "robot": e.robot,
                    **({"from": e.peer} if e.peer else {}),
                    **({"policy": e.policy} if e.policy else {}),
                    **e.params,
                }
                for e in self.events
            ]
        if self.reference is not None:
            out["reference"] = {
                "initial": list(self.reference.initial),
                "d_m": self.reference.d_m,
                "v": self.reference.v.to_dict(),
                "w": self.reference.w.to_dict(),
            }
        return out
