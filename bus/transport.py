"""The transport contract, shared by the in-memory bus and zenoh.

A transport delivers raw payloads by exact key and liveliness tokens by key prefix. Handlers
never run concurrently: the in-memory bus calls them from ``pump``/``poll``; zenoh calls them
on its receiving thread under the transport's lock, which ``locked()`` lets the caller take
for its own work on the node (deadlines, signals). Nodes are single-threaded state machines.

Implementations: ``bus.memory.InMemoryTransport`` (one process, no sockets, used by the
in-process layout and the fast tests) and ``bus.zenoh_transport.ZenohTransport``.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Protocol, Self

PayloadHandler = Callable[[str, bytes], None]
"""Called with (key, payload) for each message received on a subscribed key."""

TokenHandler = Callable[[str, bool], None]
"""Called with (token key, alive) when a liveliness token appears (True) or goes (False)."""


class Publisher(Protocol):
    def put(self, payload: bytes) -> None:
        """Send one payload; reliable and never dropped by congestion control."""


class Transport(Protocol):
    """What a node needs from the bus.

    Implementers provide exact-key pub/sub, liveliness tokens watched by prefix (with the
    tokens already present reported first), and ``poll`` to dispatch pending events.
    """

    def publisher(self, key: str) -> Publisher: ...

    def subscribe(self, key: str, handler: PayloadHandler) -> None: ...

    def declare_token(self, key: str) -> None: ...

    def undeclare_token(self, key: str) -> None:
        """Withdraw a token this transport declared (no-op if it did not)."""
        ...

    def watch_tokens(self, key_expr: str, handler: TokenHandler) -> None: ...

    def poll(self, timeout_s: float) -> bool:
        """Dispatch pending events, waiting up to ``timeout_s`` for the first; True if any."""
        ...

    def wake(self) -> None:
        """Make the pending (or the next) ``poll`` return now; callable from any thread."""
        ...

    def close(self) -> None: ...

    def locked(self) -> AbstractContextManager[None]:
        """A context in which no handler runs."""
        ...

    @property
    def subscriptions(self) -> list[str]: ...

    @property
    def publications(self) -> list[str]: ...


class Node(Protocol):
    """A role (plant, agent, reference) as a single-threaded state machine over a transport."""

    name: str

    def start(self, transport: Transport) -> None:
        """Declare subscriptions, publishers and the liveliness token."""

    @property
    def finished(self) -> bool: ...

    def next_deadline(self) -> float | None:
        """Monotonic time (s) at which ``on_deadline`` must run, or None."""

    def on_deadline(self, now_s: float) -> None: ...


class TransportBase:
    """What every transport records of itself (for the manifest) and its context manager."""

    _subscriptions: list[str]
    _publications: list[str]

    def close(self) -> None:
        raise NotImplementedError

    @property
    def subscriptions(self) -> list[str]:
        return list(self._subscriptions)

    @property
    def publications(self) -> list[str]:
        return list(self._publications)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh-style match of ``key`` against a pattern with ``*`` (one chunk) and ``**``."""
    p = pattern.split("/")
    k = key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(p):
            return j == len(k)
        if p[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (p[i] == "*" or p[i] == k[j]) and match(i + 1, j + 1)

    return match(0, 0)
