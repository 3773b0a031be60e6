"""In-memory transport: every node of a run in one process, the real message path.

Payloads are the same bytes the zenoh transport carries; they queue and are delivered by
``InMemoryBus.pump``, what a delivery causes before what was queued already (depth first; a
sender's messages never overtake its earlier ones): a robot's measurement, the states it
shares and its neighbours' commands follow each other while their objects are still in the
cache, rather than in N-long sweeps that a large formation's objects do not survive. This is
the in-process layout and the fast test path.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from typing import Any

from bus.transport import PayloadHandler, TokenHandler, TransportBase, key_matches


@dataclass
class _Sub:
    key: str
    handler: PayloadHandler
    owner: InMemoryTransport


def _deliver(sender: InMemoryTransport, sub: _Sub, key: str, payload: bytes) -> None:
    if not sub.owner.closed:  # (it may have closed since the message was queued)
        sub.handler(key, payload)


def _notify(
    sender: InMemoryTransport,
    handler: TokenHandler,
    watcher: InMemoryTransport,
    key: str,
    alive: bool,
) -> None:
    if not watcher.closed:
        handler(key, alive)


class InMemoryBus:
    """The shared medium of a set of ``InMemoryTransport`` endpoints."""

    def __init__(self) -> None:
        self._queue: deque[partial[None]] = deque()  # each event's first argument: its sender
        # the delivery being handled (a number), and whether what it causes may go first: none
        # of its senders has an older event queued
        self._delivery = 0
        self._may_go_first = True
        self._subs: dict[str, list[_Sub]] = {}
        self._pattern_subs: list[_Sub] = []
        self._pattern_cache: dict[str, list[_Sub]] = {}
        self._tokens: dict[str, InMemoryTransport] = {}
        # who follows which tokens: by exact key, and the few that follow a pattern (the plant)
        self._watchers: dict[str, list[tuple[TokenHandler, InMemoryTransport]]] = {}
        self._pattern_watchers: list[tuple[str, TokenHandler, InMemoryTransport]] = []
        self.delivered = 0
        self.current: Callable[[], None] | None = None  # the event being delivered (a watchdog's)

    def endpoint(self, name: str) -> InMemoryTransport:
        return InMemoryTransport(self, name)

    # called by endpoints
    def _queue_event(self, event: partial[None]) -> None:
        sender: InMemoryTransport = event.args[0]
        if sender.queued and sender.queued_in != self._delivery:
            self._may_go_first = False  # (it has events queued from before this delivery)
        sender.queued += 1
        sender.queued_in = self._delivery
        self._queue.append(event)

    def _put(self, key: str, payload: bytes, sender: InMemoryTransport) -> None:
        for sub in self._subs.get(key, ()):
            if not sub.owner.closed:
                self._queue_event(partial(_deliver, sender, sub, key, payload))
        matching = self._pattern_cache.get(key)
        if matching is None:
            matching = self._pattern_cache[key] = [
                s for s in self._pattern_subs if key_matches(s.key, key)
            ]
        for sub in matching:
            if not sub.owner.closed:
                self._queue_event(partial(_deliver, sender, sub, key, payload))

    def _token(self, key: str, alive: bool, owner: InMemoryTransport) -> None:
        if alive:
            self._tokens[key] = owner
        else:
            self._tokens.pop(key, None)
        for handler, watcher in self._watchers.get(key, ()):
            if not watcher.closed:
                self._queue_event(partial(_notify, owner, handler, watcher, key, alive))
        for pattern, handler, watcher in self._pattern_watchers:
            if key_matches(pattern, key) and not watcher.closed:
                self._queue_event(partial(_notify, owner, handler, watcher, key, alive))

    def _watch(self, pattern: str, handler: TokenHandler, owner: InMemoryTransport) -> None:
        if "*" not in pattern:
            self._watchers.setdefault(pattern, []).append((handler, owner))
            if (holder := self._tokens.get(pattern)) is not None:
                self._queue_event(partial(_notify, holder, handler, owner, pattern, True))
            return
        self._pattern_watchers.append((pattern, handler, owner))
        for key, holder in list(self._tokens.items()):
            if key_matches(pattern, key):
                self._queue_event(partial(_notify, holder, handler, owner, key, True))

    def pump(self, max_events: int | None = None) -> int:
        """Deliver queued events, each one's consequences before the events queued earlier
        (each sender's messages stay in the order it sent them); return how many."""
        n = 0
        q = self._queue
        while q and (max_events is None or n < max_events):
            event = q.popleft()
            sender: InMemoryTransport = event.args[0]
            sender.queued -= 1
            before = len(q)
            self._delivery += 1
            self._may_go_first = True
            self.current = event
            event()
            if len(q) > before and before and self._may_go_first:
                q.rotate(len(q) - before)  # what it caused goes first
            n += 1
        self.current = None
        self.delivered += n
        return n

    @staticmethod
    def receiver(event: Callable[[], None] | None) -> str | None:
        """The name of the endpoint an event is delivered to (None if it is no delivery)."""
        args: tuple[Any, ...] = getattr(event, "args", ())
        if len(args) >= 2 and isinstance(args[1], _Sub):
            return args[1].owner.name
        if len(args) >= 3 and isinstance(args[2], InMemoryTransport):
            return args[2].name
        return None


@dataclass
class _MemPublisher:
    bus: InMemoryBus
    key: str
    owner: InMemoryTransport

    def put(self, payload: bytes) -> None:
        if not self.owner.closed:
            self.bus._put(self.key, payload, self.owner)


class InMemoryTransport(TransportBase):
    """One node's endpoint on an ``InMemoryBus`` (compared by identity)."""

    def __init__(self, bus: InMemoryBus, name: str) -> None:
        self.bus = bus
        self.name = name
        self.closed = False
        self.queued = 0  # its events on the bus's queue
        self.queued_in = -1  # the delivery that queued its last one
        self._subscriptions: list[str] = []
        self._publications: list[str] = []
        self._tokens: list[str] = []

    def __repr__(self) -> str:
        return f"InMemoryTransport({self.name!r}, closed={self.closed})"

    def publisher(self, key: str) -> _MemPublisher:
        self._publications.append(key)
        return _MemPublisher(self.bus, key, self)

    def subscribe(self, key: str, handler: PayloadHandler) -> None:
        self._subscriptions.append(key)
        sub = _Sub(key, handler, self)
        if "*" in key:
            self.bus._pattern_subs.append(sub)
            self.bus._pattern_cache.clear()
        else:
            self.bus._subs.setdefault(key, []).append(sub)

    def declare_token(self, key: str) -> None:
        self._tokens.append(key)
        self.bus._token(key, True, self)

    def undeclare_token(self, key: str) -> None:
        if key in self._tokens and not self.closed:
            self._tokens.remove(key)
            self.bus._token(key, False, self)

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None:
        self._subscriptions.append(key_expr)
        self.bus._watch(key_expr, handler, self)

    def poll(self, timeout_s: float) -> bool:
        return self.bus.pump() > 0

    def wake(self) -> None:
        pass  # poll never waits

    def locked(self) -> contextlib.nullcontext[None]:
        return contextlib.nullcontext()

    def close(self) -> None:
        if self.closed:
            return
        for key in self._tokens:
            self.bus._token(key, False, self)
        self.closed = True
