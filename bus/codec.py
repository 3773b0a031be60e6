"""msgpack encoding of the wire types, with a schema version, validated on decode.

Every payload is the msgpack array ``[schema, kind, run, sender, tick, body, sent_ns]``;
``sent_ns`` is the sender's ``time.monotonic_ns()`` (one clock for every process of a host,
so receivers on the same host measure one-way latency; it never enters the trace). ``decode``
checks all of it (schema, kind, run, sender, tick, body shape, finite numbers) and raises
``DecodeError`` naming what is wrong; receivers count such messages and ignore them.

The lockstep kinds go first to ``bus/_wire.c`` (built at install, as the compiled modules
are), which writes and reads their canonical payloads (doubles, short arrays and maps, the
smallest ints: what our senders write) and answers None for anything else. Otherwise they are
encoded and decoded by msgspec (typed msgpack in C: one call checks the whole shape). This is
the hot path of every process, and it runs with cold caches (each process wakes for one
message while others share two cores), where every step costs many times its warm price. A
payload msgspec refuses goes through ``_decode_checked``, plain Python over msgpack, which
names the problem. The three give the same bytes, accept the same payloads and return equal
messages (property tests hold them to it).
"""

from __future__ import annotations

import importlib
import math
import time
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Final, Literal

import msgpack
import msgspec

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
from formation.errors import DecodeError
from formation.stats import summary

# Final: compiled (setup.py), these are C constants and statics, not looked up in the module's
# dict at every call; the same goes for the wire types, imported from a module that cannot be
# compiled (msgspec structs), under the names below
MAX_PAYLOAD: Final = 1 << 20
MAX_TELEMETRY: Final = 256
_MAX_FLOAT: Final = 1.7976931348623157e308

_packer: Final = msgpack.Packer(use_bin_type=True)
_pack: Final = msgspec.msgpack.Encoder().encode  # the same bytes as msgpack's Packer for our types
_monotonic_ns: Final = time.monotonic_ns
_MEASUREMENT: Final = Measurement
_SHARED: Final = Shared
_COMMAND: Final = Command
_REFERENCE: Final = Reference
_CLOCK: Final = Clock


def _load_wire() -> Any:
    """``bus._wire``, or None where it was not built (no C compiler, the pure Python install)."""
    try:
        return importlib.import_module("bus._wire")
    except ImportError:
        return None


_WIRE: Final[Any] = _load_wire()
_wire_encode: Final[Any] = None if _WIRE is None else _WIRE.encode
_wire_decode: Final[Any] = None if _WIRE is None else _WIRE.decode
_HEADERS: Final[dict[str, tuple[str, str, bytes]]] = {}  # kind -> the last (run, sender, header)
# bus._wire's body layouts: [robot, floats], [floats, named], floats, nil
_MEAS_BODY: Final = 0
_PAIR_BODY: Final = 1
_VEC_BODY: Final = 2
_NIL_BODY: Final = 3


def _leading(fields: tuple[Any, ...]) -> bytes:
    """The envelope's array marker and its first ``fields``, in msgpack (for ``bus._wire``)."""
    return b"\x97" + _pack(fields)[1:]  # (the marker of an array of 7 for that of len(fields))


def _header(kind: str, run: str, sender: str) -> bytes:
    """The envelope up to its sender (a process sends each kind under one run and sender, so
    the last one is kept)."""
    got = _HEADERS.get(kind)
    if got is not None and got[0] == run and got[1] == sender:
        return got[2]
    header = _leading((SCHEMA_VERSION, kind, run, sender))
    _HEADERS[kind] = (run, sender, header)
    return header


def _floats(xs: Any) -> Any:
    """``xs`` as a tuple of floats: itself when it is one (as every state and command the nodes
    pass on is), else converted (a law's ints, a list, numpy's numbers)."""
    if type(xs) is tuple:
        for x in xs:
            if type(x) is not float:
                return tuple(map(float, xs))
        return xs
    return tuple(map(float, xs))


