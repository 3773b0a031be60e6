"""Network effects in simulation time (cosim.md §4).

A directed link decides, for each message by its sending tick s, the tick at which the
receiver may use it (``arrival(s) >= s``) or that it is lost (None). The decision is a pure
function of the scenario seed, the link and s, so every layout computes the same effects
and real network timing never changes a result. The transport itself stays reliable; the
receiver waits for the messages it must hold and uses the newest one that has arrived.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol, TypeVar

T = TypeVar("T")


class Link(Protocol):
    def arrival(self, sent_tick: int) -> int | None:
        """The tick from which the message sent at ``sent_tick`` is usable, or None if lost."""
        ...


class PerfectLink:
    """No delay, no loss."""

    def arrival(self, sent_tick: int) -> int | None:
        return sent_tick


PERFECT = PerfectLink()


def newest_arrived(buffer: dict[int, T], link: Link, tick: int) -> tuple[int, T] | None:
    """Hold-last: the newest buffered message usable at ``tick``; prunes older ones.

    ``buffer`` maps sending tick -> message.
    """
    if not buffer:
        return None
    if link is PERFECT and tick in buffer:
        if len(buffer) > 1:
            for s in [s for s in buffer if s < tick]:
                del buffer[s]
        return tick, buffer[tick]
    best: int | None = None
    for s in sorted(buffer, reverse=True):
        if s > tick:
            continue
        a = link.arrival(s)
        if a is not None and a <= tick:
            best = s
            break
    if best is None:
        return None
    for s in [s for s in buffer if s < best]:
        del buffer[s]
    return best, buffer[best]


def links_for(receiver: str, senders: Mapping[str, str]) -> dict[str, Link]:
    """The link model of each (sender -> receiver) stream; perfect for now."""
    return {name: PERFECT for name in senders}
