"""Codec round trips (hypothesis) and rejection of everything malformed."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import Clock, Command, Control, Info, Measurement, Reference, Shared, decode, encode
from primitives import DecodeError

finite = st.floats(allow_nan=False, allow_infinity=False)
ticks = st.integers(0, 2**40)
ident = st.text(st.characters(whitelist_categories=("Ll", "Nd")), min_size=1, max_size=8)
names = st.dictionaries(st.text(min_size=1, max_size=10), finite, max_size=8)


@settings(max_examples=300)
@given(ident, ticks, st.tuples(*[finite] * 5))
def test_measurement_round_trip(robot: str, k: int, s: tuple[float, ...]) -> None:
    msg = Measurement(robot, k, s)
    out = decode(encode(msg, "run1", "plant"), Measurement.KIND, "run1", "plant")
    assert out == msg
    assert all(
        math.copysign(1, a) == math.copysign(1, b) for a, b in zip(out.state, s)
    )  # -0.0 kept


@settings(max_examples=300)
@given(ident, ticks, st.tuples(*[finite] * 5), names)
def test_shared_round_trip(
    robot: str, k: int, s: tuple[float, ...], extra: dict[str, float]
) -> None:
    msg = Shared(robot, k, s, extra)
    assert decode(encode(msg, "r", robot), Shared.KIND, "r", robot) == msg


@settings(max_examples=300)
@given(ident, ticks, st.tuples(finite, finite), names)
def test_command_round_trip(
    robot: str, k: int, u: tuple[float, ...], tel: dict[str, float]
) -> None:
    msg = Command(robot, k, u, tel)
    assert decode(encode(msg, "r", robot), Command.KIND, "r", robot) == msg


@given(ticks, st.tuples(*[finite] * 7))
def test_reference_clock_control_round_trip(k: int, s: tuple[float, ...]) -> None:
    assert decode(
        encode(Reference(k, s), "r", "reference"), Reference.KIND, "r", "reference"
    ) == Reference(k, s)
    assert decode(encode(Clock(k), "r", "plant"), Clock.KIND, "r", "plant") == Clock(k)
    c = Control(k, "abort", "why")
    assert decode(encode(c, "r", "plant"), Control.KIND, "r", "plant") == c


@given(ident, ticks, st.tuples(*[finite] * 7), names)
def test_every_kind_is_written_as_msgpack_writes_its_envelope(
    who: str, k: int, s: tuple[float, ...], extra: dict[str, float]
) -> None:
    """Encoded by msgspec or by msgpack, a payload is the bytes msgpack's Packer writes for the
    envelope [schema, kind, run, sender, tick, body, sent_ns] (floats as doubles)."""
    msgs = [
        Measurement(who, k, s[:5]),
        Shared(who, k, s[:5], extra),
        Command(who, k, s[:2], extra),
        Reference(k, s),
        Clock(k),
        Control(k, "end", ""),
        Info("agent", who, {"n": 1}),
    ]
    for msg in msgs:
        payload = encode(msg, "run", who)
        envelope = msgpack.unpackb(payload)
        assert envelope[:5] == [1, msg.KIND, "run", who, getattr(msg, "tick", 0)]
        assert msgpack.Packer(use_bin_type=True).pack(envelope) == payload, msg


@settings(max_examples=200)
@given(
    ident,
    ticks,
    st.lists(st.integers(-1000, 1000) | finite, min_size=5, max_size=5),
    st.dictionaries(st.text(min_size=1, max_size=5), st.integers(-9, 9) | finite, max_size=4),
)
def test_numbers_go_out_as_doubles_whatever_their_type(
    who: str, k: int, s: list[float], tel: dict[str, float]
) -> None:
    """States, commands and telemetry may come from a law as ints, lists, numpy numbers or other
    mappings: the payload is the one of their float values, doubles on the wire."""
    from types import MappingProxyType

    import numpy as np

    floats, named = tuple(map(float, s)), {key: float(v) for key, v in tel.items()}

    def body(msg: object) -> list[object]:
        envelope = msgpack.unpackb(encode(msg, "run", who))  # type: ignore[arg-type]
        return envelope[:6]  # (not sent_ns: the time of the encoding)

    for state in (tuple(s), list(s), tuple(np.float64(x) for x in s), np.array(floats)):
        for extra in (tel, MappingProxyType(tel), named):
            got = [
                body(Measurement(who, k, state)),
                body(Shared(who, k, state, extra)),  # type: ignore[arg-type]
                body(Command(who, k, state[:2], extra)),
                body(Reference(k, tuple(state) + (0, 1))),
            ]  # type: ignore[arg-type]
            assert got == [
                body(Measurement(who, k, floats)),
                body(Shared(who, k, floats, named)),
                body(Command(who, k, floats[:2], named)),
                body(Reference(k, floats + (0.0, 1.0))),
            ]
            raw = msgpack.unpackb(encode(Shared(who, k, state, extra), "run", who))[5]  # type: ignore[arg-type]
            assert all(type(x) is float for x in raw[0]) and all(
                type(v) is float for v in raw[1].values()
            )


def good() -> bytes:
    return encode(Command("r1", 3, (1.0, 2.0), {"e": 0.5}), "run", "r1")


@pytest.mark.parametrize(
    ("payload", "category"),
    [
        (b"\xc1garbage", "malformed"),
        (msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0, 2.0], {}]]), "malformed"),
        (msgpack.packb([2, "cmd", "run", "r1", 3, [[1.0, 2.0], {}], 0]), "wrong_schema"),
        (msgpack.packb([1, "meas", "run", "r1", 3, [[1.0, 2.0], {}], 0]), "wrong_kind"),
        (msgpack.packb([1, "cmd", "other", "r1", 3, [[1.0, 2.0], {}], 0]), "wrong_run"),
        (msgpack.packb([1, "cmd", "run", "r2", 3, [[1.0, 2.0], {}], 0]), "wrong_sender"),
        (msgpack.packb([1, "cmd", "run", "r1", -1, [[1.0, 2.0], {}], 0]), "malformed"),
        (msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0, float("nan")], {}], 0]), "refused"),
        (msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0, float("inf")], {}], 0]), "refused"),
        (msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0], {}], 0]), "refused"),
        (msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0, "x"], {}], 0]), "refused"),
        (
            msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0, 2.0], {"e": float("nan")}], 0]),
            "refused",
        ),
        (msgpack.packb([1, "cmd", "run", "r1", True, [[1.0, 2.0], {}], 0]), "malformed"),
        (msgpack.packb([1, "cmd", "run", "r1", 3, [[1.0, 2.0], {}], 1.5]), "malformed"),
    ],
)
def test_bad_payloads_are_rejected_with_a_category(payload: bytes, category: str) -> None:
    assert decode(good(), Command.KIND, "run", "r1").tick == 3
    with pytest.raises(DecodeError) as info:
        decode(payload, Command.KIND, "run", "r1")
    assert info.value.category == category


@settings(max_examples=1000)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash(data: bytes) -> None:
    for kind in ("meas", "shared", "cmd", "ref", "clock", "control", "info"):
        try:
            decode(data, kind, "run", None)
        except DecodeError:
            pass


def test_latency_figures_are_numpys_within_the_histogram_s_resolution() -> None:
    import random

    import numpy as np

    from bus.codec import latency_summary
    from primitives import Histogram

    rng = random.Random(3)
    for n in (1, 2, 3, 10, 99, 1000):
        xs = [rng.randrange(10_000, 10_000_000) for _ in range(n)]
        h = Histogram()
        for x in xs:
            h.add(x)
        got = latency_summary({"k": h})["k"]
        a = np.asarray(xs, dtype=np.float64) / 1e6
        assert got["n"] == n and got["max"] == a.max()
        # within a bin (6.25 %) of numpy's, and of the values either side of the rank
        for q in (50, 99):
            lo, hi = np.percentile(a, q, method="lower"), np.percentile(a, q, method="higher")
            assert lo * (1 - 0.0625) <= got[f"p{q}"] <= hi * (1 + 0.0625), (n, q)
