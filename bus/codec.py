"""msgpack encoding of the wire types, with a schema version, validated on decode.

Every payload is the msgpack array ``[schema, kind, run, sender, tick, body, sent_ns]``;
``sent_ns`` is the sender's ``time.monotonic_ns()`` (one clock for every process of a host,
so receivers on the same host measure one-way latency; it never enters the trace).

Two decoders read it, and the tests hold them to the same answers for every kind:

- the fast one, ``bus._wire`` (C, built at install with the compiled message path): the
  canonical payloads of the five lockstep kinds only, the ones our own senders write; it
  answers None for anything else;
- the checked one, ``decode_checked`` (Python over msgpack): every payload, checking all of it
  (schema, kind, run, sender, tick, body shape, finite numbers) and raising ``DecodeError``
  that names what is wrong. Receivers count such messages and ignore them.

Encoding is ``bus._wire`` for the lockstep kinds, msgspec otherwise (the same bytes). Where
``bus._wire`` is not built (no C compiler, ``FORMATION_PURE_PYTHON=1``) everything takes the
Python path: the same bytes and answers, slower.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping
from typing import Any, Final

import msgpack
import msgspec

from bus.c_modules import c_module
from bus.messages import (
    COMMAND_LEN,
    REFERENCE_LEN,
    SCHEMA_VERSION,
    STATE_LEN,
    Clock,
    Command,
    Control,
    Info,
    Measurement,
    Message,
    Reference,
    Shared,
)
from primitives.errors import DecodeError
from primitives.stats import Histogram

MAX_PAYLOAD: Final = 1 << 20
MAX_TELEMETRY: Final = 256

_pack = msgspec.msgpack.Encoder().encode


_WIRE: Any = c_module("bus._wire")
# bus._wire's body layouts (its MEAS, PAIR, VEC, CLOCK: a test holds them to it):
# [robot, floats], [floats, named], floats, nil
_MEAS: Final = 0
_PAIR: Final = 1
_VEC: Final = 2
_CLOCK: Final = 3
# kind -> bus._wire's body layout, the body's float count, the message type
_WIRE_KINDS: dict[str, tuple[int, int, Any]] = {}
if _WIRE is not None:
    _WIRE_KINDS = {
        Measurement.KIND: (_MEAS, STATE_LEN, Measurement),
        Shared.KIND: (_PAIR, STATE_LEN, Shared),
        Command.KIND: (_PAIR, COMMAND_LEN, Command),
        Reference.KIND: (_VEC, REFERENCE_LEN, Reference),
        Clock.KIND: (_CLOCK, 0, Clock),
    }


def _leading(fields: tuple[Any, ...]) -> bytes:
    """The envelope's array marker and its first ``fields``, in msgpack (what ``bus._wire``
    copies into a payload, or compares a payload's start with)."""
    return b"\x97" + _pack(fields)[1:]  # (the marker of an array of 7 for that of len(fields))


def _floats(xs: Any) -> Any:
    """``xs`` as a tuple of floats (a law may return ints, a list, numpy's numbers)."""
    if type(xs) is tuple and all(type(x) is float for x in xs):
        return xs
    return tuple(map(float, xs))


def _named(d: Any) -> Any:
    """Telemetry or shared variables as a dict of floats."""
    if type(d) is dict and all(type(v) is float for v in d.values()):
        return d
    return {k: float(v) for k, v in d.items()}


# the lockstep kinds' message types, each with its index (the order of an encoder's headers)
_LOCKSTEP: Final[dict[type, int]] = {
    Measurement: 0,
    Shared: 1,
    Command: 2,
    Reference: 3,
    Clock: 4,
}


class Encoder:
    """Encodes the messages of one sender in one run (a node's), each lockstep kind's envelope
    header made once and held in the encoder itself (which kind a message is, the process's
    one table says: a node's encode reads nothing of its own but its header)."""

    def __init__(self, run: str, sender: str) -> None:
        self.run = run
        self.sender = sender
        self._wire: Any = None if _WIRE is None else _WIRE.encode
        # each lockstep kind's envelope up to the sender
        self._measurement = _leading((SCHEMA_VERSION, Measurement.KIND, run, sender))
        self._shared = _leading((SCHEMA_VERSION, Shared.KIND, run, sender))
        self._command = _leading((SCHEMA_VERSION, Command.KIND, run, sender))
        self._reference = _leading((SCHEMA_VERSION, Reference.KIND, run, sender))
        self._clock = _leading((SCHEMA_VERSION, Clock.KIND, run, sender))

    def encode(self, msg: Message) -> bytes:
        w = self._wire
        i = _LOCKSTEP.get(type(msg), -1) if w is not None else -1
        if i >= 0:  # the canonical payload in C (None: not canonical, done below)
            m: Any = msg  # (fields as they are: a law may give a list, which the C refuses)
            if i == 0:
                b: Any = w(self._measurement, m.tick, _MEAS, m.robot, m.state)
            elif i == 1:
                b = w(self._shared, m.tick, _PAIR, m.state, m.extra)
            elif i == 2:
                b = w(self._command, m.tick, _PAIR, m.u, m.telemetry)
            elif i == 3:
                b = w(self._reference, m.tick, _VEC, m.state, None)
            else:
                b = w(self._clock, m.tick, _CLOCK, None, None)
            if b is not None:
                return b  # type: ignore[no-any-return]
        envelope = (
            SCHEMA_VERSION,
            msg.KIND,
            self.run,
            self.sender,
            _tick(msg),
            _body(msg),
            time.monotonic_ns(),
        )
        return _pack(envelope)


