"""The link model's hashing in C (bus/_mix.c) against its Python (bus/links.py): the same
numbers for every integer, negative and past 64 bits included, so that a run's losses and
delays are the same whichever of them runs; and the links use the C one where it is built."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus import links
from formation import message_path

if links._MIX is None:
    pytest.skip(
        f"bus._mix is not in use here (message path: {message_path.status()})",
        allow_module_level=True,
    )
MIX: Any = links._MIX

anything = st.integers() | st.sampled_from([0, 1, 2**63 - 1, 2**63, 2**64 - 1, 2**64, -1])


@settings(max_examples=3000, deadline=None)
@given(anything)
def test_splitmix64_is_python_s(x: int) -> None:
    assert MIX.splitmix64(x) == links.splitmix64_py(x)


@settings(max_examples=3000, deadline=None)
@given(anything, st.integers(-(2**40), 2**62) | anything, st.integers(0, 40))
def test_uniform01_is_python_s(key: int, tick: int, stream: int) -> None:
    got = MIX.uniform01(key, tick, stream)
    assert got == links.uniform01_py(key, tick, stream) and 0.0 <= got < 1.0


def test_links_draw_with_the_c_one_and_refuse_what_is_not_an_int() -> None:
    assert links.uniform01(5, 7, 1) == links.uniform01_py(5, 7, 1)
    assert links._uniform01 is MIX.uniform01
    with pytest.raises(TypeError, match="an int is needed, not float"):
        MIX.uniform01(1.5, 2, 0)
