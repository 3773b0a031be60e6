"""The fast decoder (bus/_wire.c) against the checked one (``decode_checked``), and the C
encoder against msgspec's: the same bytes out, the same payloads accepted, equal messages back,
for every lockstep kind; and the canonical payloads (ours) do take the C path."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import codec
from bus.messages import SCHEMA_VERSION, Clock, Command, Measurement, Reference, Shared
from formation import message_path
from primitives.errors import DecodeError

if codec._WIRE is None:
    pytest.skip(
        f"bus._wire is not in use here (message path: {message_path.status()})",
        allow_module_level=True,
    )
WIRE: Any = codec._WIRE

finite = st.floats(allow_nan=False, allow_infinity=False)
numbers = finite | st.integers(-5, 5) | st.just(math.inf) | st.just(math.nan)  # some not canonical
# every msgpack length form of an unsigned int, around each boundary
ticks = st.sampled_from(
    [0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32, 2**63, 2**64 - 1]
) | st.integers(0, 2**64 - 1)
idents = st.text(min_size=0, max_size=40)  # (non-ASCII, empty and 32+ bytes among them)
keys = st.text(min_size=0, max_size=90)
named = st.dictionaries(keys, finite, max_size=18) | st.dictionaries(keys, numbers, max_size=4)


def _python_payload(kind: str, run: str, sender: str, tick: int, body: Any, sent_ns: int) -> bytes:
    return msgspec.msgpack.encode((SCHEMA_VERSION, kind, run, sender, tick, body, sent_ns))


def _canonical(xs: Any) -> bool:
    return all(type(x) is float and math.isfinite(x) for x in xs) and len(xs) <= 15


def _short_keys(d: dict[str, Any]) -> bool:
    return all(len(k.encode()) < 256 for k in d)


@st.composite
def messages(draw: st.DrawFn) -> tuple[Any, str, Any, Any, Any]:
    """(message, kind, layout, a, b) for bus._wire.encode, with its Python body."""
    kind = draw(st.sampled_from(["meas", "shared", "cmd", "ref", "clock"]))
    tick = draw(ticks)
    if kind == "meas":
        robot, state = draw(idents), draw(st.tuples(*[finite] * 5) | st.tuples(*[numbers] * 5))
        return (
            Measurement(robot, tick, state),
            kind,
            (WIRE.MEAS, robot, state),
            [robot, list(state)],
            _canonical(state) and len(robot.encode()) < 256,
        )
    if kind in ("shared", "cmd"):
        n = 5 if kind == "shared" else 2
        xs, d = draw(st.tuples(*[finite] * n) | st.tuples(*[numbers] * n)), draw(named)
        msg = Shared("s", tick, xs, d) if kind == "shared" else Command("s", tick, xs, d)
        ok = _canonical(xs) and _canonical(list(d.values())) and _short_keys(d)
        return msg, kind, (WIRE.PAIR, xs, d), [list(xs), d], ok
    if kind == "ref":
        xs = draw(st.tuples(*[finite] * 7))
        return Reference(tick, xs), kind, (WIRE.VEC, xs, None), list(xs), True
    return Clock(tick), kind, (WIRE.CLOCK, None, None), None, True


@settings(max_examples=800)
@given(messages(), idents, idents, st.integers(0, 2**64 - 1))
def test_c_writes_the_bytes_msgspec_writes_or_leaves_it_to_the_codec(
    m: Any, run: str, sender: str, ns: int
) -> None:
    msg, kind, (layout, a, b), body, canonical = m
    header = b"\x97" + msgspec.msgpack.encode((SCHEMA_VERSION, kind, run, sender))[1:]
    out = WIRE.encode(header, msg.tick, layout, a, b, ns)
    if canonical and len(run.encode()) < 256 and len(sender.encode()) < 256:
        assert out is not None, "a canonical message left to the slow path"
    if out is not None:
        assert out == _python_payload(kind, run, sender, msg.tick, body, ns)
    # and whichever path took it, the codec's payload decodes to the message
    if canonical:
        assert codec.decode(codec.encode(msg, run, sender), kind, run, sender) == (
            msg if kind in ("meas", "ref", "clock") else type(msg)(sender, msg.tick, a, b)
        )


_LAYOUTS = dict(codec._WIRE_KINDS)


def _both(payload: bytes, kind: str, run: str, sender: str | None) -> tuple[Any, Any]:
    """(bus._wire's answer, the Python path's: a (message, sent_ns) or the DecodeError)."""
    layout, n, cls = _LAYOUTS[kind]
    prefix = b"\x97" + msgspec.msgpack.encode((SCHEMA_VERSION, kind, run))[1:]
    c = WIRE.decode(payload, layout, n, prefix, sender, cls)
    try:
        py: Any = codec.decode_checked(payload, kind, run, sender)
    except DecodeError as exc:
        py = exc
    return c, py


def _same(c: Any, py: Any) -> None:
    if c is None:
        return
    assert not isinstance(py, DecodeError), f"C accepted what the codec rejects: {py}"
    assert c == py
    for x, y in zip(msgspec.structs.astuple(c[0]), msgspec.structs.astuple(py[0])):  # -0.0 kept
        if isinstance(x, tuple):
            assert [math.copysign(1, v) for v in x] == [math.copysign(1, v) for v in y]


@settings(max_examples=800)
@given(messages(), idents, st.integers(0, 2**64 - 1), st.data())
def test_c_accepts_what_the_codec_accepts_and_returns_the_same(
    m: Any, run: str, ns: int, data: st.DataObject
) -> None:
    msg, kind, _, body, canonical = m
    sender = "r1"
    payload = _python_payload(kind, run, sender, msg.tick, body, ns)
    c, py = _both(payload, kind, run, sender)
    _same(c, py)
    if canonical and not isinstance(py, DecodeError) and len(run.encode()) < 256:
        assert c is not None, "a canonical payload left to the slow path"
    _same(*_both(payload, kind, run, None))  # any sender
    _same(*_both(payload, kind, run, "r2"))  # another sender: never C's
    _same(*_both(payload, kind, run + "x", sender))  # another run
    other = {"meas": "shared", "shared": "cmd", "cmd": "meas", "ref": "clock", "clock": "ref"}[kind]
    _same(*_both(payload, other, run, sender))  # another kind
    # damaged: a byte changed, cut short, something after it
    i = data.draw(st.integers(0, len(payload) - 1))
    flipped = payload[:i] + bytes([data.draw(st.integers(0, 255))]) + payload[i + 1 :]
    for bad in (flipped, payload[:i], payload + b"\x00"):
        _same(*_both(bad, kind, run, sender))


@settings(max_examples=500)
@given(st.binary(max_size=120), st.sampled_from(sorted(_LAYOUTS)))
def test_c_never_accepts_garbage_the_codec_rejects(data: bytes, kind: str) -> None:
    _same(*_both(data, kind, "r", None))
    _same(*_both(b"\x97\x01" + data, kind, "r", None))


def test_the_nodes_payloads_take_the_c_path() -> None:
    """What our senders write (floats from the laws, empty or short telemetry) is canonical."""
    msgs = [
        Measurement("r1", 12, (1.0, 2.0, 0.5, 0.0, -0.0)),
        Shared("r1", 12, (1.0, 2.0, 0.5, 0.0, 0.1), {}),
        Command("r1", 12, (0.1, -0.2), {"s_x": 0.5, "e_theta": -1e-9}),
        Reference(12, (0.0,) * 7),
        Clock(12),
    ]
    for msg in msgs:
        c = codec.canonical(msg.KIND, "ch3-x")
        payload = codec.encode(msg, "ch3-x", "r1")
        got = c.decode(payload, "r1")
        assert got is not None and got[0] == msg
        assert payload == _python_payload(
            msg.KIND, "ch3-x", "r1", msg.tick, msgspec.msgpack.decode(payload)[5], got[1]
        )


def test_bad_arguments_are_errors_not_crashes() -> None:
    with pytest.raises(TypeError):
        WIRE.encode(b"")
    with pytest.raises(TypeError):
        WIRE.decode(b"")
    assert WIRE.encode(b"", -1, 0, "r", (1.0,) * 5) is None  # a negative tick: the codec's
    assert WIRE.decode(b"\x97", 0, 5, b"", None, Measurement) is None
    assert WIRE.decode(b"\x97", 0, 99, b"", None, Measurement) is None


def test_the_longest_canonical_payload_takes_the_c_path() -> None:
    run, sender = "r" * 255, "é" * 127  # (254 bytes)
    telemetry = {f"{i:x}" + "k" * 254: float(i) for i in range(15)}  # 15 keys of 255 bytes
    msg = Command(sender, 2**64 - 1, (1.5, -2.5), telemetry)
    header = b"\x97" + msgspec.msgpack.encode((SCHEMA_VERSION, "cmd", run, sender))[1:]
    out = WIRE.encode(header, msg.tick, WIRE.PAIR, msg.u, telemetry, 2**64 - 1)
    assert out == _python_payload("cmd", run, sender, msg.tick, [list(msg.u), telemetry], 2**64 - 1)
    c, py = _both(out, "cmd", run, sender)
    assert c is not None and c == py == (msg, 2**64 - 1)


@settings(max_examples=200)
@given(
    st.lists(
        st.text(alphabet="abcr0123456789_é", min_size=0, max_size=34), min_size=1, max_size=300
    )
)
def test_strings_kept_between_messages_are_always_the_ones_sent(names: list[str]) -> None:
    """The C keeps short ASCII strings between messages (robot ids, telemetry names): whatever
    the order, collisions and lengths, every message still carries exactly its own."""
    meas, cmd = codec.canonical("meas", "run"), codec.canonical("cmd", "run")
    for i, name in enumerate(names):
        payload = _python_payload("meas", "run", "plant", i, [name, [0.5] * 5], 7)
        got = meas.decode(payload, "plant")
        assert got is not None and got[0].robot == name and type(got[0].robot) is str
        telemetry = {name: 1.0, name + "x": 2.0}
        payload = _python_payload("cmd", "run", "r1", i, [[0.1, 0.2], telemetry], 7)
        got = cmd.decode(payload, "r1")
        assert got is not None and dict(got[0].telemetry) == telemetry