def _tick(msg: Message) -> int:
    return 0 if isinstance(msg, Info) else msg.tick


def _body(msg: Message) -> Any:
    """The body of ``msg`` as the envelope carries it."""
    m: Any = msg  # (fields as they are: converted here)
    if isinstance(msg, Measurement):
        return (m.robot, _floats(m.state))
    if isinstance(msg, Shared):
        return (_floats(m.state), _named(m.extra))
    if isinstance(msg, Command):
        return (_floats(m.u), _named(m.telemetry))
    if isinstance(msg, Reference):
        return _floats(m.state)
    if isinstance(msg, Clock):
        return None
    if isinstance(msg, Control):
        return (m.event, m.reason)
    if isinstance(msg, Info):
        return (m.role, m.ident, dict(m.data))
    raise TypeError(f"not a message: {msg!r}")  # pragma: no cover - guarded by the type


def encode(msg: Message, run: str, sender: str) -> bytes:
    """Encode a message of run ``run`` sent by ``sender``."""
    return Encoder(run, sender).encode(msg)


class Canonical:
    """How ``bus._wire`` decodes the canonical payloads of one kind in one run: ``wire`` (None
    for a kind it does not take), the body's ``layout`` and float count ``n``, the payloads'
    common start ``prefix`` and the message type ``cls``. One object for all of a process's
    decoders of that kind and run (``canonical``): every delivery reads it, and shared it stays
    in the cache where thousands of copies would each be read cold."""

    def __init__(self, kind: str, run: str) -> None:
        spec = _WIRE_KINDS.get(kind)
        self.wire: Any = None if spec is None else _WIRE.decode
        self.layout: int = 0 if spec is None else spec[0]
        self.n: int = 0 if spec is None else spec[1]
        self.prefix = _leading((SCHEMA_VERSION, kind, run))
        self.cls: Any = None if spec is None else spec[2]

    def decode(self, payload: bytes, sender: str | None) -> tuple[Message, int] | None:
        """The message of a canonical payload from ``sender`` and its send time; None for any
        other (``Decoder.checked`` then says what it is)."""
        w = self.wire
        if w is None:
            return None
        got: tuple[Message, int] | None = w(
            payload, self.layout, self.n, self.prefix, sender, self.cls
        )
        return got


@functools.lru_cache(maxsize=64)
def canonical(kind: str, run: str) -> Canonical:
    """The process's one ``Canonical`` of ``kind`` in ``run``."""
    return Canonical(kind, run)


class Decoder:
    """Decodes the payloads of one kind, run and sender (a subscription's)."""

    def __init__(self, kind: str, run: str, sender: str | None) -> None:
        self.kind = kind
        self.run = run
        self.sender = sender
        self.canonical = canonical(kind, run)

    def decode(self, payload: bytes) -> tuple[Message, int]:
        """The message and its sender's send time (``time.monotonic_ns()``).

        Raises:
            DecodeError: malformed, another schema, kind or run, the wrong sender, a bad tick,
                or non-finite numbers.
        """
        got = self.canonical.decode(payload, self.sender)
        return got if got is not None else self.checked(payload)

    def checked(self, payload: bytes) -> tuple[Message, int]:
        """``decode`` for a payload the fast path did not take: checked field by field."""
        return decode_checked(payload, self.kind, self.run, self.sender)


def decode(payload: bytes, kind: str, run: str, sender: str | None) -> Message:
    """Decode and validate one payload of ``kind`` (``Measurement.KIND``, ...) for run ``run``;
    ``sender`` is the only sender allowed, or None for any (see ``Decoder.decode``)."""
    return _decoder(kind, run, sender).decode(payload)[0]


@functools.lru_cache(maxsize=64)
def _decoder(kind: str, run: str, sender: str | None) -> Decoder:
    return Decoder(kind, run, sender)


