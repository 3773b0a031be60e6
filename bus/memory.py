"""In-memory transport: every node of a run in one process, the real message path.

Payloads are the same bytes the zenoh transport carries; they queue in FIFO order and are
delivered by ``InMemoryBus.pump``. This is the in-process layout and the fast test path.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from bus.transport import PayloadHandler, TokenHandler, TransportBase, key_matches


@dataclass
class _Sub:
    key: str
    handler: PayloadHandler
    owner: InMemoryTransport


def _deliver(sub: _Sub, key: str, payload: bytes) -> None:
    if not sub.owner.closed:  # (it may have closed since the message was queued)
        sub.handler(key, payload)


def _notify(handler: TokenHandler, watcher: InMemoryTransport, key: str, alive: bool) -> None:
    if not watcher.closed:
        handler(key, alive)


class InMemoryBus:
    """The shared medium of a set of ``InMemoryTransport`` endpoints."""

    def __init__(self) -> None:
        self._queue: deque[Callable[[], None]] = deque()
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
    def _put(self, key: str, payload: bytes) -> None:
        for sub in self._subs.get(key, ()):
            if not sub.owner.closed:
                self._queue.append(partial(_deliver, sub, key, payload))
        matching = self._pattern_cache.get(key)
        if matching is None:
            matching = self._pattern_cache[key] = [
                s for s in self._pattern_subs if key_matches(s.key, key)
            ]
        for sub in matching:
            if not sub.owner.closed:
                self._queue.append(partial(_deliver, sub, key, payload))

    def _token(self, key: str, alive: bool, owner: InMemoryTransport) -> None:
        if alive:
            self._tokens[key] = owner
        else:
            self._tokens.pop(key, None)
        for handler, watcher in self._watchers.get(key, ()):
            if not watcher.closed:
                self._queue.append(partial(_notify, handler, watcher, key, alive))
        for pattern, handler, watcher in self._pattern_watchers:
            if key_matches(pattern, key) and not watcher.closed:
                self._queue.append(partial(_notify, handler, watcher, key, alive))

    def _watch(self, pattern: str, handler: TokenHandler, owner: InMemoryTransport) -> None:
        if "*" not in pattern:
            self._watchers.setdefault(pattern, []).append((handler, owner))
            if pattern in self._tokens:
                self._queue.append(partial(_notify, handler, owner, pattern, True))
            return
        self._pattern_watchers.append((pattern, handler, owner))
        for key in list(self._tokens):
            if key_matches(pattern, key):
                self._queue.append(partial(_notify, handler, owner, key, True))

    def pump(self, max_events: int | None = None) -> int:
        """Deliver queued events (and those they cause) in FIFO order; return how many."""
        n = 0
        q = self._queue
        while q and (max_events is None or n < max_events):
            event = self.current = q.popleft()
            event()
            n += 1
        self.current = None
        self.delivered += n
        return n

    @staticmethod
    def receiver(event: Callable[[], None] | None) -> str | None:
        """The name of the endpoint an event is delivered to (None if it is no delivery)."""
        args: tuple[Any, ...] = getattr(event, "args", ())
        if len(args) >= 1 and isinstance(args[0], _Sub):
            return args[0].owner.name
        if len(args) >= 2 and isinstance(args[1], InMemoryTransport):
            return args[1].name
        return None


@dataclass
class _MemPublisher:
    bus: InMemoryBus
    key: str
    owner: InMemoryTransport

    def put(self, payload: bytes) -> None:
        if not self.owner.closed:
            self.bus._put(self.key, payload)


@dataclass
class InMemoryTransport(TransportBase):
    """One node's endpoint on an ``InMemoryBus``."""

    bus: InMemoryBus
    name: str
    closed: bool = False
    _subscriptions: list[str] = field(default_factory=list)
    _publications: list[str] = field(default_factory=list)
    _tokens: list[str] = field(default_factory=list)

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
