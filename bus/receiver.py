"""What a transport delivers payloads to, where it keeps its own state of a subscription.

A node's subscription object (``bus.node``) is one: the in-memory bus (``bus.memory``) routes
to it as it is, keeping the key, the endpoint's name and whether that endpoint has closed in
it, so that a delivery reads one object rather than a record of the bus's and then the node's.
zenoh's transport calls it as any handler, with the key of each payload.
"""

from __future__ import annotations

from typing import Any


class Receiver:
    """Called with (key, payload or a token's being alive); ``deliver`` is the call of a
    transport that knows the key already. ``key``, ``endpoint`` and ``closed`` are the
    transport's (once closed, it gets nothing more)."""

    def __init__(self) -> None:
        self.key = ""
        self.endpoint: str | None = None  # the name of the endpoint it is a receiver of
        self.closed = False

    def __call__(self, key: str, data: Any) -> None:
        raise NotImplementedError

    def deliver(self, data: Any) -> None:
        """``data`` came on this receiver's own key (an in-memory event holds no key: a message
        reads no key string)."""
        self(self.key, data)