def _named_body(d: Mapping[str, float]) -> dict[str, float]:
    if type(d) is dict:
        for v in d.values():
            if type(v) is not float:
                break
        else:
            return d  # type: ignore[return-value]  # (a dict already: mypy does not narrow Mapping by type())
    return {k: float(v) for k, v in d.items()} if d else {}


def encode(msg: Message, run: str, sender: str) -> bytes:
    """Encode a message of run ``run`` sent by ``sender``."""
    t = type(msg)
    w = _wire_encode
    m: Any = msg
    if w is not None:  # the canonical payload in C (None: not canonical, done below)
        b: Any = None
        if t is _SHARED:
            b = w(_header("shared", run, sender), m.tick, _PAIR_BODY, m.state, m.extra)
        elif t is _COMMAND:
            b = w(_header("cmd", run, sender), m.tick, _PAIR_BODY, m.u, m.telemetry)
        elif t is _MEASUREMENT:
            b = w(_header("meas", run, sender), m.tick, _MEAS_BODY, m.robot, m.state)
        elif t is _REFERENCE:
            b = w(_header("ref", run, sender), m.tick, _VEC_BODY, m.state, None)
        elif t is _CLOCK:
            b = w(_header("clock", run, sender), m.tick, _NIL_BODY, None, None)
        if b is not None:
            return b  # type: ignore[no-any-return]
    if t is _MEASUREMENT:
        return _pack((SCHEMA_VERSION, "meas", run, sender, m.tick, (m.robot, _floats(m.state)), _monotonic_ns()))
    if t is _SHARED:
        return _pack((SCHEMA_VERSION, "shared", run, sender, m.tick, (_floats(m.state), _named_body(m.extra)), _monotonic_ns()))
    if t is _COMMAND:
        return _pack((SCHEMA_VERSION, "cmd", run, sender, m.tick, (_floats(m.u), _named_body(m.telemetry)), _monotonic_ns()))
    if t is _REFERENCE:
        return _pack((SCHEMA_VERSION, "ref", run, sender, m.tick, _floats(m.state), _monotonic_ns()))
    if t is _CLOCK:
        return _pack((SCHEMA_VERSION, "clock", run, sender, m.tick, None, _monotonic_ns()))
    body: Any
    if isinstance(msg, Control):
        body = [msg.event, msg.reason]
    elif isinstance(msg, Info):
        body = [msg.role, msg.ident, dict(msg.data)]
    else:  # pragma: no cover - guarded by the type
        raise TypeError(f"not a message: {msg!r}")
    return _packer.pack([SCHEMA_VERSION, msg.KIND, run, sender, getattr(msg, "tick", 0), body, _monotonic_ns()])


_NUMBER_TYPES = frozenset((float, int))
_isfinite = math.isfinite


def _vector(body: Any, n: int, what: str) -> tuple[float, ...]:
    if type(body) is not list or len(body) != n:
        raise DecodeError(f"{what}: expected {n} numbers, got {_short(body)}")
    types = set(map(type, body))
    if not types <= _NUMBER_TYPES:  # bool is its own type, so it is rejected too
        bad = next(x for x in body if type(x) not in _NUMBER_TYPES)
        raise DecodeError(f"{what}: not a number: {_short(bad)}")
    out = tuple(map(float, body)) if int in types else tuple(body)
    if not all(map(_isfinite, out)):
        raise DecodeError(f"{what}: non-finite number in {_short(out)}")
    return out


def _named(body: Any, what: str) -> dict[str, float]:
    if type(body) is not dict or len(body) > MAX_TELEMETRY:
        raise DecodeError(f"{what}: expected a map of at most {MAX_TELEMETRY} numbers")
    if not body:
        return body
    values = body.values()
    types = set(map(type, values))
    if not types <= _NUMBER_TYPES or not set(map(type, body)) <= {str}:
        bad = next(k for k, v in body.items() if type(k) is not str or type(v) not in _NUMBER_TYPES)
        raise DecodeError(f"{what}: bad entry {_short(bad)}: {_short(body[bad])}")
    if int in types:
        body = {k: float(v) for k, v in body.items()}
    if not all(map(_isfinite, body.values())):
        bad = next(k for k, v in body.items() if not _isfinite(v))
        raise DecodeError(f"{what}: {bad} is non-finite ({body[bad]!r})")
    return body


