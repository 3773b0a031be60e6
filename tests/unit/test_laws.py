"""The chapter-3 laws as pure functions."""

from __future__ import annotations

import math
from typing import ClassVar

import pytest

from agents import (
    ControllerCheckError,
    NeighbourState,
    Observation,
    ReferenceMotion,
    ReferenceState,
    RobotState,
    build_law,
    check_controller,
)
from agents.laws import SignConsensus, SmoothConsensus, saturate, sign
from scenarios import load_scenario, shipped_scenarios


def observation(scenario_name: str, robot: str, tick: int = 0) -> Observation:
    s = load_scenario(scenario_name)
    states = {r.id: RobotState(*r.initial, 0.0, 0.0) for r in s.robots}
    nbs = {j: NeighbourState(states[j], tick) for j in s.neighbours[robot]}
    ref = ReferenceState(0.3, -0.2, 0.1, 1.0, 0.05, 0.0, 0.01, tick) if s.is_pinned(robot) else None
    motion = ReferenceMotion(0.1, 1.0, 0.05, 0.0, 0.01, tick)
    return Observation(tick, tick * s.time.dt_s, states[robot], nbs, ref, motion)


@pytest.mark.parametrize("path", shipped_scenarios(), ids=lambda p: p.stem)
def test_every_shipped_controller_conforms(path) -> None:  # type: ignore[no-untyped-def]
    s = load_scenario(path)
    for r in s.robots:
        check_controller(build_law(s, r.id), observation(path.name, r.id))


class _NumpyMemory:
    """A law whose state is a numpy array; ``mutate`` makes it change the state it is given."""

    PARAMS: ClassVar[dict[str, float]] = {}
    uses_reference_motion = False

    def __init__(self, mutate: bool) -> None:
        self.mutate = mutate

    @classmethod
    def build(cls, scenario, robot_id):  # type: ignore[no-untyped-def]
        return cls(False)

    @classmethod
    def check(cls, scenario, robot_id):  # type: ignore[no-untyped-def]
        return []

    def init_state(self, own: RobotState):  # type: ignore[no-untyped-def]
        import numpy as np

        return np.array([own.x_m, own.y_m, math.nan])

    def shared(self, state, own):  # type: ignore[no-untyped-def]
        return {}

    def update(self, state, obs: Observation):  # type: ignore[no-untyped-def]
        from agents import Output

        nxt = state.copy()
        if self.mutate:
            state[0] += 1.0  # the state it was given, changed
        nxt[1] += 1.0
        return nxt, Output((0.0, 0.0), {})


class _Opaque:
    """A state whose equality cannot be told."""

    def __eq__(self, other: object) -> bool:
        raise TypeError("no equality here")

    __hash__ = None  # type: ignore[assignment]


def test_the_checker_compares_numpy_states_and_fails_on_a_change_or_no_comparison() -> None:
    obs = observation("ch3_consensus.toml", "r2")
    check_controller(_NumpyMemory(mutate=False), obs)  # (NaN in the state is its own value)
    with pytest.raises(ControllerCheckError, match="mutated its input state"):
        check_controller(_NumpyMemory(mutate=True), obs)

    class Opaque(_NumpyMemory):
        def init_state(self, own: RobotState):  # type: ignore[no-untyped-def]
            return _Opaque()

        def update(self, state, obs: Observation):  # type: ignore[no-untyped-def]
            from agents import Output

            return state, Output((0.0, 0.0), {})

    with pytest.raises(ControllerCheckError, match="cannot be compared with a copy of itself"):
        check_controller(Opaque(mutate=False), obs)


def test_smooth_consensus_at_formation_tracks_reference_velocity() -> None:
    s = load_scenario("ch3_consensus")
    law = SmoothConsensus.build(s, "r1")
    # every robot exactly at r0 + p_i: s_i = 0, so the front point moves with dr0/dt
    r0 = (1.0, 2.0)
    offs = {r.id: r.offset for r in s.robots}
    theta = 0.3
    own = RobotState(r0[0] + offs["r1"][0], r0[1] + offs["r1"][1], theta, 0.0, 0.0)
    nbs = {
        j: NeighbourState(RobotState(r0[0] + offs[j][0], r0[1] + offs[j][1], 0.0, 0.0, 0.0), 0)
        for j in s.neighbours["r1"]
    }
    ref = ReferenceState(r0[0], r0[1], theta, 1.0, 0.0, 0.0, 0.0, 0)
    motion = ReferenceMotion(theta, 1.0, 0.0, 0.0, 0.0, 0)
    _, out = law.update(None, Observation(0, 0.0, own, nbs, ref, motion))
    assert out.command[0] == pytest.approx(1.0)
    assert out.command[1] == pytest.approx(0.0, abs=1e-12)
    assert out.telemetry["s_x"] == pytest.approx(0.0, abs=1e-12)


def test_sign_consensus_boundary_layer_and_sign() -> None:
    s = load_scenario("ch3_sign")
    pure = SignConsensus.build(s, "r2")
    assert pure._switch(1e-9) == 1.0 and pure._switch(0.0) == 0.0
    layer = SignConsensus(pure.alpha, pure.beta, 0.01, pure.geo)
    assert layer._switch(0.005) == pytest.approx(0.5)
    assert layer._switch(-1.0) == -1.0


def test_helpers() -> None:
    assert saturate(3.0) == 1.0 and saturate(-3.0, 2.0) == -2.0 and saturate(0.25) == 0.25
    assert sign(-2.0) == -1.0 and sign(0.0) == 0.0


def test_smooth_consensus_without_reference_velocity_uses_zero_feedforward() -> None:
    obs = observation("ch3_consensus", "r2")
    law = build_law(load_scenario("ch3_consensus"), "r2")
    _, a = law.update(None, obs)
    from agents.contract import replace

    _, b = law.update(None, replace(obs, motion=None))
    assert a.command != b.command
    assert all(math.isfinite(x) for x in b.command)
