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
from typing import Any

from bus.transport import PayloadHandler, TokenHandler, TransportBase, key_matches


class _Sub:
    """Who gets what comes on ``key`` (a key expression): a subscription, or a watch of
    tokens (``handler(key, alive)``); ``closed`` once its endpoint is (it is then in no
    route, and what was queued for it before is not delivered)."""

    def __init__(
        self, key: str, handler: Callable[[str, Any], None], owner: InMemoryTransport
    ) -> None:
        self.key = key
        self.handler = handler
        self.owner = owner
        self.closed = False


# an event on the queue: (sender, to whom, key, payload or a token's being alive)
_Event = tuple["InMemoryTransport", _Sub, str, Any]


class InMemoryBus:
    """The shared medium of a set of ``InMemoryTransport`` endpoints."""

    def __init__(self) -> None:
        self._queue: deque[_Event] = deque()
        # the delivery being handled (a number), and whether what it causes may go first: none
        # of its senders has an older event queued
        self._delivery = 0
        self._may_go_first = True
        self._subs: dict[str, list[_Sub]] = {}
        self._pattern_subs: list[_Sub] = []
        self.version = 0  # changes with every subscription (publishers' routes are kept till then)
        self._tokens: dict[str, InMemoryTransport] = {}
        # who follows which tokens: by exact key, and the few that follow a pattern (the plant)
        self._watchers: dict[str, list[_Sub]] = {}
        self._pattern_watchers: list[_Sub] = []
        self.delivered = 0
        self.current: _Event | None = None  # the event being delivered (a watchdog's)

    def endpoint(self, name: str) -> InMemoryTransport:
        return InMemoryTransport(self, name)

    # called by endpoints
    def _queue_event(self, sender: InMemoryTransport, to: _Sub, key: str, data: Any) -> None:
        if sender.queued and sender.queued_in != self._delivery:
            self._may_go_first = False  # (it has events queued from before this delivery)
        sender.queued += 1
        sender.queued_in = self._delivery
        self._queue.append((sender, to, key, data))

    def _subscribe(self, sub: _Sub) -> None:
        if "*" in sub.key:
            self._pattern_subs.append(sub)
        else:
            self._subs.setdefault(sub.key, []).append(sub)
        self.version += 1

    def _unsubscribe(self, sub: _Sub) -> None:
        """``sub``'s endpoint closed: the subscription or watch leaves the routes and the
        watchers (publishers find their routes anew)."""
        sub.closed = True
        for subs in (
            self._subs.get(sub.key, []),
            self._pattern_subs,
            self._watchers.get(sub.key, []),
            self._pattern_watchers,
        ):
            if sub in subs:
                subs.remove(sub)
        self.version += 1

    def route(self, key: str) -> tuple[_Sub, ...]:
        """The subscriptions that get what is put on ``key``: exact ones, then patterns (a
        tuple: its items are in the object, one cache line fewer a message than a list's)."""
        exact = self._subs.get(key, [])
        return (*exact, *(s for s in self._pattern_subs if key_matches(s.key, key)))

    def _token(self, key: str, alive: bool, owner: InMemoryTransport) -> None:
        if alive:
            self._tokens[key] = owner
        else:
            self._tokens.pop(key, None)
        for watch in self._watchers.get(key, ()):
            if not watch.closed:
                self._queue_event(owner, watch, key, alive)
        for watch in self._pattern_watchers:
            if key_matches(watch.key, key) and not watch.closed:
                self._queue_event(owner, watch, key, alive)

    def _watch(self, watch: _Sub) -> None:
        pattern = watch.key
        if "*" not in pattern:
            self._watchers.setdefault(pattern, []).append(watch)
            if (holder := self._tokens.get(pattern)) is not None:
                self._queue_event(holder, watch, pattern, True)
            return
        self._pattern_watchers.append(watch)
        for key, holder in list(self._tokens.items()):
            if key_matches(pattern, key):
                self._queue_event(holder, watch, key, True)

    def pump(self, max_events: int | None = None) -> int:
        """Deliver queued events, each one's consequences before the events queued earlier
        (each sender's messages stay in the order it sent them); return how many."""
        n = 0
        q = self._queue
        while q and (max_events is None or n < max_events):
            event = q.popleft()
            sender, to, key, data = event
            sender.queued -= 1
            before = len(q)
            self._delivery += 1
            self._may_go_first = True
            self.current = event
            if not to.closed:  # (it may have closed since the event was queued)
                to.handler(key, data)
            if len(q) > before and before and self._may_go_first:
                q.rotate(len(q) - before)  # what it caused goes first
            n += 1
        self.current = None
        self.delivered += n
        return n

    @staticmethod
    def receiver(event: _Event | None) -> str | None:
        """The name of the endpoint an event is delivered to (None if there is none)."""
        return None if event is None else event[1].owner.name


class _MemPublisher:
    def __init__(self, bus: InMemoryBus, key: str, owner: InMemoryTransport) -> None:
        self.bus = bus
        self.key = key
        self.owner = owner
        self._route: tuple[_Sub, ...] = ()
        self._version = -1  # the bus's version its route was found at

    def put(self, payload: bytes) -> None:
        owner, bus = self.owner, self.bus
        if owner.closed:
            return
        if self._version != bus.version:
            self._route, self._version = bus.route(self.key), bus.version
        for sub in self._route:  # (open subscriptions only)
            bus._queue_event(owner, sub, self.key, payload)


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
        self._subs: list[_Sub] = []  # its subscriptions and watches

    def __repr__(self) -> str:
        return f"InMemoryTransport({self.name!r}, closed={self.closed})"

    def publisher(self, key: str) -> _MemPublisher:
        self._publications.append(key)
        return _MemPublisher(self.bus, key, self)

    def subscribe(self, key: str, handler: PayloadHandler) -> None:
        self._subscriptions.append(key)
        sub = _Sub(key, handler, self)
        self._subs.append(sub)
        self.bus._subscribe(sub)

    def declare_token(self, key: str) -> None:
        self._tokens.append(key)
        self.bus._token(key, True, self)

    def undeclare_token(self, key: str) -> None:
        if key in self._tokens and not self.closed:
            self._tokens.remove(key)
            self.bus._token(key, False, self)

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None:
        self._subscriptions.append(key_expr)
        watch = _Sub(key_expr, handler, self)
        self._subs.append(watch)
        self.bus._watch(watch)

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
        for sub in self._subs:
            self.bus._unsubscribe(sub)