def _short(x: Any) -> str:
    s = repr(x)
    return s if len(s) <= 60 else s[:57] + "..."


def decode(payload: bytes, kind: str, run: str, sender: str | None) -> Message:
    """Decode and validate one payload (see ``decode_timed``)."""
    return decode_timed(payload, kind, run, sender)[0]


# --- the fast path: one msgspec decoder per lockstep kind ------------------------------
_F = Annotated[float, msgspec.Meta(ge=-_MAX_FLOAT, le=_MAX_FLOAT)]  # finite (NaN fails both bounds)
_V2 = tuple[_F, _F]
_V5 = tuple[_F, _F, _F, _F, _F]
_V7 = tuple[_F, _F, _F, _F, _F, _F, _F]
_NAMED = Annotated[dict[str, _F], msgspec.Meta(max_length=MAX_TELEMETRY)]


def _envelope(kind: str, body: Any) -> Callable[[bytes], Any]:
    """The decoder of one lockstep kind: the whole envelope checked in one call, to a tuple
    (cheaper to take apart, compiled, than a struct's attributes)."""
    # (annotated, so that mypyc builds the type at run time rather than taking it for an alias)
    env: Any = tuple[Literal[SCHEMA_VERSION], Literal[kind], str, str, Annotated[int, msgspec.Meta(ge=0)], body, int]  # type: ignore[valid-type]
    return msgspec.msgpack.Decoder(env).decode


_FAST: Final[dict[str, Callable[[bytes], Any]]] = {
    Measurement.KIND: _envelope(Measurement.KIND, tuple[str, _V5]),
    Shared.KIND: _envelope(Shared.KIND, tuple[_V5, _NAMED]),
    Command.KIND: _envelope(Command.KIND, tuple[_V2, _NAMED]),
    Reference.KIND: _envelope(Reference.KIND, _V7),
    Clock.KIND: _envelope(Clock.KIND, None),
}
_FastError: Final = (msgspec.DecodeError, msgspec.ValidationError)

# kind -> bus._wire's layout, the body's float count, the message type
_WIRE_KINDS: Final[dict[str, tuple[int, int, Any]]] = {
    Measurement.KIND: (_MEAS_BODY, STATE_LEN, Measurement),
    Shared.KIND: (_PAIR_BODY, STATE_LEN, Shared),
    Command.KIND: (_PAIR_BODY, COMMAND_LEN, Command),
    Reference.KIND: (_VEC_BODY, REFERENCE_LEN, Reference),
    Clock.KIND: (_NIL_BODY, 0, Clock),
}


class Decoder:
    """``decode_timed`` for one kind, run and sender (a subscription's), with what it needs for
    each payload looked up once."""

    def __init__(self, kind: str, run: str, sender: str | None) -> None:
        self.kind = kind
        self.run = run
        self.sender = sender
        spec = _WIRE_KINDS.get(kind) if _wire_decode is not None else None
        self._wire: Any = None if spec is None else _wire_decode
        self._layout: Any = 0 if spec is None else spec[0]
        self._n: Any = 0 if spec is None else spec[1]
        self._cls: Any = None if spec is None else spec[2]
        self._prefix = _leading((SCHEMA_VERSION, kind, run))  # (what bus._wire compares)

    def decode(self, payload: bytes) -> tuple[Message, int]:
        """Decode and validate one payload (see ``decode_timed``)."""
        w = self._wire
        if w is not None:
            got: Any = w(payload, self._layout, self._n, self._prefix, self.sender, self._cls)
            if got is not None:
                return got  # type: ignore[no-any-return]
        return _decode_python(payload, self.kind, self.run, self.sender)


_DECODERS: Final[dict[str, Decoder]] = {}  # kind -> the last one decode_timed used


