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
from collections.abc import Callable

from agents.contract import NeighbourState, Observation, ReferenceMotion, ReferenceState, RobotState
from agents.inputs import Inputs
from agents.reference import ReferenceGenerator, reference_plan
from agents.running_law import LawFailed, RunningLaw, robot_state
from bus.links import Link, input_streams, links_for
from bus.messages import Command, Control, Measurement, Reference, Shared
from bus.node import NodeBase
from bus.transport import Transport
from scenarios.schema import Scenario

log = logging.getLogger("formation.agent")


def _kill_this_process() -> None:
    """The fault plan's kill of a controller process: SIGKILL, no clean-up, as a crash."""
    os.kill(os.getpid(), signal.SIGKILL)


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
        plan: ReferenceGenerator | None = None,
    ) -> None:
        """``plan``: the reference's motion, where nodes in one process share one (every
        robot's law takes the same numbers; without it the node integrates its own)."""
        super().__init__(run_id, prefix, "agent", robot_id)
        scenario = scenario.agent_view()  # no true mass, inertia, friction or disturbance
        self.scenario = scenario
        self.robot_id = robot_id
        self.law = RunningLaw(scenario, robot_id)
        self.neighbours = scenario.neighbours[robot_id]
        self.pinned = scenario.is_pinned(robot_id)
        self.plan: ReferenceGenerator | None = None
        if scenario.reference is not None and self.law.uses_reference_motion:
            self.plan = plan or reference_plan(scenario)
        if links is None:
            net = scenario.network
            streams = input_streams(self.neighbours, self.pinned, net)
            links = links_for(robot_id, streams, scenario.seed, net, scenario.link_cuts())
        self.inputs = Inputs(scenario, robot_id, links)
        self.shared_in = self.inputs.shared_in
        self.reference_in = self.inputs.reference_in
        self.k = 0
        self.dt = scenario.time.dt_s
        self._meas: Measurement | None = None
        self._have = 0  # inputs of tick k in so far (the measurement, neighbours, the reference)
        self._ready_sent = False
        # this process may be a restarted one, whose first tick is one of its robot's restart ticks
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

    def watched_tokens(self) -> list[str]:
        """The plant's and its neighbours' presence (what its start and its diagnoses need)."""
        keys = self.keys
        return [keys.alive("plant", "plant"), *(keys.alive("agent", j) for j in self.neighbours)]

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
            return self.start_deadline(self._start_deadline)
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
                self.send_report({"waiting": {"tick": self.k, "for": self.inputs.missing(self.k)}})
            return
        due = self.start_deadline(self._start_deadline)
        if due is None or now_s < due:
            return  # (a restarted controller, too, waits as long as the plant does)
        what = "no plant seen"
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
        if robot != self.robot_id or tick != self.k or self._meas is not None:
            key = self.keys.measurement(self.robot_id)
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
        own = robot_state(msg.state)
        try:
            extra = self.law.shared(own, tick)  # (the first: the law starts from this state)
        except LawFailed as exc:
            self._law_failed(exc)
            return
        self._started = True
        self._meas = msg
        self._measured = own
        self._waiting_since = self._clock()
        self.inputs.measured(msg)
        self._pub_shared.put(self.send(Shared(self.robot_id, tick, msg.state, extra)))
        self._arrived(tick)

    def _join_at(self, k: int) -> None:
        """Start at tick ``k`` (a restart): what came earlier is not this process's business."""
        self.k = k
        self.inputs.forget_before(k)
        self._have = self.inputs.early(k)

    def _last_allowed(self, tick: int) -> int | None:
        """The newest sending tick an input may have now (a neighbour may be a tick ahead);
        None to drop one of ``tick`` silently (sent before this restarted process's time)."""
        if self._started or tick in self._start_ticks:
            return self.k + 1 if self._started else tick
        return None

    def _on_shared(self, msg: Shared) -> None:
        j, tick = msg.robot, msg.tick
        nb = NeighbourState(robot_state(msg.state), tick, msg.extra)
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

    def _law_failed(self, failed: LawFailed) -> None:
        """The law raised: its traceback to this process's log, one line to the plant (which
        ends the run with it); this controller acts no more."""
        what = failed.text
        log.error("%s", what, exc_info=failed.cause)
        self.error = what
        self._broken = True
        self._waiting_since = None
        self.send_report({"alarm": {"kind": "law", "tick": failed.tick, "text": what}})

    def _arrived(self, tick: int) -> None:
        """One input of ``tick`` is in (those of the next tick are counted when it starts)."""
        if tick == self.k:
            self._have += 1
            if self._have >= self.inputs.expected(tick):
                self._advance()

    def _advance(self) -> None:
        """Act on tick k: every input it waits for is in."""
        k = self.k
        if self._meas is None:
            return
        own, neighbours, reference = self.inputs.of_tick(k, self._measured)
        self._waiting_since = None
        if not self._act(k, own, neighbours, reference):
            return
        self._meas = None
        self.k = k + 1
        self._have = self.inputs.early(k + 1)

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
            u, telemetry = self.law.update(obs, extra_telemetry)
        except LawFailed as exc:
            self._law_failed(exc)
            return False
        command = Command(self.robot_id, k, u, telemetry)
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
        own = robot_state(msg.state)
        try:
            extra = self.law.shared(own, k)
        except LawFailed as exc:
            self._law_failed(exc)
            return
        self._started = True
        self.k = k
        self._pub_shared.put(self.send(Shared(self.robot_id, k, msg.state, extra)))
        neighbours, reference, ages = self.inputs.newest(k)
        self._act(k, own, neighbours, reference, ages)
