"""Bad input everywhere: random payloads to every decoder and random scenarios to the loader;
each gets a clear error or a valid result, never a crash.

Examples: 3,000 random payloads and 3,000 random scenarios (5,000 near-valid mutants for the
decoders' agreement, which are cheap to draw). Hypothesis takes 6-16 ms to draw one of the
nested random inputs on this machine (the code under test about 0.1 ms): at 10,000 each, the
two broad tests were 4.5 of the suite's 11 minutes."""

from __future__ import annotations

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus import Decoder, decode, decode_checked
from primitives import DecodeError, ScenarioError
from scenarios import build_scenario

KINDS = ("meas", "shared", "cmd", "ref", "clock", "control", "info")
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-10, 10**6),
    st.floats(allow_nan=True),
    st.text(max_size=8),
)
values = st.recursive(
    scalars,
    lambda c: st.one_of(
        st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=3_000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(
    st.one_of(
        st.binary(max_size=120),
        values.map(lambda v: msgpack.packb(v, use_bin_type=True)),
        st.lists(values, min_size=7, max_size=7).map(
            lambda v: msgpack.packb([1, *v[1:]], use_bin_type=True)
        ),
    )
)
def test_decoders_never_crash(payload: bytes) -> None:
    for kind in KINDS:
        try:
            decode(payload, kind, "run", None)
        except DecodeError as exc:
            assert str(exc)


def _templates() -> dict[str, list]:  # type: ignore[type-arg]
    v5 = [0.5, -1.0, 2.0, 0.0, 3.25]
    return {
        "meas": [1, "meas", "run", "plant", 4, ["r1", v5], 17],
        "shared": [1, "shared", "run", "r1", 4, [v5, {"z": 1.5}], 17],
        "cmd": [1, "cmd", "run", "r1", 4, [[0.1, 0.2], {"s_x": 0.0, "s_y": 2.0}], 17],
        "ref": [1, "ref", "run", "reference", 4, [*v5, 0.5, 0.25], 17],
        "clock": [1, "clock", "run", "plant", 4, None, 17],
    }


def _mutate(obj: object, path: list[int], value: object) -> object:
    """obj with the element at ``path`` (indices into nested lists / dict items) replaced."""
    if not path:
        return value
    if isinstance(obj, list) and obj:
        i = path[0] % (len(obj) + 1)
        if i == len(obj):  # one element more
            return [*obj, value]
        return [*obj[:i], _mutate(obj[i], path[1:], value), *obj[i + 1 :]]
    if isinstance(obj, dict) and obj:
        k = sorted(obj)[path[0] % len(obj)]
        return {**obj, k: _mutate(obj[k], path[1:], value)}
    return value


mutants = st.tuples(
    st.sampled_from(sorted(_templates())),
    st.lists(st.integers(0, 8), max_size=4),
    st.one_of(
        scalars,
        st.lists(scalars, max_size=6),
        st.sampled_from([2**63, 2**64 - 1, -(2**63), 1e308, -0.0]),
    ),
    st.sampled_from([None, "r1", "plant", "reference"]),
    st.booleans(),
)


@settings(max_examples=5_000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(mutants)
def test_fast_and_checked_decoders_agree(case: tuple) -> None:  # type: ignore[type-arg]
    """The fast decoder (bus._wire, where it is built) and the checked one accept the same
    payloads, with equal results."""
    kind, path, value, sender, keep = case
    obj = _templates()[kind] if keep else _mutate(_templates()[kind], path, value)
    payload = msgpack.packb(obj, use_bin_type=True)
    for want in (kind, "shared", "cmd"):
        try:
            slow = decode_checked(payload, want, "run", sender)
        except DecodeError:
            slow = None
        try:
            fast = Decoder(want, "run", sender).decode(payload)
        except DecodeError:
            fast = None
        assert fast == slow, (obj, want, sender)


KEYS = [
    "name",
    "seed",
    "time",
    "robots",
    "graph",
    "reference",
    "controller",
    "robot",
    "network",
    "events",
    "run",
    "output",
    "dt_s",
    "duration_s",
    "substeps",
    "edges",
    "pinned",
    "id",
    "initial",
    "offset",
    "law",
    "alpha",
    "v",
    "w",
    "profile",
    "delay",
    "loss",
    "model",
    "backend",
    "at_s",
    "kind",
    "robot",
    "value",
]
trees = st.recursive(
    scalars,
    lambda c: st.one_of(
        st.lists(c, max_size=4), st.dictionaries(st.sampled_from(KEYS), c, max_size=5)
    ),
    max_leaves=20,
)


@settings(max_examples=3_000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.dictionaries(st.sampled_from(KEYS), trees, max_size=8))
def test_scenario_loader_never_crashes(raw: dict) -> None:  # type: ignore[type-arg]
    try:
        build_scenario(raw, "fuzz.toml")
    except ScenarioError as exc:
        assert exc.problems and all(isinstance(p, str) and p for p in exc.problems)
