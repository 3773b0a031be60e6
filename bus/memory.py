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

from bus.receiver import Receiver
from bus.transport import PayloadHandler, TokenHandler, TransportBase, key_matches


class _Keyed(Receiver):
    """A receiver of a pattern, for what comes on one key that matches it."""

    def __init__(self, target: Receiver, key: str) -> None:
        super().__init__()
        self.target = target
        self.key = key
        self.endpoint = target.endpoint

    def deliver(self, data: Any) -> None:
        if not self.target.closed:
            self.target(self.key, data)


class _Sub(Receiver):
    """A plain handler (a function, a watch of tokens) as a receiver."""

    def __init__(self, handler: Callable[[str, Any], None]) -> None:
        super().__init__()
        self.handler = handler

    def __call__(self, key: str, data: Any) -> None:
        self.handler(key, data)


# an event on the queue: (sender, to whom, payload or a token's being alive)
_Event = tuple["InMemoryTransport", Receiver, Any]


class InMemoryBus:
    """The shared medium of a set of ``InMemoryTransport`` endpoints."""

    def __init__(self) -> None:
        self._queue: deque[_Event] = deque()
        # the delivery being handled (a number), and whether what it causes may go first: none
        # of its senders has an older event queued
        self._delivery = 0
        self._may_go_first = True
        self._subs: dict[str, list[Receiver]] = {}
        self._pattern_subs: list[Receiver] = []
        self.version = 0  # changes with every subscription (publishers' routes are kept till then)
        self._tokens: dict[str, InMemoryTransport] = {}
        # who follows which tokens: by exact key, and the few that follow a pattern (the plant)
        self._watchers: dict[str, list[Receiver]] = {}
        self._pattern_watchers: list[Receiver] = []
        self.delivered = 0
        self.current: _Event | None = None  # the event being delivered (a watchdog's)

    def endpoint(self, name: str) -> InMemoryTransport:
        return InMemoryTransport(self, name)

    # called by endpoints
    def _queue_event(self, sender: InMemoryTransport, to: Receiver, data: Any) -> None:
        if sender.queued and sender.queued_in != self._delivery:
            self._may_go_first = False  # (it has events queued from before this delivery)
        sender.queued += 1
        sender.queued_in = self._delivery
        self._queue.append((sender, to, data))

    def _subscribe(self, sub: Receiver) -> None:
        if "*" in sub.key:
            self._pattern_subs.append(sub)
        else:
            self._subs.setdefault(sub.key, []).append(sub)
        self.version += 1

    def _unsubscribe(self, sub: Receiver) -> None:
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

    def route(self, key: str) -> tuple[Receiver, ...]:
        """The subscriptions that get what is put on ``key``: exact ones, then patterns (a
        tuple: its items are in the object, one cache line fewer a message than a list's)."""
        exact = self._subs.get(key, [])
        return (*exact, *(_Keyed(s, key) for s in self._pattern_subs if key_matches(s.key, key)))

    def _token(self, key: str, alive: bool, owner: InMemoryTransport) -> None:
        if alive:
            self._tokens[key] = owner
        else:
            self._tokens.pop(key, None)
        for watch in self._watchers.get(key, ()):
            if not watch.closed:
                self._queue_event(owner, watch, alive)
        for watch in self._pattern_watchers:
            if key_matches(watch.key, key) and not watch.closed:
                self._queue_event(owner, _Keyed(watch, key), alive)

    def _watch(self, watch: Receiver) -> None:
        pattern = watch.key
        if "*" not in pattern:
            self._watchers.setdefault(pattern, []).append(watch)
            if (holder := self._tokens.get(pattern)) is not None:
                self._queue_event(holder, watch, True)
            return
        self._pattern_watchers.append(watch)
        for key, holder in list(self._tokens.items()):
            if key_matches(pattern, key):
                self._queue_event(holder, _Keyed(watch, key), True)

    def pump(self, max_events: int | None = None) -> int:
        """Deliver queued events, each one's consequences before the events queued earlier
        (each sender's messages stay in the order it sent them); return how many."""
        n = 0
        q = self._queue
        while q and (max_events is None or n < max_events):
            event = q.popleft()
            sender, to, data = event
            sender.queued -= 1
            before = len(q)
            self._delivery += 1
            self._may_go_first = True
            self.current = event
            if not to.closed:  # (it may have closed since the event was queued)
                to.deliver(data)
            if len(q) > before and before and self._may_go_first:
                q.rotate(len(q) - before)  # what it caused goes first
            n += 1
        self.current = None
        self.delivered += n
        return n

    @staticmethod
    def receiver(event: _Event | None) -> str | None:
        """The name of the endpoint an event is delivered to (None if there is none)."""
        return None if event is None else event[1].endpoint


class _MemPublisher:
    def __init__(self, bus: InMemoryBus, key: str, owner: InMemoryTransport) -> None:
        self.bus = bus
        self.key = key
        self.owner = owner
        self._route: tuple[Receiver, ...] = ()
        # the route's one subscription, where it has one (most have: a robot's commands, its
        # measurements), held in the publisher: a put then reads no tuple
        self._only: Receiver | None = None
        self._version = -1  # the bus's version its route was found at

    def put(self, payload: bytes) -> None:
        owner, bus = self.owner, self.bus
        if owner.closed:
            return
        if self._version != bus.version:
            self._route, self._version = bus.route(self.key), bus.version
            self._only = self._route[0] if len(self._route) == 1 else None
        only = self._only
        if only is not None:
            bus._queue_event(owner, only, payload)
            return
        for sub in self._route:  # (open subscriptions only)
            bus._queue_event(owner, sub, payload)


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
        self._subs: list[Receiver] = []  # its subscriptions and watches

    def __repr__(self) -> str:
        return f"InMemoryTransport({self.name!r}, closed={self.closed})"

    def publisher(self, key: str) -> _MemPublisher:
        self._publications.append(key)
        return _MemPublisher(self.bus, key, self)

    def subscribe(self, key: str, handler: PayloadHandler) -> None:
        self._subscriptions.append(key)
        sub = self._receiver(key, handler)
        self._subs.append(sub)
        self.bus._subscribe(sub)

    def _receiver(self, key: str, handler: Callable[[str, Any], None]) -> Receiver:
        """``handler`` as what the bus delivers to: itself if it is a receiver not yet in use."""
        if isinstance(handler, Receiver) and handler.endpoint is None:
            sub: Receiver = handler
        else:
            sub = _Sub(handler)
        sub.key = key
        sub.endpoint = self.name
        return sub

    def declare_token(self, key: str) -> None:
        self._tokens.append(key)
        self.bus._token(key, True, self)

    def undeclare_token(self, key: str) -> None:
        if key in self._tokens and not self.closed:
            self._tokens.remove(key)
            self.bus._token(key, False, self)

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None:
        self._subscriptions.append(key_expr)
        watch = self._receiver(key_expr, handler)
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