def decode_timed(payload: bytes, kind: str, run: str, sender: str | None) -> tuple[Message, int]:
    """Decode and validate one payload.

    Args:
        payload: the raw bytes.
        kind: the message kind expected on this key (``Measurement.KIND``, ...).
        run: the run id this receiver belongs to.
        sender: the only sender allowed on this key, or None when any is allowed.

    Returns:
        The message and its sender's send time (``time.monotonic_ns()``).

    Raises:
        DecodeError: malformed, another schema, kind or run, the wrong sender, a bad tick,
            or non-finite numbers.
    """
    d = _DECODERS.get(kind)
    if d is None or d.run != run or d.sender != sender:
        d = _DECODERS[kind] = Decoder(kind, run, sender)
    return d.decode(payload)


def _decode_python(payload: bytes, kind: str, run: str, sender: str | None) -> tuple[Message, int]:
    """``decode_timed`` without ``bus._wire``: msgspec, then ``_decode_checked``."""
    fast = _FAST.get(kind)
    if fast is not None and len(payload) <= MAX_PAYLOAD:
        try:
            e: tuple[int, str, str, str, int, Any, int] = fast(payload)
        except _FastError:
            pass
        else:
            _, _, got_run, got_sender, tick, b, sent_ns = e
            if got_run == run and (sender is None or got_sender == sender):
                if kind == "shared":
                    return _SHARED(got_sender, tick, b[0], b[1]), sent_ns
                if kind == "meas":
                    return _MEASUREMENT(b[0], tick, b[1]), sent_ns
                if kind == "cmd":
                    return _COMMAND(got_sender, tick, b[0], b[1]), sent_ns
                if kind == "ref":
                    return _REFERENCE(tick, b), sent_ns
                return _CLOCK(tick), sent_ns
    return _decode_checked(payload, kind, run, sender)


def _decode_checked(payload: bytes, kind: str, run: str, sender: str | None) -> tuple[Message, int]:
    """Decode and validate in Python, naming what is wrong (every payload the fast path refuses)."""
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
    return _body(kind, got_sender, tick, body), sent_ns


def _body(kind: str, got_sender: str, tick: int, body: Any) -> Message:
    if kind == Measurement.KIND:
        if not isinstance(body, list) or len(body) != 2 or not isinstance(body[0], str):
            raise DecodeError(f"measurement body: {_short(body)}")
        return Measurement(body[0], tick, _vector(body[1], STATE_LEN, "measurement state"))
    if kind == Shared.KIND:
        if not isinstance(body, list) or len(body) != 2:
            raise DecodeError(f"shared body: {_short(body)}")
        return Shared(got_sender, tick, _vector(body[0], STATE_LEN, "shared state"), _named(body[1], "shared extra"))
    if kind == Reference.KIND:
        return Reference(tick, _vector(body, REFERENCE_LEN, "reference state"))
    if kind == Command.KIND:
        if not isinstance(body, list) or len(body) != 2:
            raise DecodeError(f"command body: {_short(body)}")
        return Command(got_sender, tick, _vector(body[0], COMMAND_LEN, "command"), _named(body[1], "telemetry"))
    if kind == Clock.KIND:
        if body is not None:
            raise DecodeError(f"clock body: {_short(body)}")
        return Clock(tick)
    if kind == Control.KIND:
        if (
            not isinstance(body, list)
            or len(body) != 2
            or body[0] not in ("end", "abort", "kill")
            or not isinstance(body[1], str)
        ):
            raise DecodeError(f"control body: {_short(body)}")
        return Control(tick, body[0], body[1])
    if kind == Info.KIND:
        if not isinstance(body, list) or len(body) != 3 or not all(isinstance(b, str) for b in body[:2]) or not isinstance(body[2], dict):
            raise DecodeError(f"info body: {_short(body)}")
        return Info(body[0], body[1], body[2])
    raise DecodeError(f"unknown kind {kind!r}")


def latency_summary(samples_ns: Mapping[str, list[int]]) -> dict[str, dict[str, float]]:
    """p50/p99/max one-way latency (ms) per message kind, from receive-minus-send samples."""
    return {kind: {"n": len(xs), **summary([x / 1e6 for x in xs])} for kind, xs in samples_ns.items() if xs}


def counters_summary(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{k}: {v}" for k, v in sorted(counts.items()) if v)