def decode_checked(payload: bytes, kind: str, run: str, sender: str | None) -> tuple[Message, int]:
    """Decode and validate in Python, naming what is wrong (what ``bus._wire`` does not take)."""
    if len(payload) > MAX_PAYLOAD:
        raise DecodeError(f"payload of {len(payload)} bytes is larger than {MAX_PAYLOAD}")
    try:
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types on garbage
        raise DecodeError(f"not msgpack: {type(exc).__name__}: {exc}") from None
    if type(obj) is not list or len(obj) != 7:
        raise DecodeError(f"not a message envelope: {_short(obj)}")
    schema, got_kind, got_run, got_sender, tick, body, sent_ns = obj
    if schema != SCHEMA_VERSION or type(schema) is not int:
        raise DecodeError(f"schema {_short(schema)}, expected {SCHEMA_VERSION}", "wrong_schema")
    if got_kind != kind:
        raise DecodeError(f"kind {_short(got_kind)}, expected {kind!r}", "wrong_kind")
    if got_run != run:
        raise DecodeError(f"message of run {_short(got_run)}, this is run {run!r}", "wrong_run")
    if type(got_sender) is not str or (sender is not None and got_sender != sender):
        raise DecodeError(f"sender {_short(got_sender)}, expected {sender!r}", "wrong_sender")
    if type(tick) is not int or tick < 0:
        raise DecodeError(f"bad tick {_short(tick)}")
    if type(sent_ns) is not int:
        raise DecodeError(f"bad send time {_short(sent_ns)}")
    try:
        return _message(kind, got_sender, tick, body), sent_ns
    except DecodeError as exc:  # a message of this run, from its sender, that says nothing usable
        raise DecodeError(str(exc), "refused") from None


def _pair(body: Any, what: str) -> tuple[Any, Any]:
    if not isinstance(body, list) or len(body) != 2:
        raise DecodeError(f"{what} body: {_short(body)}")
    return body[0], body[1]


def _message(kind: str, got_sender: str, tick: int, body: Any) -> Message:
    if kind == Measurement.KIND:
        robot, state = _pair(body, "measurement")
        if not isinstance(robot, str):
            raise DecodeError(f"measurement body: {_short(body)}")
        return Measurement(robot, tick, _vector(state, STATE_LEN, "measurement state"))
    if kind == Shared.KIND:
        state, extra = _pair(body, "shared")
        return Shared(
            got_sender,
            tick,
            _vector(state, STATE_LEN, "shared state"),
            _numbers(extra, "shared extra"),
        )
    if kind == Reference.KIND:
        return Reference(tick, _vector(body, REFERENCE_LEN, "reference state"))
    if kind == Command.KIND:
        u, telemetry = _pair(body, "command")
        return Command(
            got_sender, tick, _vector(u, COMMAND_LEN, "command"), _numbers(telemetry, "telemetry")
        )
    if kind == Clock.KIND:
        if body is not None:
            raise DecodeError(f"clock body: {_short(body)}")
        return Clock(tick)
    if kind == Control.KIND:
        event, reason = _pair(body, "control")
        if event not in Control.EVENTS or not isinstance(reason, str):
            raise DecodeError(f"control body: {_short(body)}")
        return Control(tick, event, reason)
    if kind == Info.KIND:
        if not (
            isinstance(body, list)
            and len(body) == 3
            and all(isinstance(b, str) for b in body[:2])
            and isinstance(body[2], dict)
        ):
            raise DecodeError(f"info body: {_short(body)}")
        return Info(body[0], body[1], body[2])
    raise DecodeError(f"unknown kind {kind!r}")


_NUMBER_TYPES = frozenset((float, int))  # (bool is its own type, so it is refused)


def _vector(body: Any, n: int, what: str) -> tuple[float, ...]:
    if type(body) is not list or len(body) != n:
        raise DecodeError(f"{what}: expected {n} numbers, got {_short(body)}")
    bad = [x for x in body if type(x) not in _NUMBER_TYPES]
    if bad:
        raise DecodeError(f"{what}: not a number: {_short(bad[0])}")
    out = tuple(map(float, body))
    if not all(map(math.isfinite, out)):
        raise DecodeError(f"{what}: non-finite number in {_short(out)}")
    return out


def _numbers(body: Any, what: str) -> dict[str, float]:
    if type(body) is not dict or len(body) > MAX_TELEMETRY:
        raise DecodeError(f"{what}: expected a map of at most {MAX_TELEMETRY} numbers")
    for k, v in body.items():
        if type(k) is not str or type(v) not in _NUMBER_TYPES:
            raise DecodeError(f"{what}: bad entry {_short(k)}: {_short(v)}")
        if not math.isfinite(v):
            raise DecodeError(f"{what}: {k} is non-finite ({v!r})")
    return {k: float(v) for k, v in body.items()}


def _short(x: Any) -> str:
    s = repr(x)
    return s if len(s) <= 60 else s[:57] + "..."


def latency_summary(samples_ns: Mapping[str, Histogram]) -> dict[str, dict[str, float]]:
    """p50/p99/max one-way latency (ms) per message kind, from receive-minus-send times."""
    return {kind: h.summary(1e6) for kind, h in samples_ns.items() if h.n}
