"""One robot's controller as a node: the agent loop of docs/semantics.md, over any transport.

Per tick k: on its measurement it publishes its shared state (once, to its neighbours'
exact keys), then waits for every neighbour's shared state of tick k (and the reference if
pinned), takes for each source the newest message the link model lets it use (its inbox:
hold-last, or the ``drop`` policy), runs the law and publishes the command.

The reference's planned motion (heading, v0, w0 and their derivatives: the feed-forward of
law 3.A) is mission data every robot holds from the scenario, as v0 and w0 are "known to
all" in the thesis; the agent computes it with the reference's own generator, bit for bit
what the reference process computes. Only the measured position r0 travels, and only to the
pinned robots.
"""

from __future__ import annotations

import logging
import os
import signal
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

from agents.contract import NeighbourState, Observation, ReferenceMotion, ReferenceState, RobotState
from agents.reference import ReferenceGenerator
from bus.inbox import Inbox, newest_usable
from bus.links import PERFECT, Link, in_range, input_streams, links_for
from bus.messages import Command, Control, Measurement, Reference, Shared
from bus.node import NodeBase
from bus.transport import Transport
from scenarios.controllers import law_directory, resolve_entry_point
from scenarios.schema import Scenario, is_down

OWN_HISTORY_TICKS: Final = (
    10_000  # own measurements kept (own-via-network, range): beyond any delay
)
log = logging.getLogger("formation.agent")


def where_it_raised(exc: BaseException) -> str:
    """The last frame of an exception's traceback, as ``(file.py, line 12, in update)``."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    f = frames[-1]
    return f" ({Path(f.filename).name}, line {f.lineno}, in {f.name})"


def _kill_this_process() -> None:
    """The fault plan's kill of a controller process: SIGKILL, no clean-up, as a crash."""
    os.kill(os.getpid(), signal.SIGKILL)


def _state(s: tuple[Any, ...]) -> RobotState:
    """A message's five numbers (the codec checked them) as the law reads them."""
    return RobotState(s[0], s[1], s[2], s[3], s[4])


def _reference(msg: Reference, sent: int) -> ReferenceState:
    """A reference message (seven numbers), sent at tick ``sent``, as the law reads it."""
    s = msg.state
    return ReferenceState(s[0], s[1], s[2], s[3], s[4], s[5], s[6], sent)


