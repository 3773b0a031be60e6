"""Chapter-3 distributed consensus formation laws (docs/controllers.md §3), as pure functions.

Model: the front point h_i = (x_i, y_i) of (2.2) is fully actuated,
dh_i/dt = R(theta_i)[v_i; d w_i].
With xi_i = h_i - p_i (p_i the world-fixed pattern offset) the formation is the consensus
xi_i -> r0. The consensus error is s_i = sum_j a_ij (xi_i - xi_j) + b_i (xi_i - r0).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from agents.contract import LawParams, Observation, Output, Stateless
from primitives.geometry import front_point_velocity, velocities_for_front_point
from scenarios.schema import Scenario


def saturate(z: float, limit: float = 1.0) -> float:
    """Clip z to [-limit, limit]."""
    return -limit if z < -limit else (limit if z > limit else z)


def sign(z: float) -> float:
    """Sign with sgn(0) = 0."""
    return 1.0 if z > 0.0 else (-1.0 if z < 0.0 else 0.0)


@dataclass(frozen=True, slots=True)
class _ConsensusGeometry:
    """What a consensus law knows of the formation: its slot and its neighbours' slots."""

    d_m: float
    offset: tuple[float, float]
    neighbour_offsets: Mapping[str, tuple[float, float]]
    pinned: bool
    reference_d_m: float


def _consensus_geometry(scenario: Scenario, robot_id: str) -> _ConsensusGeometry:
    def offset(rid: str) -> tuple[float, float]:
        return scenario.robot(rid).offset or (0.0, 0.0)

    d = LawParams(scenario, robot_id).physical("d_m", 0.0)
    ref_d = scenario.reference.d_m if scenario.reference is not None else d
    return _ConsensusGeometry(
        d_m=d,
        offset=offset(robot_id),
        neighbour_offsets={j: offset(j) for j in scenario.neighbours[robot_id]},
        pinned=scenario.is_pinned(robot_id),
        reference_d_m=ref_d,
    )


def _check_consensus(scenario: Scenario, robot_id: str, model: str = "kinematic") -> list[str]:
    problems = []
    if scenario.reference is None:
        problems.append("a consensus law needs a [reference] (the virtual leader)")
    if scenario.robot(robot_id).model != model:
        drives = "(v, w)" if model == "kinematic" else "wheel torques"
        problems.append(f"this consensus law drives {drives}: model must be {model!r}")
    # (its own slot and its neighbours', the ones it uses: a check per robot stays small)
    missing = [
        j for j in (robot_id, *scenario.neighbours[robot_id]) if scenario.robot(j).offset is None
    ]
    if missing:
        problems.append(f"every robot needs a formation offset; missing for {', '.join(missing)}")
    return problems


def consensus_error(geo: _ConsensusGeometry, obs: Observation) -> tuple[float, float]:
    """s_i from the last-known neighbour states and, if pinned and received, the reference."""
    xi_x = obs.own.x_m - geo.offset[0]
    xi_y = obs.own.y_m - geo.offset[1]
    sx = sy = 0.0
    for j, nb in obs.neighbours.items():
        pj = geo.neighbour_offsets.get(j)
        if pj is None:
            continue
        sx += xi_x - (nb.state.x_m - pj[0])
        sy += xi_y - (nb.state.y_m - pj[1])
    if geo.pinned and obs.reference is not None:
        sx += xi_x - obs.reference.x_m
        sy += xi_y - obs.reference.y_m
    return sx, sy


