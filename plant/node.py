"""The plant as a node: owns the clock, the barrier, every robot's dynamics and the trace.

Per tick k (docs/semantics.md): apply the tick's faults; publish the clock and each robot's
measurement at t_k; wait until the command of every robot for tick k (and the reference
state) is in (the barrier); record the tick; integrate every robot over [t_k, t_k+1) with its
command held; go on with k + 1. After the last tick it announces the end and waits briefly
for every participant's final report.

Phases: ``waiting`` (for every participant to be ready) -> ``running`` (<-> ``rejoining``, while
a restart tick waits for its restarted controllers) -> ``ending`` -> ``done``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any, Final, Literal

from bus.codec import decode
from bus.inbox import Inbox
from bus.messages import Clock, Command, Control, Info, Measurement, Reference
from bus.node import GONE_GRACE_S, NodeBase
from bus.transport import Publisher, Transport
from plant.backend import Fleet, RobotBackend
from plant.faults import FaultPlan, Rejoin
from plant.network import NetworkRecord
from plant.timing import RunTimes
from plant.trace import TraceWriter
from primitives.errors import DecodeError, OutputError, PlantError
from scenarios.schema import Scenario

ProgressFn = Callable[[int, int, float], None]
"""Called with (tick, last tick, ticks per second) about twice a second."""

BYE_TIMEOUT_S: Final = 3.0
PROGRESS_EVERY_S: Final = 0.5


# where the plant is in a run, and how the run stands (the manifest's and the end record's status)
Phase = Literal["waiting", "running", "rejoining", "ending", "done"]
RunStatus = Literal["running", "ok", "aborted", "interrupted"]


class PlantNode(NodeBase):
    """The plant process's state machine."""

    def __init__(
        self,
        scenario: Scenario,
        run_id: str,
        prefix: str,
        backends: Mapping[str, RobotBackend],
        writer: TraceWriter,
        progress: ProgressFn | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(run_id, prefix, "plant", "plant")
        self.scenario = scenario
        self.ids = scenario.ids
        self.backends = backends
        self.fleet = Fleet(backends, self.ids)
        self._truth: list[tuple[float, ...]] = []  # every robot's true state at the current tick
        self.writer = writer
        self.progress = progress
        self._clock = clock
        self.K = scenario.time.ticks
        self.dt = scenario.time.dt_s
        self.has_reference = scenario.reference is not None
        self.expected: set[tuple[str, str]] = {("agent", r) for r in self.ids}
        if self.has_reference:
            self.expected.add(("reference", "reference"))
        self.k = -1
        self.phase: Phase = "waiting"
        self.status: RunStatus = "running"
        self.free = scenario.run.free_running
        self.commands: Inbox[Command] = Inbox(self.ids)
        self._awaited = len(
            self.ids
        )  # the commands tick k waits for (robots whose controller is up)
        self._commanded = 0  # of which are in
        self.reference_in: Inbox[Reference] = Inbox(["reference"] if self.has_reference else [])
        self.infos: dict[str, dict[str, Any]] = {}
        self._deadline: float | None = clock() + scenario.run.start_timeout_s
        self.times = RunTimes(clock())
        self.faults = FaultPlan(scenario)
        self.rejoin: Rejoin | None = None  # restarted controllers the current tick waits for
        self.rejoins: list[dict[str, Any]] = []  # (manifest) who rejoined when, after what wait
        self.network = None if scenario.network_is_perfect else NetworkRecord(scenario)
        self._sent_controls: set[tuple[int, str, str]] = set()  # to tell them from forged ones
        self._command_keys: dict[str, str] = {}  # command key -> robot
        # (agents' reports) robot -> (a tick, the inputs it still waited for half its deadline in)
        self.waiting: dict[str, tuple[int, list[str]]] = {}
        self._gone: list[str] = []  # who went away, not yet named (GONE_GRACE_S)
        self._gone_at: float | None = None

    # --- lifecycle -----------------------------------------------------------------
    def start(self, transport: Transport) -> None:
        self.transport = transport
        keys = self.keys
        for r in self.ids:
            self.subscribe(keys.command(r), Command.KIND, r, self._on_command)
            self._command_keys[keys.command(r)] = r
        if self.has_reference:
            self.subscribe(keys.reference_state, Reference.KIND, "reference", self._on_reference)
        self.subscribe(keys.control, Control.KIND, "plant", self._on_control)
        transport.subscribe(keys.info_all, self._on_info_payload)
        self._pub_meas: dict[str, Publisher] = {
            r: transport.publisher(keys.measurement(r)) for r in self.ids
        }
        self._pub_clock = transport.publisher(keys.clock) if self.has_reference else None
        self._pub_control = transport.publisher(keys.control)
        self.declare_alive()
        self.watch_tokens()

    def close(self) -> None:
        """Release the backends (FMU instances) and close the trace."""
        self.fleet.close()
        try:
            self.writer.close()
        except OutputError as exc:  # what was left to write did not fit: the run did not end well
            self.status = "aborted"
            self.fail(f"{exc} (the trace keeps the ticks written before)")

    def _on_info_payload(self, key: str, payload: bytes) -> None:
        self.count_received(key)  # (info is not timed: it is not lockstep traffic)
        parsed = self.keys.parse_info(key)
        if parsed is None:
            self.reject(key, "unexpected", "info on a key of no participant")
            return
        role, ident = parsed
        try:
            msg = decode(payload, Info.KIND, self.run_id, ident)
        except DecodeError as exc:
            self.reject(key, exc.category, str(exc))
            return
        if (
            not isinstance(msg, Info)
            or (role, ident) not in self.expected
            or msg.role != role
            or msg.ident != ident
        ):
            self.reject(key, "wrong_sender", f"info from {role}/{ident}, not a participant")
            return
        report = msg.data.get("report")
        if isinstance(report, dict):
            self._on_report(role, ident, report)
            return
        self.infos[f"{role}/{ident}"] = dict(msg.data)
        if self.phase == "ending" and self._all_final():
            self._done()

    def _on_report(self, role: str, ident: str, report: dict[str, Any]) -> None:
        """What a participant says the plant must act on: a tick it waits for (kept for the
        diagnosis of a missed deadline), or an alarm (a law that raised, a forgery it saw)."""
        waiting = report.get("waiting")
        if isinstance(waiting, dict) and role == "agent":
            tick, sources = waiting.get("tick"), waiting.get("for")
            if isinstance(tick, int) and isinstance(sources, list):
                self.waiting[ident] = (tick, [str(x) for x in sources])
            return
        alarm = report.get("alarm")
        if not isinstance(alarm, dict) or self.phase in ("ending", "done"):
            return
        text = str(alarm.get("text", ""))
        who = f"robot {ident}" if role == "agent" else role
        try:
            if alarm.get("kind") == "forged":
                self._forged(str(alarm.get("key", "")), f"{who} saw it: {text}")
            else:
                self.abort(
                    f"{text} (the run stops at tick {max(self.k, 0)}; the trace keeps the ticks "
                    "before it)"
                )
        except OutputError as exc:
            self._cannot_write(exc)

    def refused(self, key: str, category: str, why: str) -> None:
        """A message on one of this plant's keys was refused: a robot's command that is not a
        valid one (not finite numbers, say) stops the run at once."""
        robot = self._command_keys.get(key)
        if robot is None or category != "refused" or self.free or self.phase != "running":
            return
        self.abort(
            f"tick {self.k}: the command of robot {robot} was refused ({why}): the run stops at "
            f"tick {self.k}"
        )

    def _all_final(self) -> bool:
        """Has every participant that is (or was) there sent its final report? (After an abort,
        only those still there: one that has gone will send none.)"""
        aborted = self.status == "aborted"
        return all(
            self.infos.get(f"{role}/{ident}", {}).get("final")
            for role, ident in self.expected
            if ((role, ident) in self.alive or (f"{role}/{ident}" in self.infos and not aborted))
            and not (role == "agent" and self.faults.down(ident, self.k))
        )

    def on_sees(self, observer: str, robot: str, present: bool) -> None:
        if present and self.phase == "rejoining":
            try:
                self._try_rejoin()
            except OutputError as exc:
                self._cannot_write(exc)

    def _cannot_write(self, exc: OutputError) -> None:
        self.abort(
            f"{exc} (the run stops at tick {max(self.k, 0)}; the trace keeps what was written)"
        )

    def on_token(self, kind: str, role: str, ident: str, present: bool) -> None:
        if (role, ident) not in self.expected:
            return
        try:
            self._token_changed(kind, role, ident, present)
        except OutputError as exc:
            self._cannot_write(exc)

    def _token_changed(self, kind: str, role: str, ident: str, present: bool) -> None:
        if self.phase == "waiting" and present and self.expected <= self.ready:
            self.phase = "running"
            self.times.start_s = self._clock()
            self._begin_tick(0)
        elif present and self.phase == "rejoining":
            self._try_rejoin()
        elif not present and kind == "alive" and self.phase in ("running", "rejoining"):
            restarting = self.rejoin is not None and ident in self.rejoin.robots
            if role == "agent" and (self.faults.down(ident, self.k) or restarting):
                return  # a planned kill (or a restarted process not yet joined)
            self._gone.append(f"robot {ident}" if role == "agent" else role)
            if self._gone_at is None:
                self._gone_at = self._clock()
                self.wake()
        elif not present and kind == "alive" and self.phase == "ending" and self._all_final():
            self._done()

    # --- a tick ----------------------------------------------------------------------
    def _begin_tick(self, k: int) -> None:
        self.faults.start_tick(k, self.backends, self.writer)
        self.k = k
        self._commanded = 0
        if self.faults.outages:
            self._awaited = sum(1 for r in self.ids if not self.faults.down(r, k))
        for r in self.faults.kills(k):
            self._control(k, "kill", r)
        restarts = self.faults.restarts(k)
        if restarts:
            self.phase = "rejoining"
            self.rejoin = Rejoin(restarts, k, self._clock())
            self._set_deadline(self.rejoin.since_s + self.scenario.run.start_timeout_s)
            self._try_rejoin()
            return
        self._publish_tick()

    def _try_rejoin(self) -> None:
        rejoin = self.rejoin
        if rejoin is None or rejoin.missing(self.faults, self.ready, self.sees):
            return
        wait = self._clock() - rejoin.since_s
        for r in rejoin.robots:
            self.writer.event(self.k, r, "rejoined", {})
            self.rejoins.append({"robot": r, "tick": self.k, "wait_s": round(wait, 4)})
        self.rejoin = None
        self.phase = "running"
        self._publish_tick()

    def _publish_tick(self) -> None:
        k = self.k
        now = self._clock()
        self.times.tick_started_s = now
        if self.free:  # the tick ends at (k + 1) dt of real time, whatever has arrived by then
            start = self.times.start_s or now
            if now > start + k * self.dt + 0.5 * self.dt:
                self.times.late_ticks += 1
            self._set_deadline(start + (k + 1) * self.dt)
        else:
            self._set_deadline(now + self.scenario.run.tick_timeout_s)
        if self._pub_clock is not None:
            self._pub_clock.put(self.send(Clock(k)))
        # the states of tick k: measured once, sent (as sensed) and then recorded with the commands
        self._truth = self.fleet.measure()
        faults = self.faults
        for r, x in zip(self.ids, self._truth):
            if not faults.down(r, k):
                self._pub_meas[r].put(self.send(Measurement(r, k, faults.sensed(r, k, x))))

    def _on_command(self, msg: Command) -> None:
        r, tick = msg.robot, msg.tick
        if self.free:
            if (
                self.phase != "running"
                or tick > self.k
                or not self.commands.keep_newest(r, tick, msg)
            ):
                self._unexpected(self.keys.command(r), f"command of {r} for tick {tick}")
            return
        if self.phase != "running" or not self.commands.add(r, tick, msg, self.k, self.k):
            if self.phase == "running" and (tick > self.k or tick <= self.commands.latest(r)):
                self._forged(  # its controller commands each tick once, once measured for it
                    self.keys.command(r),
                    f"robot {r}'s commands come from two senders (a second command for tick "
                    f"{tick} arrived at tick {self.k})"
                    if tick <= self.k
                    else f"a command of robot {r} for tick {tick} arrived at tick {self.k}, "
                    "before that tick's measurement was sent",
                )
                return
            self._unexpected(self.keys.command(r), f"command of {r} for tick {tick}")
            return
        self._commanded += 1
        self._try_close()

    def _on_reference(self, msg: Reference) -> None:
        if self.free:  # the newest (it is published at each tick's start: normally this tick's)
            if self.phase == "running" and msg.tick <= self.k:
                self.reference_in.keep_newest("reference", msg.tick, msg)
            return
        if self.phase != "running" or not self.reference_in.add(
            "reference", msg.tick, msg, self.k, self.k
        ):
            self._unexpected(self.keys.reference_state, f"reference for tick {msg.tick}")
            return
        self._try_close()

    def _control(self, k: int, event: str, reason: str = "") -> None:
        self._sent_controls.add((k, event, reason))
        self._pub_control.put(self.send(Control(k, event, reason)))

    def _on_control(self, msg: Control) -> None:
        """The plant alone sends control messages: one it did not send is forged."""
        if (msg.tick, msg.event, msg.reason) not in self._sent_controls:
            said = f": {msg.reason!r}" if msg.reason else ""
            self._forged(
                self.keys.control,
                f"a control message '{msg.event}' for tick {msg.tick}{said} came from a session "
                "that is not this plant (every agent that got it has acted on it)",
            )

    def _forged(self, key: str, what: str) -> None:
        self.reject(key, "forged", what, warn=False)
        self.abort(
            f"{what}: another session on this network publishes as a participant of this run. "
            "In the peer layout any process can; run it through a router with credentials "
            "(formation run --auth, docs/deployment.md) so that only the run's processes publish"
        )

    def _unexpected(self, key: str, what: str) -> None:
        if self.phase in ("ending", "done"):  # in flight when the run ended: counted, no warning
            self.reject(key, "after the end", f"{what} after tick {self.k}", warn=False)
            return
        self.reject(key, "unexpected", f"{what} while at tick {self.k}")

    def _try_close(self) -> None:
        """The barrier: close tick k once every robot whose controller is up has commanded it."""
        k = self.k
        if self._commanded < self._awaited:
            return
        if self.has_reference and not self.reference_in.holds("reference", k):
            return
        cmds = []
        for r in self.ids:
            c = self.commands.take(r, k)
            cmds.append(c if c is not None else self.faults.stand_in(r, k))
        ref = self.reference_in.take("reference", k) if self.has_reference else None
        self._close_tick(cmds, None if ref is None else ref.state)

    def _close_free(self) -> None:
        """Free-running: the tick's real time is up; apply each robot's newest command (zero
        before its first), recording how many ticks old it is."""
        k = self.k
        cmds = []
        for r in self.ids:
            got = self.commands.kept(r)
            if got is None:
                cmds.append(Command(r, k, (0.0, 0.0), {"cmd_age_ticks": math.nan}))
            else:
                c = got[1]
                cmds.append(
                    Command(r, c.tick, c.u, {**c.telemetry, "cmd_age_ticks": float(k - c.tick)})
                )
        ref = self.reference_in.kept("reference") if self.has_reference else None
        self._close_tick(cmds, None if ref is None else ref[1].state)

    def _close_tick(self, cmds: list[Command], ref: Any) -> None:
        """Record tick k (states at t_k, commands, telemetry, reference), step, go on."""
        k = self.k
        now = self._clock()
        self.times.barrier_ns.add(int((now - self.times.tick_started_s) * 1e9))
        t = k * self.dt
        states = self._truth  # (nothing moved the robots since they were measured for tick k)
        us = [c.u for c in cmds]
        self.faults.remember(self.ids, us)
        stepping: PlantError | None = None
        if k < self.K:  # the robots' step begins: FMU hosts make theirs while the tick is written
            try:
                self.fleet.start(us, t, self.dt)
            except PlantError as exc:
                stepping = exc
        # the record goes before the next tick begins (that writes its events; a rejoin may be
        # recorded at once or later): any other order would depend on timing
        try:
            self.writer.tick(k, t, states, us, [c.telemetry for c in cmds], ref)
            if self.network is not None:
                self.writer.link(self.network.rows(k, dict(zip(self.ids, states))))
        except OutputError as exc:
            self._cannot_write(exc)
            return
        self.times.ticks_done = k + 1
        if self.progress is not None and (
            now - self.times.last_progress_s >= PROGRESS_EVERY_S or k == self.K
        ):
            self.times.last_progress_s = now
            self.progress(k, self.K, self.rate())
        if k == self.K:
            self._finish()
            return
        try:
            if stepping is not None:
                raise stepping
            self.fleet.finish(t, self.dt)
            self._begin_tick(k + 1)
        except PlantError as exc:
            self.abort(f"{exc} (the run stops at tick {k}; the trace up to it is kept)")
        except OutputError as exc:
            self._cannot_write(exc)

    def interrupt(self) -> None:
        """A stop signal came (from the signal's handler, any thread): give up a call an FMU
        robot's host may be stuck in, so that the stop is handled at once."""
        self.fleet.cancel()

    def rate(self) -> float:
        return self.times.rate(self._clock())

    # --- the end -----------------------------------------------------------------------
    def _finish(self) -> None:
        self.times.end_s = self._clock()
        self.status = "ok"
        try:
            self.writer.end(self.k, "ok")
        except OutputError as exc:
            self._cannot_write(exc)
            return
        self.phase = "ending"
        self._set_deadline(self._clock() + BYE_TIMEOUT_S)
        self._control(self.k, "end")
        if self._all_final():
            self._done()

    def _done(self) -> None:
        self.phase = "done"
        self._deadline = None
        self.finished = True

    def abort(self, reason: str) -> None:
        """Stop the run: record why, tell everyone, and finish with an error once every process
        still there has sent its final report (its counters, for the manifest) or after
        ``BYE_TIMEOUT_S``."""
        if self.phase == "done" or self.status == "aborted":
            return
        self.times.end_s = self._clock()
        self.status = "aborted"
        try:
            self.writer.end(max(self.k, 0), "aborted", reason)
        except OutputError as exc:
            reason = f"{reason}; {exc}"
        self.error = reason
        if self.transport is None:
            self._done()
            return
        self._control(max(self.k, 0), "abort", reason)
        self.phase = "ending"
        self._set_deadline(self._clock() + BYE_TIMEOUT_S)
        if self._all_final():
            self._done()

    # --- deadlines -------------------------------------------------------------------
    def next_deadline(self) -> float | None:
        if self._gone_at is not None:
            gone = self._gone_at + GONE_GRACE_S
            return gone if self._deadline is None else min(gone, self._deadline)
        return self._deadline

    def _name_the_gone(self) -> None:
        """Who went away, named once what went with them is known."""
        gone, self._gone, self._gone_at = self._gone, [], None
        if self.phase not in ("running", "rejoining") or not gone:
            return
        others = sorted(self.expected)
        still = [x for x in others if x in self.alive]
        if len(gone) > 1 and not still:
            via = (
                "the router they all reach went away (or this plant's link to it)"
                if self.via_router
                else "this plant lost its network"
            )
            self.abort(f"every other process of the run went away at once at tick {self.k}: {via}")
            return
        names = ", ".join(gone)
        self.abort(
            f"{names} went away at tick {self.k} (its process ended or lost its session)"
            if len(gone) == 1
            else f"{names} went away at tick {self.k} (their processes ended or lost their "
            "sessions)"
        )

    def _set_deadline(self, t: float) -> None:
        """Move the next deadline; wake the serving loop if it is now earlier (the loop sleeps
        until the deadline it last read)."""
        old = self._deadline
        self._deadline = t
        if old is None or t < old:
            self.wake()

    def on_deadline(self, now_s: float) -> None:
        if self._gone_at is not None and now_s >= self._gone_at + GONE_GRACE_S:
            try:
                self._name_the_gone()
            except OutputError as exc:
                self._cannot_write(exc)
            return
        if self._deadline is None or now_s < self._deadline:
            return
        if self.phase == "waiting":
            self.abort(
                f"start timeout after {self.scenario.run.start_timeout_s:g} s: {self._absent()}"
            )
        elif self.phase == "rejoining" and self.rejoin is not None:
            missing = "; ".join(self.rejoin.missing(self.faults, self.ready, self.sees))
            self.abort(
                f"tick {self.k}: restart timeout after {self.scenario.run.start_timeout_s:g} s: "
                f"{missing}"
            )
        elif self.phase == "running" and self.free:
            self._close_free()
        elif self.phase == "running":
            self.abort(self._missed())
        elif self.phase == "ending":
            self._done()

    def _absent(self) -> str:
        """Who the start barrier waits for."""

        def name(role: str, ident: str) -> str:
            return f"robot {ident}" if role == "agent" else role

        absent = sorted(self.expected - self.alive)
        waiting = sorted((self.expected & self.alive) - self.ready)
        parts = []
        if absent:
            parts.append("never appeared: " + ", ".join(name(r, i) for r, i in absent))
        if waiting:
            parts.append(
                "present but waiting for their peers: " + ", ".join(name(r, i) for r, i in waiting)
            )
        return "; ".join(parts)

    def waiting_for(self) -> str:
        """Whose messages the current tick waits for, and why they are not there."""
        return self._late() if self.phase == "running" else self.phase

    def _missed(self, stalled: str | None = None) -> str:
        """Why tick k missed its deadline (``stalled``: the robot whose controller is known to
        be stuck, where the layout can tell)."""
        head = f"tick {self.k} missed its deadline of {self.scenario.run.tick_timeout_s:g} s: "
        if stalled is not None:
            return head + self._no_answer(stalled)
        return head + self._late()

    @staticmethod
    def _no_answer(r: str) -> str:
        return (
            f"robot {r} did not answer (its process is there and had every input of the tick: "
            "its law is slow or stuck, or its process stopped)"
        )

    def _why_no_command(self, r: str) -> str:
        rejected = self.last_rejected.get(self.keys.command(r))
        if rejected is not None:  # it came, and was refused
            return f"robot {r} (its command arrived and was rejected: {rejected})"
        return f"robot {r} ({'late' if ('agent', r) in self.alive else 'gone'})"

    def _late(self) -> str:
        """Who the barrier of tick k waits for, and why: the robots that did not answer (their
        process is there and waits for nothing: they are the cause), those that wait for them
        (their reports say whom for), those whose process has gone or whose command was
        refused."""
        k = self.k
        late = [r for r in self.ids if not self.commands.holds(r, k) and not self.faults.down(r, k)]
        waits = {r: w[1] for r, w in self.waiting.items() if w[0] == k and r in late}
        quiet = [
            r
            for r in late
            if r not in waits
            and ("agent", r) in self.alive
            and self.keys.command(r) not in self.last_rejected
        ]
        parts = [self._no_answer(r) for r in quiet]
        parts += [self._why_no_command(r) for r in late if r not in waits and r not in quiet]
        for r in late:
            if r in waits:
                whom = ", ".join(waits[r]) or "nothing it names"
                parts.append(f"robot {r} waited for {whom}")
        if self.has_reference and not self.reference_in.holds("reference", k):
            parts.append(
                "reference ("
                + ("late" if ("reference", "reference") in self.alive else "gone")
                + ")"
            )
        return "; ".join(parts) if parts else "nothing it can name"

    def stalled(self, name: str) -> None:
        """The layout saw the controller ``name`` (``agent/r3``) hold up the run longer than
        the tick's deadline (in one process, where the plant cannot wait apart from it)."""
        if self.phase in ("ending", "done"):
            return
        robot = name.split("/", 1)[1] if name.startswith("agent/") else None
        if robot is None or self.phase != "running":
            self.abort(
                f"tick {max(self.k, 0)} missed its deadline of "
                f"{self.scenario.run.tick_timeout_s:g} s: {name} held up the run"
            )
            return
        self.abort(self._missed(stalled=robot))

    # --- what the manifest says --------------------------------------------------------
    def timings(self) -> dict[str, Any]:
        return self.times.to_dict(self._clock())
