"""The plant's side of a run's processes: who takes part, what they report, messages no
participant sent, deadlines, and how the run ends (done, or aborted with the reason).

``plant.node.PlantNode`` builds the ticks on it; this holds what does not depend on them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Final, Literal

from bus.codec import decode
from bus.messages import Control, Info
from bus.node import GONE_GRACE_S, NodeBase
from bus.transport import Publisher
from plant.barrier import Barrier
from plant.faults import FaultPlan
from plant.participants import Alarm, Waiting, all_final, read_report, went_away, who
from plant.timing import RunTimes
from plant.trace import TraceWriter
from primitives.errors import DecodeError, OutputError
from scenarios.schema import Scenario

BYE_TIMEOUT_S: Final = 3.0

# where the plant is in a run, and how the run stands (the manifest's and the end record's status)
Phase = Literal["waiting", "running", "rejoining", "ending", "done"]
RunStatus = Literal["running", "ok", "aborted", "interrupted"]


class PlantSession(NodeBase):
    """The participants, their reports, the deadline and the end of a run."""

    def __init__(
        self,
        scenario: Scenario,
        run_id: str,
        prefix: str,
        writer: TraceWriter,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(run_id, prefix, "plant", "plant")
        self.scenario = scenario
        self.ids = scenario.ids
        self.writer = writer
        self._clock = clock
        self.has_reference = scenario.reference is not None
        self.expected: set[tuple[str, str]] = {("agent", r) for r in self.ids}
        if self.has_reference:
            self.expected.add(("reference", "reference"))
        self._unready = set(self.expected)  # who the start barrier still waits for
        self.k = -1
        self.phase: Phase = "waiting"
        self.status: RunStatus = "running"
        self.free = scenario.run.free_running
        self.barrier = Barrier(self.ids, self.has_reference)
        self.infos: dict[str, dict[str, Any]] = {}
        self._deadline: float | None = clock() + scenario.run.start_timeout_s
        self.times = RunTimes(clock(), scenario.run.pace)
        self.faults = FaultPlan(scenario)
        self._pub_control: Publisher | None = None
        self._sent_controls: set[tuple[int, str, str]] = set()  # to tell them from forged ones
        self._command_keys: dict[str, str] = {}  # command key -> robot
        self._gone: list[str] = []  # who went away, not yet named (GONE_GRACE_S)
        self._gone_at: float | None = None

    # --- what participants say -------------------------------------------------------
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
        said = read_report(report)
        if isinstance(said, Waiting) and role == "agent":
            self.barrier.waiting[ident] = (said.tick, said.sources)
        elif isinstance(said, Alarm) and self.phase not in ("ending", "done"):
            try:
                if said.kind == "forged":
                    self._forged(said.key, f"{who(role, ident)} saw it: {said.text}")
                else:
                    self._cannot_go_on(said.text, "the ticks before it")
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
        return all_final(
            self.expected,
            self.infos,
            self.alive,
            self.status == "aborted",
            lambda r: self.faults.down(r, self.k),
        )

    def _cannot_write(self, exc: OutputError) -> None:
        self._cannot_go_on(str(exc), "what was written")

    def _cannot_go_on(self, why: str, kept: str) -> None:
        self.abort(f"{why} (the run stops at tick {max(self.k, 0)}; the trace keeps {kept})")

    # --- messages no participant sent -------------------------------------------------
    def _control(self, k: int, event: str, reason: str = "") -> None:
        self._sent_controls.add((k, event, reason))
        if self._pub_control is not None:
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
        none_left = not any(x in self.alive for x in self.expected)
        self.abort(went_away(gone, self.k, none_left, self.via_router))

    def _set_deadline(self, t: float) -> None:
        """Move the next deadline; wake the serving loop if it is now earlier (the loop sleeps
        until the deadline it last read)."""
        old = self._deadline
        self._deadline = t
        if old is None or t < old:
            self.wake()
