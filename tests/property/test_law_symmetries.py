"""Symmetries of the consensus laws: a rigid motion of the world moves the commands with it.

Law 3.A: translating every robot, the reference and (since p_i is world-fixed) nothing else
leaves (v, w) unchanged. Rotating the whole world (positions, headings, pattern, reference)
by phi leaves (v, w) unchanged too, since v and w are body-frame quantities.
"""

from __future__ import annotations

import math

from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agents import NeighbourState, Observation, ReferenceMotion, ReferenceState, RobotState
from agents.laws import SignConsensus, SmoothConsensus, _ConsensusGeometry, consensus_error

coord = st.floats(-10, 10, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


def rot(phi: float, x: float, y: float) -> tuple[float, float]:
    return math.cos(phi) * x - math.sin(phi) * y, math.sin(phi) * x + math.cos(phi) * y


def world(data: st.DataObject) -> tuple[_ConsensusGeometry, Observation]:
    n = data.draw(st.integers(0, 4))
    own = RobotState(data.draw(coord), data.draw(coord), data.draw(angle), 0.0, 0.0)
    offs = {f"n{i}": (data.draw(coord), data.draw(coord)) for i in range(n)}
    nbs = {
        j: NeighbourState(
            RobotState(data.draw(coord), data.draw(coord), data.draw(angle), 0.0, 0.0), 0
        )
        for j in offs
    }
    th0 = data.draw(angle)
    ref = ReferenceState(
        data.draw(coord), data.draw(coord), th0, data.draw(coord), data.draw(coord), 0.0, 0.0, 0
    )
    motion = ReferenceMotion(th0, ref.v_mps, ref.w_radps, 0.0, 0.0, 0)
    geo = _ConsensusGeometry(
        0.2, (data.draw(coord), data.draw(coord)), offs, data.draw(st.booleans()), 0.2
    )
    return geo, Observation(0, 0.0, own, nbs, ref, motion)


def moved(
    geo: _ConsensusGeometry, obs: Observation, phi: float, dx: float, dy: float
) -> tuple[_ConsensusGeometry, Observation]:
    def pose(s: RobotState) -> RobotState:
        x, y = rot(phi, s.x_m, s.y_m)
        return RobotState(x + dx, y + dy, s.theta_rad + phi, s.v_mps, s.w_radps)

    r = obs.reference
    assert r is not None and obs.motion is not None
    rx, ry = rot(phi, r.x_m, r.y_m)
    ref = ReferenceState(rx + dx, ry + dy, r.theta_rad + phi, r.v_mps, r.w_radps, 0.0, 0.0, 0)
    motion = ReferenceMotion(
        obs.motion.theta_rad + phi, obs.motion.v_mps, obs.motion.w_radps, 0.0, 0.0, 0
    )
    geo2 = _ConsensusGeometry(
        geo.d_m,
        rot(phi, *geo.offset),
        {j: rot(phi, *p) for j, p in geo.neighbour_offsets.items()},
        geo.pinned,
        geo.reference_d_m,
    )
    nbs = {j: NeighbourState(pose(nb.state), 0) for j, nb in obs.neighbours.items()}
    return geo2, Observation(0, 0.0, pose(obs.own), nbs, ref, motion)


def close(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return all(math.isclose(x, y, rel_tol=1e-7, abs_tol=1e-6) for x, y in zip(a, b))


@settings(max_examples=200, deadline=None)
@given(st.data(), angle, coord, coord)
def test_smooth_consensus_is_invariant_under_rigid_motions(
    data: st.DataObject, phi: float, dx: float, dy: float
) -> None:
    geo, obs = world(data)
    alpha = data.draw(st.floats(0.1, 5))
    a = SmoothConsensus(alpha, geo).update(None, obs)[1].command
    # the pattern rotates with the world; the translation moves r0 with the robots
    geo2, obs2 = moved(geo, obs, phi, dx, dy)
    b = SmoothConsensus(alpha, geo2).update(None, obs2)[1].command
    assert close(a, b), (a, b)


@settings(max_examples=100, deadline=None)
@given(st.data())
def test_smooth_consensus_feels_a_move_of_one_robot(data: st.DataObject) -> None:
    geo, obs = world(data)
    if not obs.neighbours and not geo.pinned:
        return
    from agents.contract import replace

    a = SmoothConsensus(1.0, geo).update(None, obs)[1].command
    shifted = replace(obs, own=replace(obs.own, x_m=obs.own.x_m + 0.5))
    b = SmoothConsensus(1.0, geo).update(None, shifted)[1].command
    assert not close(a, b)  # the symmetry test above would pass for a law that ignores positions


@settings(max_examples=200, deadline=None)
@given(st.data(), angle)
def test_sign_consensus_commutes_with_quarter_turns(data: st.DataObject, k: float) -> None:
    # sgn is componentwise, so only rotations by multiples of pi/2 are symmetries of 3.B
    phi = math.pi / 2 * round(2 * k / math.pi)
    geo, obs = world(data)
    # sgn is discontinuous at 0, and a rotation in floating point turns an exact 0 into
    # 1e-16: the symmetry holds away from that measure-zero set only
    sx, sy = consensus_error(geo, obs)
    assume(min(abs(sx), abs(sy)) > 1e-6)
    law = SignConsensus(1.0, 1.5, 0.0, geo)
    a = law.update(None, obs)[1].command
    geo2, obs2 = moved(geo, obs, phi, 0.0, 0.0)
    b = SignConsensus(1.0, 1.5, 0.0, geo2).update(None, obs2)[1].command
    assert close(a, b), (a, b)
