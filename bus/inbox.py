"""What a node has received of each source it listens to, and what the link model lets it use.

A source is a stream of messages from one sender (a neighbour's shared state, the reference, a
robot's commands), each tagged with its sending tick. The inbox keeps them by sending tick, with
the source's link (``bus.links``):

- in lockstep a node waits until every source it expects has a message of the current tick k
  (``latest(source) >= k``), then takes from each the newest message usable at k (``newest``):
  hold-last, or, with ``exact`` (the ``drop`` policy), only one sent at k and arrived by then;
- free-running, a source keeps its newest message only (``keep_newest``), whatever its age.

The agent holds its neighbours' states and the reference in inboxes; the plant its robots'
commands and the reference.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Generic, TypeVar

from bus.links import PERFECT, Link

T = TypeVar("T")


def newest_usable(
    buffer: dict[int, T], link: Link, tick: int, exact: bool = False
) -> tuple[int, T] | None:
    """The newest message of ``buffer`` (sending tick -> message) usable at ``tick``, pruning
    the older ones. With ``exact`` only a message sent at ``tick`` and arrived by then counts."""
    if not buffer:
        return None
    if link is PERFECT:
        m = buffer.get(tick)
        if m is not None:
            if len(buffer) > 1:
                _drop_before(buffer, tick)
            return tick, m
    if exact:
        m = buffer.get(tick)
        _drop_before(buffer, tick)
        a = link.arrival(tick) if m is not None else None
        return (tick, m) if m is not None and a is not None and a <= tick else None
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
    _drop_before(buffer, best)
    return best, buffer[best]


def _drop_before(buffer: dict[int, T], tick: int) -> None:
    """Drop the messages sent before ``tick``."""
    if len(buffer) == 2 and tick in buffer and tick - 1 in buffer:  # lockstep: the tick before's
        del buffer[tick - 1]
        return
    for s in [s for s in buffer if s < tick]:
        del buffer[s]


class Source(Generic[T]):
    """One source's link and its messages by sending tick: the newest one (sent at ``latest``)
    in the source itself, older ones in a dictionary. In lockstep over a perfect link a source
    holds one message at a time, taken in the tick it was sent, so that keeping and taking it
    reads no dictionary (a caller that takes from a source every tick holds it:
    ``Inbox.source``)."""

    def __init__(self, link: Link) -> None:
        self.link = link
        self.latest = -1  # the sending tick of the newest message kept (-1 before the first)
        self.newest: T | None = None  # that message, while it is in the source itself
        self.older: dict[int, T] = {}

    def keep(self, tick: int, msg: T) -> None:
        """Keep ``msg``, sent at ``tick`` (newer than ``latest``)."""
        if self.newest is not None:
            self.older[self.latest] = self.newest
        self.newest = msg
        self.latest = tick

    def holds(self, tick: int) -> bool:
        """Is a message sent at ``tick`` kept?"""
        return (self.newest is not None and tick == self.latest) or tick in self.older

    def buffer(self) -> dict[int, T]:
        """Every message kept, by sending tick, as one dictionary (which the source then holds
        them all in, until the next is kept)."""
        if self.newest is not None:
            self.older[self.latest] = self.newest
            self.newest = None
        return self.older

    def keep_only(self, tick: int, msg: T) -> None:
        """Keep ``msg``, sent at ``tick``, as the only message (free-running)."""
        self.older.clear()
        self.newest = msg
        self.latest = tick

    def kept(self) -> tuple[int, T] | None:
        """The newest message kept, with its sending tick, if any (free-running: the only one)."""
        if self.newest is not None:
            return self.latest, self.newest
        for s, m in self.older.items():
            return s, m
        return None

    def forget_before(self, tick: int) -> None:
        """Drop the messages sent before ``tick``."""
        self.older = {s: m for s, m in self.buffer().items() if s >= tick}

    def take(self, tick: int) -> T | None:
        """The message sent at ``tick``, taken out with any older one (``Inbox.take``)."""
        msg = self.newest
        if msg is not None and self.latest <= tick:
            self.newest = None
            if self.older:
                self.older.clear()  # (all older than the newest)
            return msg if self.latest == tick else None
        older = self.older
        if not older:
            return None
        msg = older.pop(tick, None)
        _drop_before(older, tick)
        return msg


class Inbox(Generic[T]):
    """The messages of a fixed set of sources, by sending tick, and each source's link."""

    def __init__(self, sources: Iterable[str], links: Mapping[str, Link] | None = None) -> None:
        self.sources = tuple(sources)
        self._sources: dict[str, Source[T]] = {
            s: Source((links or {}).get(s, PERFECT)) for s in self.sources
        }

    def source(self, name: str) -> Source[T]:
        """The source ``name`` itself (found once by its name)."""
        return self._sources[name]

    def latest(self, source: str) -> int:
        """The sending tick of the newest message kept from ``source`` (-1 before the first)."""
        return self._sources[source].latest

    def holds(self, source: str, tick: int) -> bool:
        """Is a message of ``source`` sent at ``tick`` kept?"""
        return self._sources[source].holds(tick)

    def add(self, source: str, tick: int, msg: T, first: int, last: int) -> bool:
        """Keep ``msg``, sent at ``tick``, if it is newer than the source's latest and within
        ``first <= tick <= last``; False (kept not) otherwise: the caller counts it unexpected."""
        src = self._sources[source]
        if tick <= src.latest or tick < first or tick > last:
            return False
        src.keep(tick, msg)
        return True

    def newest(self, source: str, tick: int, exact: bool = False) -> tuple[int, T] | None:
        """The newest message of ``source`` usable at ``tick`` (``newest_usable``)."""
        src = self._sources[source]
        return newest_usable(src.buffer(), src.link, tick, exact)

    def take(self, source: str, tick: int) -> T | None:
        """The message of ``source`` sent at ``tick`` (no network effects on this source), taken
        out of the inbox with any older one; None if there is none."""
        return self._sources[source].take(tick)

    def take_each(self, tick: int) -> list[T | None]:
        """``take`` of every source, in the order of ``sources`` (none looked up by name)."""
        return [src.take(tick) for src in self._sources.values()]

    def discard(self, source: str, unusable: Callable[[int, T], bool]) -> None:
        """Drop the messages of ``source`` for which ``unusable(sent tick, message)``."""
        buffer = self._sources[source].buffer()
        for s in [s for s, m in buffer.items() if unusable(s, m)]:
            del buffer[s]

    def forget_before(self, tick: int) -> None:
        """Drop every message sent before ``tick`` (a restarted node starts there)."""
        for src in self._sources.values():
            src.forget_before(tick)

    def keep_newest(self, source: str, tick: int, msg: T) -> bool:
        """Free-running: keep ``msg`` as the source's only message if it is newer; False if not."""
        src = self._sources[source]
        if tick <= src.latest:
            return False
        src.keep_only(tick, msg)
        return True

    def kept(self, source: str) -> tuple[int, T] | None:
        """Free-running: the message kept of ``source``, with its sending tick, if any."""
        return self._sources[source].kept()
