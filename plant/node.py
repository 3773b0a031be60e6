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

import time
from collections.abc import Callable, Mapping
from typing import Any, Final

from bus.messages import Clock, Command, Control, Measurement, Reference
from bus.node import GONE_GRACE_S
from bus.transport import Publisher, Transport
from plant.backend import Fleet, RobotBackend
from plant.barrier import no_answer
from plant.faults import Rejoin
from plant.network import NetworkRecord
from plant.participants import absent, who
from plant.session import PlantSession
from plant.trace import TraceWriter
from primitives.errors import OutputError, PlantError
from scenarios.schema import Scenario

ProgressFn = Callable[[int, int, float], None]
"""Called with (tick, last tick, ticks per second) about twice a second."""
StartFn = Callable[[int, int, int, float], None]
"""Called, while a start takes a while, with the participants present, ready and expected, and
the seconds since the plant started."""

PROGRESS_EVERY_S: Final = 0.5
START_PROGRESS_EVERY_S: Final = 2.0  # (a start that takes longer is shown: hundreds of processes)


class PlantNode(PlantSession):
    """The plant process's state machine: the ticks, on the session's participants and end."""

    def __init__(
        self,
        scenario: Scenario,
        run_id: str,
        prefix: str,
        backends: Mapping[str, RobotBackend],
        writer: TraceWriter,
        progress: ProgressFn | None = None,
        clock: Callable[[], float] = time.monotonic,
        starting: StartFn | None = None,
    ) -> None:
        super().__init__(scenario, run_id, prefix, writer, clock)
        self.backends = backends
        self.fleet = Fleet(backends, self.ids)
        self._truth: list[tuple[float, ...]] = []  # every robot's true state at the current tick
        # the order its measurements go out in (indices into ids); a run in one process sets one
        # that keeps graph neighbours close (scenarios.graph.sweep_order): the same results
        self.sweep: list[int] = list(range(len(self.ids)))
        self.progress = progress
        self.starting = starting
        self.K = scenario.time.ticks
        self.dt = scenario.time.dt_s
        self.rejoin: Rejoin | None = None  # restarted controllers the current tick waits for
        self.rejoins: list[dict[str, Any]] = []  # (manifest) who rejoined when, after what wait
        self.network = None if scenario.network_is_perfect else NetworkRecord(scenario)
        self.pace = scenario.run.pace  # (paced runs) simulated seconds per wall second
        self.paced_until: float | None = None  # the time the next tick of a paced run starts at

    # --- lifecycle -----------------------------------------------------------------
    def start(self, transport: Transport) -> None:
        self.transport = transport
        # the start is timed from here, where the plant joins the bus (in one process, the
        # controllers are made before it joins: 5 s at 10,000 robots, no one's lateness)
        now = self._clock()
        self.times.created_s = now
        self._deadline = now + self.scenario.run.start_timeout_s
        keys = self.keys
        for r in self.ids:
            self.subscribe(keys.command(r), Command.KIND, r, self._on_command)
            self._command_keys[keys.command(r)] = r
        if self.has_reference:
            self.subscribe(keys.reference_state, Reference.KIND, "reference", self._on_reference)
        self.subscribe(keys.control, Control.KIND, "plant", self._on_control)
        transport.subscribe(keys.info_all, self._on_info_payload)
        # each robot's measurement publisher, in the order of ids (found by index, not by name)
        self._pub_meas: list[Publisher] = [
            transport.publisher(keys.measurement(r)) for r in self.ids
        ]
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

    def on_sees(self, observer: str, robot: str, present: bool) -> None:
        if present and self.phase == "rejoining":
            try:
                self._try_rejoin()
            except OutputError as exc:
                self._cannot_write(exc)

    def on_token(self, kind: str, role: str, ident: str, present: bool) -> None:
        if (role, ident) not in self.expected:
            return
        try:
            self._token_changed(kind, role, ident, present)
        except OutputError as exc:
            self._cannot_write(exc)

    def _token_changed(self, kind: str, role: str, ident: str, present: bool) -> None:
        if kind == "ready":  # (counted here: comparing the sets at every token is quadratic)
            (self._unready.discard if present else self._unready.add)((role, ident))
        if self.phase == "waiting" and present and not self._unready:
            self.phase = "running"
            self.times.start_s = self._clock()
            self._begin_tick(0)
        elif self.phase == "waiting" and present:
            # the start goes on while participants keep coming: the timeout counts from the
            # last one that appeared or became ready (a machine starting hundreds of
            # interpreters takes longer than one timeout to start them all)
            now = self._clock()
            self._set_deadline(now + self.scenario.run.start_timeout_s)
            times = self.times
            if self.starting is not None and (
                now - max(times.last_progress_s, times.created_s) >= START_PROGRESS_EVERY_S
            ):
                times.last_progress_s = now
                expected = self.expected
                present_n = sum(1 for x in expected if x in self.alive)
                ready_n = len(expected) - len(self._unready)
                self.starting(present_n, ready_n, len(expected), now - times.created_s)
        elif present and self.phase == "rejoining":
            self._try_rejoin()
        elif not present and kind == "alive" and self.phase in ("running", "rejoining"):
            restarting = self.rejoin is not None and ident in self.rejoin.robots
            if role == "agent" and (self.faults.down(ident, self.k) or restarting):
                return  # a planned kill (or a restarted process not yet joined)
            self._gone.append(who(role, ident))
            if self._gone_at is None:
                self._gone_at = self._clock()
                self.wake()
        elif not present and kind == "alive" and self.phase == "ending" and self._all_final():
            self._done()

    # --- a tick ----------------------------------------------------------------------
    def _begin_tick(self, k: int) -> None:
        self.faults.start_tick(k, self.backends, self.writer)
        self.k = k
        self.barrier.begin(k, self.faults)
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
        if self.pace is not None and not self._on_pace(k, now, self.pace):
            return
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
        self._truth = truth = self.fleet.measure()
        faults, ids = self.faults, self.ids
        for i in self.sweep:
            r = ids[i]
            if not faults.down(r, k):
                self._pub_meas[i].put(self.send(Measurement(r, k, faults.sensed(r, k, truth[i]))))

    def _on_pace(self, k: int, now: float, pace: float) -> bool:
        """A paced run: may tick k start now (else the deadline wakes it at its time)? Ticks
        that start late are counted, with how late."""
        due = (self.times.start_s or now) + k * self.dt / pace
        if now < due:
            self.paced_until = due
            self._set_deadline(due)
            return False
        self.paced_until = None
        self.times.paced(now - due)
        return True

    def _on_command(self, msg: Command) -> None:
        r, tick = msg.robot, msg.tick
        if self.phase != "running":
            self._unexpected(self.keys.command(r), f"command of {r} for tick {tick}")
        elif self.free:
            if not self.barrier.keep_command(msg, self.k):
                self._unexpected(self.keys.command(r), f"command of {r} for tick {tick}")
        else:
            taken = self.barrier.command(msg, self.k)
            if taken == "taken":
                if self.barrier.complete(self.k):
                    self._close_tick(*self.barrier.take(self.k, self.faults))
            elif taken == "forged":
                self._forged(
                    self.keys.command(r),
                    f"robot {r}'s commands come from two senders (a second command for tick "
                    f"{tick} arrived at tick {self.k})"
                    if tick <= self.k
                    else f"a command of robot {r} for tick {tick} arrived at tick {self.k}, "
                    "before that tick's measurement was sent",
                )
            else:
                self._unexpected(self.keys.command(r), f"command of {r} for tick {tick}")

    def _on_reference(self, msg: Reference) -> None:
        if self.free:  # the newest (it is published at each tick's start: normally this tick's)
            if self.phase == "running":
                self.barrier.keep_reference(msg, self.k)
        elif self.phase != "running" or not self.barrier.reference(msg, self.k):
            self._unexpected(self.keys.reference_state, f"reference for tick {msg.tick}")
        elif self.barrier.complete(self.k):
            self._close_tick(*self.barrier.take(self.k, self.faults))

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

    # --- deadlines -------------------------------------------------------------------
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
            waited = now_s - self.times.created_s
            self.abort(
                f"start timeout after {self.scenario.run.start_timeout_s:g} s in which no one "
                f"appeared or became ready ({waited:.0f} s since the plant started): "
                + absent(self.ids, self.alive, self.ready, self.has_reference)
            )
        elif self.phase == "rejoining" and self.rejoin is not None:
            missing = "; ".join(self.rejoin.missing(self.faults, self.ready, self.sees))
            self.abort(
                f"tick {self.k}: restart timeout after {self.scenario.run.start_timeout_s:g} s: "
                f"{missing}"
            )
        elif self.phase == "running" and self.paced_until is not None:
            self._publish_tick()
        elif self.phase == "running" and self.free:
            self._close_tick(*self.barrier.take_newest(self.k))
        elif self.phase == "running":
            self.abort(self._missed())
        elif self.phase == "ending":
            self._done()

    def waiting_for(self) -> str:
        """Whose messages the current tick waits for, and why they are not there."""
        return self._late() if self.phase == "running" else self.phase

    def _missed(self, stalled: str | None = None) -> str:
        """Why tick k missed its deadline (``stalled``: the robot whose controller is known to
        be stuck, where the layout can tell)."""
        head = f"tick {self.k} missed its deadline of {self.scenario.run.tick_timeout_s:g} s: "
        if stalled is not None:
            return head + no_answer(stalled)
        return head + self._late()

    def _late(self) -> str:
        def rejected(r: str) -> str | None:
            return self.last_rejected.get(self.keys.command(r))

        return self.barrier.late(self.k, self.faults, self.alive, rejected)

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
