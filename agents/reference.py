"""The virtual leader (ch. 3-5): a unicycle driven by velocity profiles, and its node.

Its front point r0 = (x0, y0) follows (2.2) with d = reference.d_m; the profiles are
evaluated inside the RK4 stages (the reference is exact, not held).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from bus.messages import Clock, Control, Reference
from bus.node import NodeBase
from bus.transport import Transport
from primitives.integrate import rk4_unicycle
from scenarios.schema import ReferenceSpec, Scenario


class ReferenceGenerator:
    """The reference state at each tick, integrated forward on demand.

    States are computed ``CHUNK`` ticks at a time, ahead of the ticks asked for (the same
    numbers one step at a time would give).
    """

    CHUNK = 64

    def __init__(self, spec: ReferenceSpec, dt_s: float, substeps: int) -> None:
        self.spec = spec
        self.dt_s = dt_s
        self.substeps = substeps
        self._k = 0  # the tick of _pose
        x0, y0, th0 = (float(x) for x in spec.initial)
        self._pose: tuple[float, float, float] = (x0, y0, th0)
        self._base = 0  # the tick of _ahead[0]
        self._ahead: list[tuple[float, float, float, float, float, float, float]] = []

    def state(self, k: int) -> tuple[float, float, float, float, float, float, float]:
        """(x0, y0, theta0, v0, w0, dv0, dw0) at tick k (never before a tick asked for earlier)."""
        i = k - self._base
        if 0 <= i < len(self._ahead):
            return self._ahead[i]
        if k < self._base:
            raise ValueError(f"reference asked for tick {k} after tick {self._base}")
        self._fill(k)
        return self._ahead[0]

    def _fill(self, k: int) -> None:
        """Integrate up to tick k and keep ticks k .. k + CHUNK - 1."""
        d = self.spec.d_m
        dt = self.dt_s
        v, w = self.spec.v, self.spec.w
        ahead = []
        while self._k < k + self.CHUNK:
            x, y, th = self._pose
            if self._k >= k:
                t = self._k * dt
                ahead.append((x, y, th, v.value(t), w.value(t), v.derivative(t), w.derivative(t)))
            self._pose = rk4_unicycle(self._pose, d, self._k * dt, dt, self.substeps, v, w)
            self._k += 1
        self._base = k
        self._ahead = ahead


def reference_plan(scenario: Scenario) -> ReferenceGenerator | None:
    """The reference's motion for the agents of one process to share (None: no reference)."""
    if scenario.reference is None:
        return None
    return ReferenceGenerator(scenario.reference, scenario.time.dt_s, scenario.time.substeps)


class ReferenceNode(NodeBase):
    """Publishes the reference at every tick the plant starts (on ``clock``)."""

    def __init__(
        self,
        scenario: Scenario,
        run_id: str,
        prefix: str,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(run_id, prefix, "reference", "reference")
        if scenario.reference is None:
            raise ValueError("this scenario has no [reference]")
        self.scenario = scenario
        self.generator = ReferenceGenerator(
            scenario.reference, scenario.time.dt_s, scenario.time.substeps
        )
        self.pinned = scenario.graph.pinned
        if scenario.outages():  # a pinned robot may restart: say when its new process is known
            self.targets = frozenset(self.pinned)
        self._clock = clock
        self._start_deadline = clock() + scenario.run.start_timeout_s
        self._ready_sent = False
        self._started = False

    def start(self, transport: Transport) -> None:
        self.transport = transport
        keys = self.keys
        self.subscribe(keys.clock, Clock.KIND, "plant", self._on_clock)
        self.subscribe(keys.control, Control.KIND, "plant", self._on_control)
        self._pub_state = transport.publisher(keys.reference_state)
        self.open_info()
        self.declare_alive()
        self.watch_tokens()

    def watched_tokens(self) -> list[str]:
        """The plant's and the pinned robots' presence."""
        keys = self.keys
        return [keys.alive("plant", "plant"), *(keys.alive("agent", r) for r in self.pinned)]

    def on_token(self, kind: str, role: str, ident: str, present: bool) -> None:
        if not present and kind == "alive" and role == "plant":
            self.lose_plant()
            return
        if self._ready_sent or not present:
            return
        needed = {("plant", "plant")} | {("agent", r) for r in self.pinned}
        if needed <= self.alive:
            self._ready_sent = True
            self.send_info(final=False)
            self.declare_ready()

    def _on_clock(self, msg: Clock) -> None:
        self._started = True
        s = self.generator.state(msg.tick)
        self._pub_state.put(self.send(Reference(msg.tick, s)))

    def _on_control(self, msg: Control) -> None:
        if msg.event == "end":
            self.send_info(final=True)
            self.finished = True
        elif msg.event == "abort":
            self.send_info(final=True)  # its counters, for the manifest
            self.fail(f"the plant aborted the run: {msg.reason}")

    def next_deadline(self) -> float | None:
        lost = self.plant_loss_due()
        if lost is not None:
            return lost
        return None if self._started else self.start_deadline(self._start_deadline)

    def on_deadline(self, now_s: float) -> None:
        lost = self.plant_loss_due()
        if lost is not None:
            if now_s >= lost:
                self.name_plant_loss("")
            return
        due = None if self._started else self.start_deadline(self._start_deadline)
        if due is not None and now_s >= due:
            self.fail(
                f"the run did not start within {self.scenario.run.start_timeout_s:g} s "
                "(no plant seen)"
            )
