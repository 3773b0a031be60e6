"""What the network did to every message of a tick, as the plant records it in the trace.

Each receiver's links are the ones its own inbox applies (``bus.links``: the same pure function
of seed, link and sending tick), so the record is what the agents used. Range (``range_m``) is
judged on the robots' true positions at the sending tick.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from bus.links import Link, in_range, input_streams, links_for
from scenarios.schema import Scenario


class NetworkRecord:
    """The links into every agent, and the rows of a tick: (receiver, stream, sent tick,
    usable-from tick or -1 if lost)."""

    def __init__(self, scenario: Scenario) -> None:
        net = scenario.network
        self.range_m = net.range_m
        self.links: list[tuple[str, str, str, Link]] = []  # (receiver, stream, sender, link)
        for r in scenario.ids:
            streams = input_streams(scenario.neighbours[r], scenario.is_pinned(r), net)
            senders = dict(streams)
            for name, link in links_for(
                r, streams, scenario.seed, net, scenario.link_cuts()
            ).items():
                self.links.append((r, name, senders[name], link))

    def rows(
        self, k: int, positions: Mapping[str, Sequence[float]]
    ) -> list[tuple[str, str, int, int]]:
        """What the network does to each message sent at tick k (``positions``: every robot's)."""
        out = []
        for receiver, name, sender, link in self.links:
            a = link.arrival(k)
            if (
                a is not None
                and sender in positions
                and not in_range(self.range_m, positions[sender], positions[receiver])
            ):
                a = None
            out.append((receiver, name, k, -1 if a is None else a))
        return out