@dataclass(frozen=True, slots=True)
class SmoothConsensus(Stateless):
    """Law 3.A: u_i = dr0/dt - alpha s_i; exponential at rate alpha * lambda_min(L + B).

    Needs the reference velocity dr0/dt at every robot (``ReferenceMotion``); only pinned
    robots receive r0 itself.
    """

    PARAMS: ClassVar[Mapping[str, Any]] = {"alpha": 1.0}
    uses_reference_motion: ClassVar[bool] = True

    alpha: float
    geo: _ConsensusGeometry

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> SmoothConsensus:
        return cls(
            alpha=LawParams(scenario, robot_id).number("alpha"),
            geo=_consensus_geometry(scenario, robot_id),
        )

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        problems = _check_consensus(scenario, robot_id)
        if LawParams(scenario, robot_id).number("alpha") <= 0:
            problems.append("alpha must be > 0")
        return problems

    def update(self, state: None, obs: Observation) -> tuple[None, Output]:
        sx, sy = consensus_error(self.geo, obs)
        m = obs.motion
        if m is not None:
            rdx, rdy = front_point_velocity(m.theta_rad, m.v_mps, m.w_radps, self.geo.reference_d_m)
        else:
            rdx = rdy = 0.0
        ux = rdx - self.alpha * sx
        uy = rdy - self.alpha * sy
        v, w = velocities_for_front_point(obs.own.theta_rad, ux, uy, self.geo.d_m)
        return None, Output((v, w), {"s_x": sx, "s_y": sy})


@dataclass(frozen=True, slots=True)
class SignConsensus(Stateless):
    """Law 3.B: u_i = -alpha s_i - beta sgn(s_i), with the position-only leader.

    ``epsilon_m`` > 0 replaces sgn(s) by sat(s / epsilon) (boundary layer). Needs
    beta > sup ||dr0/dt||_inf for exact tracking (Cao & Ren 2012).
    """

    PARAMS: ClassVar[Mapping[str, Any]] = {"alpha": 1.0, "beta": 1.5, "epsilon_m": 0.0}
    uses_reference_motion: ClassVar[bool] = False

    alpha: float
    beta: float
    epsilon_m: float
    geo: _ConsensusGeometry

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> SignConsensus:
        p = LawParams(scenario, robot_id)
        return cls(
            alpha=p.number("alpha"),
            beta=p.number("beta"),
            epsilon_m=p.number("epsilon_m"),
            geo=_consensus_geometry(scenario, robot_id),
        )

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        problems = _check_consensus(scenario, robot_id)
        p = LawParams(scenario, robot_id)
        if p.number("alpha") < 0 or p.number("beta") <= 0:
            problems.append("alpha must be >= 0 and beta > 0")
        if p.number("epsilon_m") < 0:
            problems.append("epsilon_m must be >= 0 (0 is the pure sign)")
        return problems

    def _switch(self, s: float) -> float:
        if self.epsilon_m > 0.0:
            return saturate(s / self.epsilon_m)
        return sign(s)

    def update(self, state: None, obs: Observation) -> tuple[None, Output]:
        sx, sy = consensus_error(self.geo, obs)
        ux = -self.alpha * sx - self.beta * self._switch(sx)
        uy = -self.alpha * sy - self.beta * self._switch(sy)
        v, w = velocities_for_front_point(obs.own.theta_rad, ux, uy, self.geo.d_m)
        return None, Output((v, w), {"s_x": sx, "s_y": sy})


@dataclass(frozen=True, slots=True)
class LinearConsensus(Stateless):
    """Linear consensus of single integrators, for validation against theory:
    u_i = -gain (sum_j (x_i - x_j) + b_i (x_i - r0)), with the pattern offsets p_i subtracted
    when the scenario gives them. Under the ``drop`` policy a missing neighbour's term is dropped.
    """

    PARAMS: ClassVar[Mapping[str, Any]] = {"gain": 1.0}
    uses_reference_motion: ClassVar[bool] = False

    gain: float
    geo: _ConsensusGeometry

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> LinearConsensus:
        return cls(
            LawParams(scenario, robot_id).number("gain"), _consensus_geometry(scenario, robot_id)
        )

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        problems = []
        if scenario.robot(robot_id).model != "single_integrator":
            problems.append(
                "LinearConsensus drives single integrators: model must be 'single_integrator'"
            )
        if LawParams(scenario, robot_id).number("gain") <= 0:
            problems.append("gain must be > 0")
        return problems

    def update(self, state: None, obs: Observation) -> tuple[None, Output]:
        sx, sy = consensus_error(self.geo, obs)
        return None, Output((-self.gain * sx, -self.gain * sy), {"s_x": sx, "s_y": sy})
