"""The plant as a node: owns the clock, the barrier, every robot's dynamics and the trace.

Per tick k (cosim.md §3): publish the clock and each robot's measurement at t_k; wait until
the command of every robot for tick k (and the reference state) is in; record the tick;
integrate every robot over [t_k, t_k+1) with its command held; go on with k + 1. After the
last tick it announces the end and waits briefly for every participant's final report.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any

from bus.codec import decode_timed
from bus.impair import in_range, input_streams, links_for
from bus.messages import Clock, Command, Control, Info, Measurement, Reference
from bus.node import NodeBase
from bus.transport import Publisher, Transport
from formation.errors import DecodeError, PlantError
from formation.stats import summary
from plant.native import RobotBackend
from plant.trace import TraceWriter
from scenarios.schema import Scenario, is_down

ProgressFn = Callable[[int, int, float], None]
"""Called with (tick, last tick, ticks per second) about twice a second."""

BYE_TIMEOUT_S = 3.0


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
        self._robots = [backends[r] for r in self.ids]  # (in the order of ids: no lookup per robot and tick)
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
        self.phase = "waiting"  # waiting -> running -> ending -> done
        self._cmds: dict[str, Command] = {}
        self._ref: Reference | None = None
        self.infos: dict[str, dict[str, Any]] = {}
        self._deadline: float | None = clock() + scenario.run.start_timeout_s
        self._tick_started = 0.0
        self.barrier_s: list[float] = []
        self.t_created = clock()
        self.t_start: float | None = None
        self.t_end: float | None = None
        self._last_progress = 0.0
        self.status = "running"
        self.ticks_done = 0
        net = scenario.network
        self._record_links = not scenario.network_is_perfect
        self._links: list[tuple[str, str, str, Any]] = []  # (receiver, stream, sender, link)
        if self._record_links:
            nbs = scenario.neighbours
            for r in self.ids:
                streams = input_streams(r, nbs[r], scenario.is_pinned(r), net)
                for name, link in links_for(r, streams, scenario.seed, net, scenario.link_cuts()).items():
                    sender = dict(streams)[name]
                    self._links.append((r, name, sender, link))
        self.free = scenario.run.free_running
        self._newest: dict[str, Command] = {}  # free-running: each robot's newest command
        self._newest_ref: Reference | None = None
        self.overruns = 0  # free-running: ticks that began late (the plant fell behind real time)
        self._outages = scenario.outages()
        self._last_u: dict[str, tuple[float, ...]] = {}  # the command each robot had last
        self._rejoin: list[str] = []  # robots whose restarted controller tick k waits for
        self.rejoins: list[dict[str, Any]] = []  # (manifest) who rejoined when, after what wait
        self._publishers_to: dict[str, set[str]] = {
            r: set(scenario.neighbours[r]) | ({"reference"} if self.has_reference and scenario.is_pinned(r) else set()) for r in self.ids
        }
        self._events: dict[int, list[Any]] = {}
        self._sensor_faults: dict[str, list[Any]] = {}
        self._frozen: dict[tuple[str, int], tuple[float, ...]] = {}
        for ev in scenario.events:
            self._events.setdefault(ev.tick(self.dt), []).append(ev)
            if ev.kind in ("bias_sensor", "freeze_sensor"):
                self._sensor_faults.setdefault(ev.robot, []).append(ev)

    # --- lifecycle -----------------------------------------------------------------
    def start(self, transport: Transport) -> None:
        self.transport = transport
        keys = self.keys
        for r in self.ids:
            self.subscribe(keys.command(r), Command.KIND, r, self._on_command)
        if self.has_reference:
            self.subscribe(keys.reference_state, Reference.KIND, "reference", self._on_reference)
        transport.subscribe(keys.info_all, self._on_info_payload)
        self._pub_meas: dict[str, Publisher] = {r: transport.publisher(keys.measurement(r)) for r in self.ids}
        self._pub_clock = transport.publisher(keys.clock) if self.has_reference else None
        self._pub_control = transport.publisher(keys.control)
        self.declare_alive()
        self.watch_tokens()

    def _on_info_payload(self, key: str, payload: bytes) -> None:
        self.count_received(key)  # (info is not timed: it is not lockstep traffic)
        parsed = self.keys.parse_info(key)
        if parsed is None:
            self.reject(key, "unexpected", "info on a key of no participant")
            return
        role, ident = parsed
        try:
            msg = decode_timed(payload, Info.KIND, self.run_id, ident)[0]
        except DecodeError as exc:
            self.reject(key, exc.category, str(exc))
            return
        assert isinstance(msg, Info)
        if (role, ident) not in self.expected or msg.role != role or msg.ident != ident:
            self.reject(key, "wrong_sender", f"info from {role}/{ident}, not a participant")
            return
        self.infos[f"{role}/{ident}"] = dict(msg.data)
        if self.phase == "ending" and self._all_final():
            self._done()

    def _all_final(self) -> bool:
        return all(
            self.infos.get(f"{role}/{ident}", {}).get("final")
            for role, ident in self.expected
            if ((role, ident) in self.alive or f"{role}/{ident}" in self.infos) and not (role == "agent" and self.down(ident, self.k))
        )

    def down(self, r: str, k: int) -> bool:
        """Is robot r's controller down (planned outage) at tick k?"""
        return bool(self._outages) and is_down(self._outages, r, k)  # (most runs plan none)

    def on_sees(self, observer: str, robot: str, present: bool) -> None:
        if present and self.phase == "rejoining":
            self._try_rejoin()

    def on_token(self, kind: str, role: str, ident: str, present: bool) -> None:
        if (role, ident) not in self.expected:
            return
        if self.phase == "waiting" and present and self.expected <= self.ready:
            self._begin()
            return
        if present and self.phase == "rejoining":
            self._try_rejoin()
            return
        if not present and kind == "alive" and self.phase in ("running", "rejoining"):
            if role == "agent" and (self.down(ident, self.k) or ident in self._rejoin):
                return  # a planned kill (or a restarted process not yet joined)
            who = f"robot {ident}" if role == "agent" else role
            self.abort(f"{who} went away at tick {self.k} (its process ended or lost its session)")
        elif not present and kind == "alive" and self.phase == "ending" and self._all_final():
            self._done()

    def _begin(self) -> None:
        self.phase = "running"
        self.t_start = self._clock()
        self._begin_tick(0)

    def _apply_events(self, k: int) -> None:
        for ev in self._events.get(k, ()):
            if ev.kind == "displace":
                p = ev.params
                self.backends[ev.robot].displace(p["dx_m"], p["dy_m"], p["dtheta_rad"])
            self.writer.event(k, ev.robot, ev.kind, {**dict(ev.params), **({"from": ev.peer} if ev.peer else {}),
                                                     **({"policy": ev.policy} if ev.policy else {})})

    def _sensed(self, r: str, k: int, x: tuple[float, ...]) -> tuple[float, ...]:
        """What robot r's sensor reports at tick k when its true state is x: the truth, unless a
        sensor fault is active."""
        for ev in self._sensor_faults.get(r, ()):
            a, b = ev.tick(self.dt), ev.until_tick(self.dt)
            if k >= a and (b is None or k < b):
                if ev.kind == "freeze_sensor":
                    x = self._frozen.setdefault((r, a), x)
                else:
                    p = ev.params
                    x = (x[0] + p["dx_m"], x[1] + p["dy_m"], x[2] + p["dtheta_rad"], x[3], x[4])
        return x

    def close(self) -> None:
        """Release the backends (FMU instances) and close the trace."""
        for b in self.backends.values():
            b.close()
        self.writer.close()

    def _begin_tick(self, k: int) -> None:
        self._apply_events(k)
        self.k = k
        self._cmds = {}
        self._ref = None
        for o in self._outages:
            if o.start == k:  # the fault plan kills this controller now
                self._pub_control.put(self.send(Control(k, "kill", o.robot)))
        self._rejoin = [o.robot for o in self._outages if o.until == k]
        if self._rejoin:
            self.phase = "rejoining"
            self._rejoin_since = self._clock()
            self._set_deadline(self._rejoin_since + self.scenario.run.start_timeout_s)
            self._try_rejoin()
            return
        self._publish_tick()

    def _rejoined(self, r: str) -> bool:
        """Robot r's restarted controller is ready and known to everyone who publishes to it."""
        return ("agent", r) in self.ready and all((p, r) in self.sees for p in self._publishers_to[r])

    def _try_rejoin(self) -> None:
        if not all(self._rejoined(r) for r in self._rejoin):
            return
        wait = self._clock() - self._rejoin_since
        for r in self._rejoin:
            self.writer.event(self.k, r, "rejoined", {})
            self.rejoins.append({"robot": r, "tick": self.k, "wait_s": round(wait, 4)})
        self._rejoin = []
        self.phase = "running"
        self._publish_tick()

    def _publish_tick(self) -> None:
        k = self.k
        now = self._clock()
        self._tick_started = now
        if self.free:  # the tick ends at (k + 1) dt of real time, whatever has arrived by then
            assert self.t_start is not None
            if now > self.t_start + k * self.dt + 0.5 * self.dt:
                self.overruns += 1
            self._set_deadline(self.t_start + (k + 1) * self.dt)
        else:
            self._set_deadline(now + self.scenario.run.tick_timeout_s)
        if self._pub_clock is not None:
            self._pub_clock.put(self.send(Clock(k)))
        # the states of tick k: measured once, sent (as sensed) and then recorded with the commands
        truth: list[tuple[float, ...]] = [b.measure() for b in self._robots]
        self._truth = truth
        for r, x in zip(self.ids, truth):
            if not self.down(r, k):
                self._pub_meas[r].put(self.send(Measurement(r, k, self._sensed(r, k, x))))

    # --- the barrier -----------------------------------------------------------------
    def _on_command(self, msg: Command) -> None:
        if self.free:
            last = self._newest.get(msg.robot)
            if self.phase != "running" or msg.tick > self.k or (last is not None and msg.tick <= last.tick):
                self.reject(self.keys.command(msg.robot), "unexpected", f"command of {msg.robot} for tick {msg.tick} while at tick {self.k}")
                return
            self._newest[msg.robot] = msg
            return
        if self.phase != "running" or msg.tick != self.k or msg.robot in self._cmds:
            self.reject(self.keys.command(msg.robot), "unexpected", f"command of {msg.robot} for tick {msg.tick} while at tick {self.k}")
            return
        self._cmds[msg.robot] = msg
        self._try_close()

    def _on_reference(self, msg: Reference) -> None:
        if self.free:  # the newest (it is published at each tick's start: normally this tick's)
            if self.phase == "running" and msg.tick <= self.k and (self._newest_ref is None or msg.tick > self._newest_ref.tick):
                self._newest_ref = msg
            return
        if self.phase != "running" or msg.tick != self.k or self._ref is not None:
            self.reject(self.keys.reference_state, "unexpected", f"reference for tick {msg.tick} while at tick {self.k}")
            return
        self._ref = msg
        self._try_close()

    def _try_close(self) -> None:
        k = self.k
        expected = len(self.ids) if not self._outages else sum(1 for r in self.ids if not self.down(r, k))
        if len(self._cmds) < expected or (self.has_reference and self._ref is None):
            return
        cmds = [self._cmds[r] if r in self._cmds else self._stand_in(r, k) for r in self.ids]
        self._close_tick(cmds, None if self._ref is None else self._ref.state)

    def _close_free(self) -> None:
        """Free-running: the tick's real time is up; apply each robot's newest command (zero
        before its first), recording how many ticks old it is."""
        k = self.k
        cmds = []
        for r in self.ids:
            c = self._newest.get(r)
            if c is None:
                cmds.append(Command(r, k, (0.0, 0.0), {"cmd_age_ticks": math.nan}))
            else:
                cmds.append(Command(r, c.tick, c.u, {**c.telemetry, "cmd_age_ticks": float(k - c.tick)}))
        self._close_tick(cmds, None if self._newest_ref is None else self._newest_ref.state)

    def _close_tick(self, cmds: list[Command], ref: Any) -> None:
        """Record tick k (states at t_k, commands, telemetry, reference), step, go on."""
        k = self.k
        now = self._clock()
        self.barrier_s.append(now - self._tick_started)
        t = k * self.dt
        states = self._truth  # (nothing moved the robots since they were measured for tick k)
        us = [c.u for c in cmds]
        if self._outages:
            self._last_u.update(zip(self.ids, us))
        # the record goes before the next tick begins (that writes its events; a rejoin may be
        # recorded at once or later): any other order would depend on timing
        self.writer.tick(k, t, states, us, [c.telemetry for c in cmds], ref)
        if self._record_links:
            self.writer.link(self._link_rows(k, dict(zip(self.ids, states))))
        self.ticks_done = k + 1
        if self.progress is not None and (now - self._last_progress >= 0.5 or k == self.K):
            self._last_progress = now
            self.progress(k, self.K, self.rate())
        if k == self.K:
            self._finish()
            return
        try:
            for b, u in zip(self._robots, us):
                b.step(u, t, self.dt)  # (two floats: the codec checks a command's length)
            self._begin_tick(k + 1)
        except PlantError as exc:
            self.abort(f"{exc} (the run stops at tick {k}; the trace up to it is kept)")

    def _stand_in(self, r: str, k: int) -> Command:
        """The command a robot gets while its controller is down: zero, or its last one (hold)."""
        policy = next(o.policy for o in self._outages if o.robot == r and o.covers(k))
        last = self._last_u.get(r)
        if policy == "hold" and last is not None:
            return Command(r, k, last)
        return Command(r, k, (0.0, 0.0))

    def _link_rows(self, k: int, states: Mapping[str, tuple[float, ...]]) -> list[tuple[str, str, int, int]]:
        """What the network does to each message sent at tick k: (receiver, stream, k, arrival or -1)."""
        rng = self.scenario.network.range_m
        rows = []
        for receiver, name, sender, link in self._links:
            a = link.arrival(k)
            if a is not None and sender in states and not in_range(rng, states[sender], states[receiver]):
                a = None
            rows.append((receiver, name, k, -1 if a is None else a))
        return rows

    def rate(self) -> float:
        if self.t_start is None or self.ticks_done == 0:
            return 0.0
        return self.ticks_done / max(self._clock() - self.t_start, 1e-9)

    def _finish(self) -> None:
        self.t_end = self._clock()
        self.status = "ok"
        self.writer.end(self.k, "ok")
        self.phase = "ending"
        self._set_deadline(self._clock() + BYE_TIMEOUT_S)
        self._pub_control.put(self.send(Control(self.k, "end")))
        if self._all_final():
            self._done()

    def _done(self) -> None:
        self.phase = "done"
        self._deadline = None
        self.finished = True

    def abort(self, reason: str) -> None:
        """Stop the run: record why, tell everyone, finish with an error."""
        if self.phase in ("done",):
            return
        self.t_end = self._clock()
        self.status = "aborted"
        self.writer.end(max(self.k, 0), "aborted", reason)
        if self.transport is not None:
            self._pub_control.put(self.send(Control(max(self.k, 0), "abort", reason)))
        self.phase = "done"
        self._deadline = None
        self.fail(reason)

    # --- deadlines -------------------------------------------------------------------
    def next_deadline(self) -> float | None:
        return self._deadline

    def _set_deadline(self, t: float) -> None:
        """Move the next deadline; wake the serving loop if it is now earlier (the loop sleeps
        until the deadline it last read)."""
        old = self._deadline
        self._deadline = t
        if old is None or t < old:
            self.wake()

    def on_deadline(self, now_s: float) -> None:
        if self._deadline is None or now_s < self._deadline:
            return
        if self.phase == "waiting":
            def name(r: str, i: str) -> str:
                return f"robot {i}" if r == "agent" else r

            absent = sorted(self.expected - self.alive)
            waiting = sorted((self.expected & self.alive) - self.ready)
            parts = []
            if absent:
                parts.append("never appeared: " + ", ".join(name(r, i) for r, i in absent))
            if waiting:
                parts.append("present but waiting for their peers: " + ", ".join(name(r, i) for r, i in waiting))
            self.abort(f"start timeout after {self.scenario.run.start_timeout_s:g} s: " + "; ".join(parts))
        elif self.phase == "rejoining":
            parts = []
            for r in self._rejoin:
                if ("agent", r) not in self.ready:
                    parts.append(f"robot {r}'s restarted controller never became ready (was its process restarted?)")
                else:
                    unaware = sorted(p for p in self._publishers_to[r] if (p, r) not in self.sees)
                    parts.append(f"robot {r} is back but not yet known to {', '.join(unaware)}")
            self.abort(f"tick {self.k}: restart timeout after {self.scenario.run.start_timeout_s:g} s: " + "; ".join(parts))
        elif self.phase == "running" and self.free:
            self._close_free()
        elif self.phase == "running":
            late = [r for r in self.ids if r not in self._cmds and not self.down(r, self.k)]
            parts = [f"robot {r} ({'late' if ('agent', r) in self.alive else 'gone'})" for r in late]
            if self.has_reference and self._ref is None:
                parts.append("reference (" + ("late" if ("reference", "reference") in self.alive else "gone") + ")")
            self.abort(f"tick {self.k} missed its deadline of {self.scenario.run.tick_timeout_s:g} s: no command from {', '.join(parts)}")
        elif self.phase == "ending":
            self._done()

    # --- what the manifest says --------------------------------------------------------
    def timings(self) -> dict[str, Any]:
        wall = (self.t_end or self._clock()) - (self.t_start or self.t_created)
        return {
            "ticks": self.ticks_done,
            "wall_s": wall,
            "start_wait_s": (self.t_start or self._clock()) - self.t_created,
            "ticks_per_s": self.ticks_done / wall if wall > 0 else 0.0,
            "barrier_ms": summary([b * 1e3 for b in self.barrier_s], (50, 90, 99)),
        }
