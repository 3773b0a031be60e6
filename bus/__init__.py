"""The bus: the wire types and their codec, the keys of a run, the transports (zenoh, and an
in-memory one for one process), the link model of network effects and the inbox that applies
it, and what every node does the same way on the bus.

``ZenohTransport`` is loaded on first use (``from bus import ZenohTransport``): a run in one
process never imports zenoh.
"""

from __future__ import annotations

import importlib
from typing import Any

from bus.codec import Decoder, Encoder, decode, decode_checked, encode
from bus.config import BusConfig
from bus.inbox import Inbox
from bus.keys import Keys, run_prefix
from bus.links import DelayModel, LinkSpec, LossModel, NetworkSpec, make_link
from bus.memory import InMemoryBus, InMemoryTransport
from bus.messages import Clock, Command, Control, Info, Measurement, Message, Reference, Shared
from bus.node import NodeBase
from bus.transport import Publisher, Transport

__all__ = [
    "BusConfig",
    "Clock",
    "Command",
    "Control",
    "Decoder",
    "DelayModel",
    "Encoder",
    "InMemoryBus",
    "InMemoryTransport",
    "Inbox",
    "Info",
    "Keys",
    "LinkSpec",
    "LossModel",
    "Measurement",
    "Message",
    "NetworkSpec",
    "NodeBase",
    "Publisher",
    "Reference",
    "Shared",
    "Transport",
    "ZenohTransport",
    "decode",
    "decode_checked",
    "encode",
    "make_link",
    "run_prefix",
]


def __getattr__(name: str) -> Any:
    if name == "ZenohTransport":
        return importlib.import_module("bus.zenoh_transport").ZenohTransport
    raise AttributeError(f"module 'bus' has no attribute {name!r}")
