"""A control law of your own: consensus formation with integral action (docs/writing-a-law.md).

u_i = dr0/dt - alpha s_i - k_i z_i, with z_i the integral of the consensus error s_i
(docs/controllers.md §3 defines s_i). The integral is the law's memory: it is kept in the
state the law returns, never in the object or a global, so every layout gives the same run.

Named in a scenario as ``law = "my_laws:IntegralConsensus"``; this file stands beside the
scenario (examples/integral_consensus.toml), which is where the project looks for it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from agents import LawParams, Observation, Output, RobotState
from primitives import front_point_velocity, velocities_for_front_point
from scenarios import Scenario


@dataclass(frozen=True)
class IntegralConsensus:
    # parameter -> default (None: the scenario must give it); the loader checks names and types
    PARAMS: ClassVar[Mapping[str, Any]] = {"alpha": 1.0, "k_i": 0.2}
    # the reference's planned motion (dr0/dt) reaches every robot as obs.motion
    uses_reference_motion: ClassVar[bool] = True

    alpha: float
    k_i: float
    dt_s: float
    d_m: float
    reference_d_m: float
    offset: tuple[float, float]
    neighbour_offsets: Mapping[str, tuple[float, float]]
    pinned: bool

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> IntegralConsensus:
        """Everything the law needs, read once: its parameters, its slot, its neighbours'."""
        p = LawParams(scenario, robot_id)
        slot = {j: scenario.robot(j).offset or (0.0, 0.0) for j in scenario.neighbours[robot_id]}
        return cls(
            alpha=p.number("alpha"),
            k_i=p.number("k_i"),
            dt_s=scenario.time.dt_s,
            d_m=p.physical("d_m"),
            reference_d_m=scenario.reference.d_m if scenario.reference else p.physical("d_m"),
            offset=scenario.robot(robot_id).offset or (0.0, 0.0),
            neighbour_offsets=slot,
            pinned=scenario.is_pinned(robot_id),
        )

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        """What is wrong with this robot's parameters in this scenario (one phrase each)."""
        p = LawParams(scenario, robot_id)
        problems = []
        if p.number("alpha") <= 0:
            problems.append("alpha must be > 0")
        if p.number("k_i") < 0:
            problems.append("k_i must be >= 0")
        if scenario.reference is None:
            problems.append("IntegralConsensus follows a [reference]")
        if scenario.robot(robot_id).model != "kinematic":
            problems.append("IntegralConsensus drives (v, w): the model must be 'kinematic'")
        if any(r.offset is None for r in scenario.robots):
            problems.append("every robot needs its formation offset")
        return problems

    def init_state(self, own: RobotState) -> tuple[float, float]:
        return (0.0, 0.0)  # the integral of s_i, zero at the start

    def shared(self, state: tuple[float, float], own: RobotState) -> Mapping[str, float]:
        return {}  # nothing but the robot's state goes to the neighbours

    def update(
        self, state: tuple[float, float], obs: Observation
    ) -> tuple[tuple[float, float], Output]:
        xi_x, xi_y = obs.own.x_m - self.offset[0], obs.own.y_m - self.offset[1]
        sx = sy = 0.0
        for j, nb in obs.neighbours.items():  # the newest state received from each neighbour
            px, py = self.neighbour_offsets[j]
            sx += xi_x - (nb.state.x_m - px)
            sy += xi_y - (nb.state.y_m - py)
        if self.pinned and obs.reference is not None:
            sx += xi_x - obs.reference.x_m
            sy += xi_y - obs.reference.y_m
        zx, zy = state
        rdx = rdy = 0.0
        if obs.motion is not None:
            m = obs.motion
            rdx, rdy = front_point_velocity(m.theta_rad, m.v_mps, m.w_radps, self.reference_d_m)
        ux = rdx - self.alpha * sx - self.k_i * zx
        uy = rdy - self.alpha * sy - self.k_i * zy
        v, w = velocities_for_front_point(obs.own.theta_rad, ux, uy, self.d_m)
        new_state = (zx + self.dt_s * sx, zy + self.dt_s * sy)  # a new value, not a mutation
        return new_state, Output((v, w), {"s_x": sx, "s_y": sy, "z_x": zx, "z_y": zy})