def build_law(scenario: Scenario, robot_id: str) -> Any:
    """The controller of one robot, as the scenario names it."""
    cls = resolve_entry_point(scenario.robot(robot_id).controller.law, law_directory(scenario))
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
            self.plan = ReferenceGenerator(
                scenario.reference, scenario.time.dt_s, scenario.time.substeps
            )
        net = scenario.network
        if links is None:
            streams = input_streams(self.neighbours, self.pinned, net)
            links = links_for(robot_id, streams, scenario.seed, net, scenario.link_cuts())
        self.shared_in: Inbox[NeighbourState] = Inbox(self.neighbours, links)
        self.reference_in: Inbox[Reference] = Inbox(["reference"] if self.pinned else [], links)
        self._own_link = links.get("measurement", PERFECT)
        self._exact = net.missing == "drop"
        self._range = net.range_m
        self._own_via_network = net.own_via_network
        self._own: dict[int, Measurement] = {}  # own measurements, for own-via-network and range
        self.k = 0
        self.dt = scenario.time.dt_s
        self._meas: Measurement | None = None
        self._have = 0  # inputs of tick k in so far (the measurement, neighbours, the reference)
        self._state = RobotState(
            0.0, 0.0, 0.0, 0.0, 0.0
        )  # the last measurement, as the law reads it
        self._law_state: Any = None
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
        self._start_deadline = clock() + scenario.run.start_timeout_s
        self._clock = clock
        # a tick whose inputs are not all in after half the tick's deadline is reported to the
        # plant (whom it waits for), so that the plant can tell the robot that stopped answering
        # from those that wait for it
        self._report_after_s = scenario.run.tick_timeout_s / 2
        self._waiting_since: float | None = None
        self._broken = False  # its law raised: it acts no more (the plant ends the run)

    # --- lifecycle -----------------------------------------------------------------
    def start(self, transport: Transport) -> None:
        self.transport = transport
        keys = self.keys
        self.subscribe(
            keys.measurement(self.robot_id), Measurement.KIND, "plant", self._on_measurement
        )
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
            if role == "plant":
                self.lose_plant()
            return
        needed = {("plant", "plant")} | {("agent", j) for j in self.neighbours}
        if not self._ready_sent and needed <= self.alive:
            self._ready_sent = True
            self.send_info(final=False)
            self.declare_ready()

    def next_deadline(self) -> float | None:
        lost = self.plant_loss_due()
        if lost is not None:
            return lost
        if not self._started:
            return self._start_deadline
        if self._waiting_since is not None:
            return self._waiting_since + self._report_after_s
        return None

    def on_deadline(self, now_s: float) -> None:
        lost = self.plant_loss_due()
        if lost is not None:
            if now_s >= lost:
                self.name_plant_loss(f" (tick {self.k})")
            return
        if self._started:
            since = self._waiting_since
            if since is not None and now_s >= since + self._report_after_s:
                self._waiting_since = None  # (once a tick)
                self.send_report({"waiting": {"tick": self.k, "for": self._missing(self.k)}})
            return
        if now_s < self._start_deadline:
            return
        if self._ready_sent and ("plant", "plant") in self.alive:
            return  # the plant's barrier decides (a restarted controller may wait long)
        what = "the plant did not start" if ("plant", "plant") in self.alive else "no plant seen"
        missing = [j for j in self.neighbours if ("agent", j) not in self.alive]
        if missing:
            what += f"; neighbours not seen: {', '.join(missing)}"
        timeout = self.scenario.run.start_timeout_s
        self.fail(f"robot {self.robot_id}: the run did not start within {timeout:g} s ({what})")

    # --- messages ------------------------------------------------------------------
    def _on_measurement(self, msg: Measurement) -> None:
        if self.free:
            self._free_step(msg)
            return
        robot, tick = msg.robot, msg.tick
        if self._broken:
            return
        if (
            not self._started
            and robot == self.robot_id
            and tick in self._start_ticks
            and tick != self.k
        ):
            self._join_at(tick)  # a restarted controller: its first tick
        key = self.keys.measurement(self.robot_id)
        if robot != self.robot_id or tick != self.k or self._meas is not None:
            if (
                self._started
                and robot == self.robot_id
                and (tick < self.k or (tick == self.k and self._meas is not None))
            ):
                self._forged_seen(
                    key,
                    f"robot {robot}'s measurements come from two senders (a second one for tick "
                    f"{tick} arrived at tick {self.k})",
                )
                return
            self._unexpected(key, f"measurement for {robot} tick {tick}")
            return
        own = _state(msg.state)
        try:
            if not self._started:  # the law starts from the robot's state now (fresh state)
                self._law_state = self.law.init_state(own)
            extra = self.law.shared(self._law_state, own)
        except Exception as exc:  # noqa: BLE001 - a user's law: whatever it raises ends the run
            self._law_failed(tick, "init_state" if not self._started else "shared", exc)
            return
        self._started = True
        self._meas = msg
        self._measured = own
        self._waiting_since = self._clock()
        if self._own_via_network or self._range is not None:
            self._own[tick] = msg
            for s in [s for s in self._own if s < tick - OWN_HISTORY_TICKS]:
                del self._own[s]
        self._pub_shared.put(self.send(Shared(self.robot_id, tick, msg.state, extra)))
        self._arrived(tick)

    def _join_at(self, k: int) -> None:
        """Start at tick ``k`` (a restart): what came earlier is not this process's business."""
        self.k = k
        self.shared_in.forget_before(k)
        self.reference_in.forget_before(k)
        self._count_early(k)

    def _last_allowed(self, tick: int) -> int | None:
        """The newest sending tick an input may have now (a neighbour may be a tick ahead);
        None to drop one of ``tick`` silently (sent before this restarted process's time)."""
        if self._started or tick in self._start_ticks:
            return self.k + 1 if self._started else tick
        return None

    def _on_shared(self, msg: Shared) -> None:
        j, tick = msg.robot, msg.tick
        nb = NeighbourState(_state(msg.state), tick, msg.extra)
        if self.free:
            self.shared_in.keep_newest(j, tick, nb)
            return
        last = self._last_allowed(tick)
        if last is None:
            return
        if not self.shared_in.add(j, tick, nb, -1, last):
            # in lockstep a robot shares each tick's state once, and at most a tick ahead
            if self._started and (tick <= self.shared_in.latest(j) or tick > last):
                self._forged_seen(
                    self.keys.shared(j),
                    f"robot {j}'s shared states come from two senders (a second one for tick "
                    f"{tick} arrived at tick {self.k})"
                    if tick <= self.shared_in.latest(j)
                    else f"a shared state of robot {j} for tick {tick} arrived at tick {self.k}, "
                    "before that robot could have sent it",
                )
                return
            self._unexpected(self.keys.shared(j), f"shared of {j} tick {tick}")
            return
        self._arrived(tick)

    def _on_reference(self, msg: Reference) -> None:
        if self.free:
            self.reference_in.keep_newest("reference", msg.tick, msg)
            return
        last = self._last_allowed(msg.tick)
        if last is None:
            return
        if not self.reference_in.add("reference", msg.tick, msg, -1, last):
            self._unexpected(self.keys.reference_state, f"reference tick {msg.tick}")
            return
        self._arrived(msg.tick)

    def _on_control(self, msg: Control) -> None:
        if msg.event == "end":
            self.send_info(final=True)
            self.finished = True
        elif msg.event == "kill":
            if msg.reason == self.robot_id:
                self.on_killed()
        else:
            self.send_info(final=True)  # its counters, for the manifest
            self.fail(self.error or f"the plant aborted the run: {msg.reason}")

    def _unexpected(self, key: str, what: str) -> None:
        self.reject(key, "unexpected", f"{what} while at tick {self.k}")

    def _forged_seen(self, key: str, what: str) -> None:
        """Another session publishes as a participant: counted, and the plant told (it ends the
        run saying so)."""
        self.reject(key, "forged", what, warn=False)
        self.send_report({"alarm": {"kind": "forged", "key": key, "text": what}})

    def _law_failed(self, k: int, call: str, exc: Exception) -> None:
        """The law raised: its traceback to this process's log, one line to the plant (which
        ends the run with it); this controller acts no more."""
        law = self.scenario.robot(self.robot_id).controller.law
        what = (
            f"robot {self.robot_id}: its law {law} raised {type(exc).__name__} at tick {k} in "
            f"{call}: {exc}{where_it_raised(exc)}"
        )
        log.error("%s", what, exc_info=exc)
        self.error = what
        self._broken = True
        self._waiting_since = None
        self.send_report({"alarm": {"kind": "law", "tick": k, "text": what}})

    def _missing(self, k: int) -> list[str]:
        """The inputs tick k still waits for: neighbours (their shared state), the reference."""
        out = [
            j
            for j in self.neighbours
            if not self.shared_in.holds(j, k)
            and not (self._outages and is_down(self._outages, j, k))
        ]
        if self.pinned and not self.reference_in.holds("reference", k):
            out.append("reference")
        return out

    # --- the tick --------------------------------------------------------------------
    def _arrived(self, tick: int) -> None:
        """One input of ``tick`` is in (those of the next tick are counted when it starts)."""
        if tick == self.k:
            self._have += 1
            if self._have >= self._inputs(tick):
                self._advance()

    def _inputs(self, k: int) -> int:
        """How many inputs tick k waits for: the measurement, the reference if pinned, and the
        neighbours whose controller is up."""
        n = 1 + int(self.pinned) + len(self.neighbours)
        if self._outages:
            n -= sum(1 for j in self.neighbours if is_down(self._outages, j, k))
        return n

    def _count_early(self, k: int) -> None:
        """Count the inputs of tick ``k`` that came before it began (a neighbour a tick ahead)."""
        self._have = sum(1 for j in self.neighbours if self.shared_in.holds(j, k))
        if self.pinned and self.reference_in.holds("reference", k):
            self._have += 1

    def _advance(self) -> None:
        """Act on tick k: every input it waits for is in."""
        k = self.k
        if self._meas is None:
            return
        neighbours: dict[str, NeighbourState] = {}
        for j in self.neighbours:
            if self._range is not None:  # out of range at the sending tick: never delivered
                self.shared_in.discard(j, self._out_of_range)
            got = self.shared_in.newest(j, k, self._exact)
            if got is not None:
                neighbours[j] = got[1]
        reference = None
        if self.pinned:
            got_r = self.reference_in.newest("reference", k, self._exact)
            if got_r is not None:
                reference = _reference(got_r[1], got_r[0])
        own = self._measured
        if self._own_via_network:
            got_o = newest_usable(self._own, self._own_link, k, self._exact)
            # before the first one arrives, the robot knows where it started (constant history)
            own = _state(got_o[1].state if got_o is not None else min(self._own.items())[1].state)
        self._waiting_since = None
        if not self._act(k, own, neighbours, reference):
            return
        self._meas = None
        self.k = k + 1
        self._count_early(k + 1)

    def _out_of_range(self, s: int, nb: NeighbourState) -> bool:
        own = self._own.get(s)
        return own is not None and not in_range(
            self._range, own.state, (nb.state.x_m, nb.state.y_m)
        )

    def _act(
        self,
        k: int,
        own: RobotState,
        neighbours: dict[str, NeighbourState],
        reference: ReferenceState | None,
        extra_telemetry: dict[str, float] | None = None,
    ) -> bool:
        """Run the law on tick k's observation and publish the command (False: the law raised)."""
        motion = None
        if self.plan is not None:
            p = self.plan.state(k)
            motion = ReferenceMotion(p[2], p[3], p[4], p[5], p[6], k)
        obs = Observation(k, k * self.dt, own, neighbours, reference, motion)
        try:
            self._law_state, out = self.law.update(self._law_state, obs)
            telemetry = (
                out.telemetry if extra_telemetry is None else {**out.telemetry, **extra_telemetry}
            )
            command = Command(self.robot_id, k, out.command, telemetry)
        except Exception as exc:  # noqa: BLE001 - a user's law: whatever it raises ends the run
            self._law_failed(k, "update", exc)
            return False
        self._pub_command.put(self.send(command))
        return True

    def _free_step(self, msg: Measurement) -> None:
        """Free-running: share, then act at once on the newest neighbour states and reference
        that have arrived (whatever their age: the real network's delay and loss show there)."""
        k = msg.tick
        if msg.robot != self.robot_id or (self._started and k <= self.k):
            self._unexpected(
                self.keys.measurement(self.robot_id), f"measurement for {msg.robot} tick {k}"
            )
            return
        if self._broken:
            return
        own = _state(msg.state)
        try:
            if not self._started:
                self._law_state = self.law.init_state(own)
            extra = self.law.shared(self._law_state, own)
        except Exception as exc:  # noqa: BLE001 - a user's law: whatever it raises ends the run
            self._law_failed(k, "init_state" if not self._started else "shared", exc)
            return
        self._started = True
        self.k = k
        self._pub_shared.put(self.send(Shared(self.robot_id, k, msg.state, extra)))
        neighbours = {}
        for j in self.neighbours:
            got = self.shared_in.kept(j)
            if got is not None:
                neighbours[j] = got[1]
        ages = {f"age_{j}": float(k - nb.stamp_tick) for j, nb in neighbours.items()}
        reference = None
        got_r = self.reference_in.kept("reference") if self.pinned else None
        if got_r is not None:
            reference = _reference(got_r[1], got_r[0])
            ages["age_reference"] = float(k - got_r[0])
        self._act(k, own, neighbours, reference, ages)
