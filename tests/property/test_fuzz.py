"""Bad input everywhere: random payloads to every decoder and random scenarios to the loader;
each gets a clear error or a valid result, never a crash."""

from __future__ import annotations

import msgpack
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.codec import decode
from formation.errors import DecodeError, ScenarioError
from scenarios.loader import build_scenario

KINDS = ("meas", "shared", "cmd", "ref", "clock", "control", "info")
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10, 10**6), st.floats(allow_nan=True), st.text(max_size=8))
values = st.recursive(scalars, lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.text(max_size=6), c, max_size=4)), max_leaves=12)


@settings(max_examples=10_000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.one_of(st.binary(max_size=120), values.map(lambda v: msgpack.packb(v, use_bin_type=True)),
                 st.lists(values, min_size=7, max_size=7).map(lambda v: msgpack.packb([1, *v[1:]], use_bin_type=True))))
def test_decoders_never_crash(payload: bytes) -> None:
    for kind in KINDS:
        try:
            decode(payload, kind, "run", None)
        except DecodeError as exc:
            assert str(exc)


KEYS = ["name", "seed", "time", "robots", "graph", "reference", "controller", "robot", "network", "events", "run", "output",
        "dt_s", "duration_s", "substeps", "edges", "pinned", "id", "initial", "offset", "law", "alpha", "v", "w", "profile",
        "delay", "loss", "model", "backend", "at_s", "kind", "robot", "value"]
trees = st.recursive(
    scalars,
    lambda c: st.one_of(st.lists(c, max_size=4), st.dictionaries(st.sampled_from(KEYS), c, max_size=5)),
    max_leaves=20,
)


@settings(max_examples=10_000, suppress_health_check=[HealthCheck.too_slow], deadline=None)
@given(st.dictionaries(st.sampled_from(KEYS), trees, max_size=8))
def test_scenario_loader_never_crashes(raw: dict) -> None:  # type: ignore[type-arg]
    try:
        build_scenario(raw, "fuzz.toml")
    except ScenarioError as exc:
        assert exc.problems and all(isinstance(p, str) and p for p in exc.problems)
