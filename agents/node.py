"""One robot's controller as a node: the agent loop of cosim.md §3, over any transport.

Per tick k: on its measurement it publishes its shared state (once, to its neighbours'
exact keys), then waits for every neighbour's shared state of tick k (and the reference
if pinned), picks for each source the newest message the link model lets it use
(hold-last), runs the law and publishes the command.

The reference's planned motion (heading, v0, w0 and their derivatives: the feed-forward of
law 3.A) is mission data every robot holds from the scenario, as v0 and w0 are "known to
all" in the thesis; the agent computes it with the reference's own generator, bit for bit
what the reference process computes. Only the measured position r0 travels, and only to the
pinned robots.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Final

from agents.contract import (
    NeighbourState,
    Observation,
    ReferenceMotion,
    ReferenceState,
    RobotState,
)
from agents.reference import ReferenceGenerator
from bus.impair import PERFECT, Link, in_range, input_streams, links_for, newest_arrived
from bus.messages import Command, Control, Measurement, Reference, Shared
from bus.node import NodeBase
from bus.transport import Transport
from scenarios.loader import resolve_entry_point
from scenarios.schema import Scenario, is_down

# The structs of every tick as C statics of the compiled module (setup.py): an imported name is
# otherwise looked up in the module's dict at each use (their modules cannot be compiled)
_ROBOT: Final = RobotState
_NEIGHBOUR: Final = NeighbourState
_OBSERVATION: Final = Observation
_MOTION: Final = ReferenceMotion
_SHARED: Final = Shared
_COMMAND: Final = Command


def _robot(s: tuple[Any, ...]) -> RobotState:
    """A message's state (five floats: the codec checks the length) as the law reads it:
    ``RobotState.of``, here where it is compiled (agents/contract.py is not: its structs are
    msgspec's), called on every measurement and neighbour state."""
    # (positional: cheaper than ``*s`` compiled; the items as objects, not unboxed and boxed again)
    return _ROBOT(s[0], s[1], s[2], s[3], s[4])


def _kill_this_process() -> None:
    """The fault plan's kill of a controller process: SIGKILL, no clean-up, as a crash."""
    import os
    import signal

    os.kill(os.getpid(), signal.SIGKILL)


def build_law(scenario: Scenario, robot_id: str) -> Any:
    """The controller of one robot, as the scenario names it."""
    cls = resolve_entry_point(scenario.robot(robot_id).controller.law)
    return cls.build(scenario, robot_id)


class AgentNode(NodeBase):
    """The controller process of one robot (sans I/O: driven by its transport)."""

    def __init__(
        self,
        scenario: Scenario,
        robot_id: str,
        run_id: str,
        prefix: str,
        links: dict[str, Link] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(run_id, prefix, "agent", robot_id)
        scenario = scenario.agent_view()  # no true mass, inertia, friction or disturbance
        self.scenario = scenario
        self.robot_id = robot_id
        self.law = build_law(scenario, robot_id)
        self.neighbours = scenario.neighbours[robot_id]
        self.pinned = scenario.is_pinned(robot_id)
        self.plan: ReferenceGenerator | None = None
        if scenario.reference is not None and self.law.uses_reference_motion:
            self.plan = ReferenceGenerator(scenario.reference, scenario.time.dt_s, scenario.time.substeps)
        net = scenario.network
        self.links = links if links is not None else links_for(
            robot_id, input_streams(robot_id, self.neighbours, self.pinned, net), scenario.seed, net, scenario.link_cuts()
        )
        self._exact = net.missing == "drop"
        self._range = net.range_m
        self._own_via_network = net.own_via_network
        self._own_buf: dict[int, Measurement] = {}  # own measurements, for own-via-network and range
        self.k = 0
        self.K = scenario.time.ticks
        self.dt = scenario.time.dt_s
        self._meas: Measurement | None = None
        self._own = _ROBOT(0.0, 0.0, 0.0, 0.0, 0.0)  # the state of the last measurement, as the law reads it
        self._nb_buf: dict[str, dict[int, NeighbourState]] = {j: {} for j in self.neighbours}
        self._nb_latest: dict[str, int] = {j: -1 for j in self.neighbours}
        self._ref_buf: dict[int, Reference] = {}
        self._ref_latest = -1
        self._law_state: Any = None
        self._inputs = len(self.neighbours) + int(self.pinned) + 1
        self._have = 0  # inputs of tick self.k received so far (measurement included)
        self._ready_sent = False
        # planned controller outages: a neighbour that is down is not waited for (its last
        # shared state is held, or its term dropped, as for a lost message); this process may
        # itself be a restarted one, whose first tick is one of its robot's restart ticks
        self._outages = [o for o in scenario.outages() if o.robot in self.neighbours]
        self._start_ticks = frozenset(scenario.start_ticks(robot_id))
        if scenario.outages():
            self.targets = frozenset(self.neighbours)
        self.on_killed: Callable[[], None] = _kill_this_process
        self.free = scenario.run.free_running  # free-running: act at once on the newest inputs
        self._started = False
        self._clock = clock
        self._start_deadline = clock() + scenario.run.start_timeout_s

    def _link(self, source: str) -> Link:
        return self.links.get(source, PERFECT)

    # --- lifecycle -----------------------------------------------------------------
    def start(self, transport: Transport) -> None:
        self.transport = transport
        keys = self.keys
        self.subscribe(keys.measurement(self.robot_id), Measurement.KIND, "plant", self._on_measurement)
        for j in self.neighbours:
            self.subscribe(keys.shared(j), Shared.KIND, j, self._on_shared)
        if self.pinned:
            self.subscribe(keys.reference_state, Reference.KIND, "reference", self._on_reference)
        self.subscribe(keys.control, Control.KIND, "plant", self._on_control)
        self._pub_shared = transport.publisher(keys.shared(self.robot_id))
        self._pub_command = transport.publisher(keys.command(self.robot_id))
        self.open_info()
        self.declare_alive()
        self.watch_tokens()

    def on_token(self, kind: str, role: str, ident: str, present: bool) -> None:
        if kind != "alive":
            return
        if not present:
            if role == "plant" and not self.finished:
                self.fail(f"the plant went away (tick {self.k})")
            return
        if self._ready_sent:
            return
        needed = {("plant", "plant")} | {("agent", j) for j in self.neighbours}
        if needed <= self.alive:
            self._ready_sent = True
            self.send_info(final=False)
            self.declare_ready()

    def next_deadline(self) -> float | None:
        return None if self._started else self._start_deadline

    def on_deadline(self, now_s: float) -> None:
        if self._ready_sent and ("plant", "plant") in self.alive:
            return  # ready and the plant is there: the plant's own barrier decides (a restarted
            # controller may wait long for its restart tick)
        if not self._started and now_s >= self._start_deadline:
            seen = ("plant", "plant") in self.alive
            missing = [j for j in self.neighbours if ("agent", j) not in self.alive]
            what = "no plant seen" if not seen else "the plant did not start"
            if missing:
                what += f"; neighbours not seen: {', '.join(missing)}"
            self.fail(f"robot {self.robot_id}: the run did not start within {self.scenario.run.start_timeout_s:g} s ({what})")

    # --- messages ------------------------------------------------------------------
    def _on_measurement(self, msg: Measurement) -> None:
        if self.free:
            self._free_step(msg)
            return
        robot, tick, state = msg.robot, msg.tick, msg.state
        if not self._started and robot == self.robot_id and tick in self._start_ticks and tick != self.k:
            self._join_at(tick)  # a restarted controller: its first tick
        if robot != self.robot_id or tick != self.k or self._meas is not None:
            self.reject(self.keys.measurement(self.robot_id), "unexpected", f"measurement for {robot} tick {tick} while at tick {self.k}")
            return
        own = _robot(state)
        if not self._started:  # the law starts from the robot's state now (fresh law state)
            self._law_state = self.law.init_state(own)
        self._started = True
        self._meas = msg
        self._own = own
        if self._own_via_network or self._range is not None:
            self._own_buf[tick] = msg
            keep = tick - 10_000  # beyond any delay a run can use
            for s in [s for s in self._own_buf if s < keep]:
                del self._own_buf[s]
        extra = self.law.shared(self._law_state, own)
        self._pub_shared.put(self.send(_SHARED(self.robot_id, tick, state, extra)))
        self._arrived(tick)

    def _join_at(self, k: int) -> None:
        """Start at tick ``k`` (a restart): what came earlier is not this process's business."""
        self.k = k
        for j in self.neighbours:
            self._nb_buf[j] = {s: v for s, v in self._nb_buf[j].items() if s >= k}
        self._ref_buf = {s: v for s, v in self._ref_buf.items() if s >= k}
        self._count_early(k)

    def _early(self, tick: int) -> bool | None:
        """Before the first measurement: True to keep an input of ``tick`` (one of the possible
        first ticks), False to drop it silently (sent before this process's time); None after."""
        if self._started:
            return None
        return tick in self._start_ticks

    def _on_shared(self, msg: Shared) -> None:
        j, tick = msg.robot, msg.tick  # (each read of a struct's field is a lookup, compiled too)
        if self.free:  # keep the newest only
            if tick > self._nb_latest[j]:
                self._nb_buf[j] = {tick: _NEIGHBOUR(_robot(msg.state), tick, msg.extra)}
                self._nb_latest[j] = tick
            return
        early = self._early(tick)
        if early is False:
            return
        if tick <= self._nb_latest[j] or (tick > self.k + 1 and not early):
            self.reject(self.keys.shared(j), "unexpected", f"shared of {j} tick {tick} while at tick {self.k}")
            return
        self._nb_buf[j][tick] = _NEIGHBOUR(_robot(msg.state), tick, msg.extra)
        self._nb_latest[j] = tick
        self._arrived(tick)

    def _on_reference(self, msg: Reference) -> None:
        if self.free:
            if msg.tick > self._ref_latest:
                self._ref_buf = {msg.tick: msg}
                self._ref_latest = msg.tick
            return
        early = self._early(msg.tick)
        if early is False:
            return
        if msg.tick <= self._ref_latest or (msg.tick > self.k + 1 and not early):
            self.reject(self.keys.reference_state, "unexpected", f"reference tick {msg.tick} while at tick {self.k}")
            return
        self._ref_buf[msg.tick] = msg
        self._ref_latest = msg.tick
        self._arrived(msg.tick)

    def _on_control(self, msg: Control) -> None:
        if msg.event == "end":
            self.send_info(final=True)
            self.finished = True
        elif msg.event == "kill":
            if msg.reason == self.robot_id:
                self.on_killed()
        else:
            self.fail(f"the plant aborted the run: {msg.reason}")

    # --- the tick --------------------------------------------------------------------
    def _down(self, j: str, k: int) -> bool:
        """Is neighbour j's controller down (planned outage) at tick k?"""
        return is_down(self._outages, j, k)

    def _inputs_at(self, k: int) -> int:
        if not self._outages:
            return self._inputs
        return self._inputs - sum(1 for j in self.neighbours if self._down(j, k))

    def _arrived(self, tick: int) -> None:
        """One input of ``tick`` is in; inputs of the next tick are counted when it starts."""
        if tick == self.k:
            self._have += 1
            if self._have >= self._inputs_at(tick):
                self._advance()

    def _advance(self) -> None:
        k = self.k
        m = self._meas
        if m is None:
            return
        for j in self.neighbours:
            if self._nb_latest[j] < k and not (self._outages and self._down(j, k)):
                return
        if self.pinned and self._ref_latest < k:
            return
        neighbours: dict[str, NeighbourState] = {}
        for j in self.neighbours:
            buf = self._nb_buf[j]
            if self._range is not None:  # out of range at the sending tick: never delivered
                for s in [s for s, nb in buf.items() if s in self._own_buf and not in_range(
                        self._range, self._own_buf[s].state, (nb.state.x_m, nb.state.y_m))]:
                    del buf[s]
            got = newest_arrived(buf, self._link(j), k, self._exact)
            if got is not None:
                neighbours[j] = got[1]
        reference = None
        if self.pinned:
            got_r = newest_arrived(self._ref_buf, self._link("reference"), k, self._exact)
            if got_r is not None:
                s, r = got_r
                reference = ReferenceState.of(r.state, s)
        own = self._own
        if self._own_via_network:
            got_o = newest_arrived(self._own_buf, self._link("measurement"), k, self._exact)
            # before the first one arrives, the robot knows where it started (constant history)
            own = _robot(got_o[1].state if got_o is not None else min(self._own_buf.items())[1].state)
        self._act(k, own, neighbours, reference)
        self._meas = None
        self.k = k + 1
        self._count_early(self.k)

    def _act(self, k: int, own: RobotState, neighbours: dict[str, NeighbourState], reference: ReferenceState | None,
             extra_telemetry: dict[str, float] | None = None) -> None:
        """Run the law on tick k's observation and publish the command."""
        motion = None
        if self.plan is not None:
            p = self.plan.state(k)
            motion = _MOTION(p[2], p[3], p[4], p[5], p[6], k)
        obs = _OBSERVATION(k, k * self.dt, own, neighbours, reference, motion)
        self._law_state, out = self.law.update(self._law_state, obs)
        telemetry = out.telemetry if extra_telemetry is None else {**out.telemetry, **extra_telemetry}
        self._pub_command.put(self.send(_COMMAND(self.robot_id, k, out.command, telemetry)))

    def _free_step(self, msg: Measurement) -> None:
        """Free-running: share, then act at once on the newest neighbour states and reference
        that have arrived (whatever their age: the real network's delay and loss show there)."""
        k = msg.tick
        if msg.robot != self.robot_id or (self._started and k <= self.k):
            self.reject(self.keys.measurement(self.robot_id), "unexpected", f"measurement for {msg.robot} tick {k} after tick {self.k}")
            return
        own = _robot(msg.state)
        if not self._started:
            self._law_state = self.law.init_state(own)
            self._started = True
        self.k = k
        self._pub_shared.put(self.send(_SHARED(self.robot_id, k, msg.state, self.law.shared(self._law_state, own))))
        neighbours = {j: nb for j in self.neighbours for nb in self._nb_buf[j].values()}
        ages = {f"age_{j}": float(k - nb.stamp_tick) for j, nb in neighbours.items()}
        reference = None
        if self.pinned and self._ref_buf:
            s, r = next(iter(self._ref_buf.items()))
            reference = ReferenceState.of(r.state, s)
            ages["age_reference"] = float(k - s)
        self._act(k, own, neighbours, reference, ages)

    def _count_early(self, nxt: int) -> None:
        """Count the inputs of tick ``nxt`` that came early (a neighbour one tick ahead)."""
        self._have = (
            sum(1 for j in self.neighbours if nxt in self._nb_buf[j])
            + int(self.pinned and nxt in self._ref_buf)
        )
