"""The barrier of a tick: the commands (and the reference state) tick k waits for, taking them
as they arrive, and who is late when its deadline passes.

In lockstep tick k closes once every robot whose controller is up has sent its command for k
(and the reference its state of k); the commands of robots whose controller is down are the
fault plan's stand-ins. Free-running, each robot's newest command is applied when the tick's
real time is up, with its age in ticks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection
from typing import Any, Literal

from bus.inbox import Inbox
from bus.messages import Command, Reference
from plant.faults import FaultPlan

Taken = Literal["taken", "forged", "unexpected"]
"""What became of a message: taken for its tick; a second one from another sender (or one
before its tick's measurement was sent); or one the tick does not take (late, stray)."""


class Barrier:
    """Tick k's commands and reference, and what agents report they still wait for."""

    def __init__(self, ids: tuple[str, ...], has_reference: bool) -> None:
        self.ids = ids
        self.has_reference = has_reference
        self.commands: Inbox[Command] = Inbox(ids)
        self.reference_in: Inbox[Reference] = Inbox(["reference"] if has_reference else [])
        self.awaited = len(ids)  # the commands tick k waits for (robots whose controller is up)
        self.commanded = 0  # of which are in
        # (agents' reports) robot -> (a tick, the inputs it still waited for half its deadline in)
        self.waiting: dict[str, tuple[int, list[str]]] = {}

    def begin(self, k: int, faults: FaultPlan) -> None:
        self.commanded = 0
        if faults.outages:
            self.awaited = sum(1 for r in self.ids if not faults.down(r, k))

    # --- lockstep ----------------------------------------------------------------------
    def command(self, msg: Command, k: int) -> Taken:
        if self.commands.add(msg.robot, msg.tick, msg, k, k):
            self.commanded += 1
            return "taken"
        if msg.tick > k or msg.tick <= self.commands.latest(msg.robot):
            return "forged"  # its controller commands each tick once, once measured for it
        return "unexpected"

    def reference(self, msg: Reference, k: int) -> bool:
        return self.reference_in.add("reference", msg.tick, msg, k, k)

    def complete(self, k: int) -> bool:
        return self.commanded >= self.awaited and (
            not self.has_reference or self.reference_in.holds("reference", k)
        )

    def take(self, k: int, faults: FaultPlan) -> tuple[list[Command], Any]:
        """Tick k's commands (a stand-in for each robot whose controller is down) and the
        reference's state."""
        got = self.commands.take_each(k)  # (in the order of ids)
        cmds = [c if c is not None else faults.stand_in(r, k) for r, c in zip(self.ids, got)]
        ref = self.reference_in.take("reference", k) if self.has_reference else None
        return cmds, None if ref is None else ref.state

    # --- free-running ------------------------------------------------------------------
    def keep_command(self, msg: Command, k: int) -> bool:
        return msg.tick <= k and self.commands.keep_newest(msg.robot, msg.tick, msg)

    def keep_reference(self, msg: Reference, k: int) -> None:
        if msg.tick <= k:
            self.reference_in.keep_newest("reference", msg.tick, msg)

    def take_newest(self, k: int) -> tuple[list[Command], Any]:
        """Each robot's newest command (zero before its first), with how many ticks old it is,
        and the reference's newest state."""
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
        return cmds, None if ref is None else ref[1].state

    # --- who is late -------------------------------------------------------------------
    def late(
        self,
        k: int,
        faults: FaultPlan,
        alive: Collection[tuple[str, str]],
        rejected: Callable[[str], str | None],
    ) -> str:
        """Who tick k waits for, and why: the robots that did not answer (their process is
        there and waits for nothing: they are the cause), those that wait for them (their
        reports say whom for), those whose process has gone or whose command was refused
        (``rejected``: why a robot's last command was, or None)."""
        late = [r for r in self.ids if not self.commands.holds(r, k) and not faults.down(r, k)]
        waits = {r: w[1] for r, w in self.waiting.items() if w[0] == k and r in late}
        quiet = [
            r for r in late if r not in waits and ("agent", r) in alive and rejected(r) is None
        ]
        parts = [no_answer(r) for r in quiet]
        for r in late:
            if r in waits or r in quiet:
                continue
            why = rejected(r)
            parts.append(
                f"robot {r} (its command arrived and was rejected: {why})"
                if why is not None
                else f"robot {r} ({'late' if ('agent', r) in alive else 'gone'})"
            )
        for r in late:
            if r in waits:
                parts.append(f"robot {r} waited for {', '.join(waits[r]) or 'nothing it names'}")
        if self.has_reference and not self.reference_in.holds("reference", k):
            there = ("reference", "reference") in alive
            parts.append(f"reference ({'late' if there else 'gone'})")
        return "; ".join(parts) if parts else "nothing it can name"


def no_answer(r: str) -> str:
    return (
        f"robot {r} did not answer (its process is there and had every input of the tick: "
        "its law is slow or stuck, or its process stopped)"
    )
