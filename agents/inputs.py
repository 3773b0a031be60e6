"""What tick k of a robot's law takes: its neighbours' shared states, the reference (if the
robot is pinned) and its own measurement (through the network, where the scenario says so),
each as the link model lets it arrive (``bus.inbox``, ``bus.links``).

In lockstep the agent counts the inputs of tick k as they come and acts once all are in; a
neighbour whose controller is down (a planned outage) is not waited for. Free-running it acts
at once on the newest of each, whatever their age.
"""

from __future__ import annotations

from typing import Final

from agents.contract import NeighbourState, ReferenceState, RobotState
from agents.running_law import reference_state, robot_state
from bus.inbox import Inbox, Source, newest_usable
from bus.links import PERFECT, Link, in_range
from bus.messages import Measurement, Reference
from scenarios.schema import Scenario, is_down

OWN_HISTORY_TICKS: Final = 10_000  # own measurements kept (own-via-network, range)


class Inputs:
    """One robot's inboxes, its link model's options and its planned neighbour outages."""

    def __init__(self, scenario: Scenario, robot_id: str, links: dict[str, Link]) -> None:
        net = scenario.network
        self.neighbours = scenario.neighbours[robot_id]
        self.pinned = scenario.is_pinned(robot_id)
        self.shared_in: Inbox[NeighbourState] = Inbox(self.neighbours, links)
        self.reference_in: Inbox[Reference] = Inbox(["reference"] if self.pinned else [], links)
        self._own_link = links.get("measurement", PERFECT)
        self._exact = net.missing == "drop"
        self._range = net.range_m
        self._own_via_network = net.own_via_network
        self._own: dict[int, Measurement] = {}  # own measurements, for own-via-network and range
        # planned controller outages: a neighbour that is down is not waited for (its last
        # shared state is held, or its term dropped, as for a lost message)
        self._outages = [o for o in scenario.outages() if o.robot in self.neighbours]
        self._all = 1 + int(self.pinned) + len(self.neighbours)  # inputs of a tick, none down
        # neighbours whose state of tick k is never needed after tick k: every one arrives (a
        # perfect link, no outage, no range) and is taken out at once, so a tick's states go
        # while they are still in the cache rather than a tick later, when a large formation's
        # have left it. Each neighbour with its source if it is one (held: none is looked up
        # by name at each tick)
        self._sources: tuple[tuple[str, Source[NeighbourState] | None], ...] = tuple(
            (
                j,
                self.shared_in.source(j)
                if links.get(j, PERFECT) is PERFECT
                and self._range is None
                and not any(o.robot == j for o in self._outages)
                else None,
            )
            for j in self.neighbours
        )

    def measured(self, msg: Measurement) -> None:
        """The robot's own measurement of its tick, kept where the law may see it late or the
        range of its neighbours depends on it."""
        if self._own_via_network or self._range is not None:
            tick = msg.tick
            self._own[tick] = msg
            for s in [s for s in self._own if s < tick - OWN_HISTORY_TICKS]:
                del self._own[s]

    def expected(self, k: int) -> int:
        """How many inputs tick k waits for: the measurement, the reference if pinned, and the
        neighbours whose controller is up."""
        n = self._all
        if self._outages:
            n -= sum(1 for j in self.neighbours if is_down(self._outages, j, k))
        return n

    def early(self, k: int) -> int:
        """The inputs of tick ``k`` in before it began (a neighbour a tick ahead)."""
        n = sum(1 for j in self.neighbours if self.shared_in.holds(j, k))
        if self.pinned and self.reference_in.holds("reference", k):
            n += 1
        return n

    def missing(self, k: int) -> list[str]:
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

    def forget_before(self, k: int) -> None:
        self.shared_in.forget_before(k)
        self.reference_in.forget_before(k)

    def of_tick(
        self, k: int, measured: RobotState
    ) -> tuple[RobotState, dict[str, NeighbourState], ReferenceState | None]:
        """Lockstep: what the law observes at tick k (own state, neighbours, reference)."""
        neighbours: dict[str, NeighbourState] = {}
        for j, taken in self._sources:
            if taken is not None:
                nb = taken.take(k)
                if nb is not None:
                    neighbours[j] = nb
                continue
            if self._range is not None:  # out of range at the sending tick: never delivered
                self.shared_in.discard(j, self._out_of_range)
            got = self.shared_in.newest(j, k, self._exact)
            if got is not None:
                neighbours[j] = got[1]
        reference = None
        if self.pinned:
            got_r = self.reference_in.newest("reference", k, self._exact)
            if got_r is not None:
                reference = reference_state(got_r[1], got_r[0])
        own = measured
        if self._own_via_network:
            got_o = newest_usable(self._own, self._own_link, k, self._exact)
            # before the first one arrives, the robot knows where it started (constant history)
            first = min(self._own.items())[1]
            own = robot_state((got_o[1] if got_o is not None else first).state)
        return own, neighbours, reference

    def newest(
        self, k: int
    ) -> tuple[dict[str, NeighbourState], ReferenceState | None, dict[str, float]]:
        """Free-running: the newest neighbour states and reference in, and their ages in ticks."""
        neighbours = {}
        for j in self.neighbours:
            got = self.shared_in.kept(j)
            if got is not None:
                neighbours[j] = got[1]
        ages = {f"age_{j}": float(k - nb.stamp_tick) for j, nb in neighbours.items()}
        reference = None
        got_r = self.reference_in.kept("reference") if self.pinned else None
        if got_r is not None:
            reference = reference_state(got_r[1], got_r[0])
            ages["age_reference"] = float(k - got_r[0])
        return neighbours, reference, ages

    def _out_of_range(self, s: int, nb: NeighbourState) -> bool:
        own = self._own.get(s)
        return own is not None and not in_range(
            self._range, own.state, (nb.state.x_m, nb.state.y_m)
        )
