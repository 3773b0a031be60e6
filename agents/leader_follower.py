"""Chapter 2: leader-follower formation by backstepping (docs/controllers.md §2).

Robot j follows its leader i (a robot of the plant, or another follower) at the desired
separation L^d and bearing psi^d, measured from the leader's axle midpoint to the follower's
front point, the bearing from the leader's heading (psi = pi: directly behind). The leader's
pose and velocities come from its shared state: its measured (v, w), as Assumption 2.1 says.

Laws:
- ``NaiveBackstepping`` (2.16): the leader's heading as reference; a persistent error while
  the leader turns unless L^d cos psi^d = d.
- ``Backstepping`` (2.25): the follower's own reference heading theta^d_j, integrated by the
  auxiliary law so the desired point is a feasible front-point trajectory; errors -> 0.
- ``BioBackstepping``: (2.25) with shunting neurons on x_bar and sin(theta_je) (provable,
  zero initial command when the leader starts at rest).
- ``Bio3Backstepping``: the whole angular feedback through one neuron (smooth, no proof).
- ``VelocityProfile``: the open-loop leader, (v(t), w(t)) from two profiles.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Self

from agents.contract import LawParams, Observation, Output, RobotState, Stateless
from agents.neuro import Shunting
from primitives.geometry import wrap_angle
from primitives.profiles import PROFILE, Profile
from scenarios.schema import Scenario


@dataclass(frozen=True, slots=True)
class Errors:
    """Tracking errors of the follower (2.12), in its body frame, and related geometry."""

    x_je: float
    y_je: float
    theta_ij: float
    L: float
    psi: float
    ex_world: float
    ey_world: float


def formation_errors(
    leader: RobotState, own: RobotState, L_d: float, psi_d: float, d: float
) -> Errors:
    """(2.3)-(2.8), (2.12): desired point, actual separation and bearing, body-frame errors."""
    ti = leader.theta_rad
    ci, si = math.cos(ti), math.sin(ti)
    xd = leader.x_m - d * ci + L_d * math.cos(psi_d + ti)
    yd = leader.y_m - d * si + L_d * math.sin(psi_d + ti)
    dx, dy = xd - own.x_m, yd - own.y_m
    cj, sj = math.cos(own.theta_rad), math.sin(own.theta_rad)
    lx = leader.x_m - own.x_m - d * ci
    ly = leader.y_m - own.y_m - d * si
    L = math.hypot(lx, ly)
    psi = wrap_angle(math.atan2(ly, lx) - ti + math.pi)
    return Errors(
        cj * dx + sj * dy, -sj * dx + cj * dy, wrap_angle(ti - own.theta_rad), L, psi, dx, dy
    )


def auxiliary_rates(
    leader: RobotState, theta_d: float, L_d: float, psi_d: float, d: float
) -> tuple[float, float]:
    """(v^d_j, w^d_j) of the auxiliary law (§2.4), from the leader's velocities and theta^d_j."""
    a = leader.v_mps - L_d * leader.w_radps * math.sin(psi_d)
    b = L_d * leader.w_radps * math.cos(psi_d)
    phi = theta_d - leader.theta_rad
    c, s = math.cos(phi), math.sin(phi)
    return a * c + b * s, (-a * s + b * c) / d


def integrate_theta_d(
    leader: RobotState, theta_d: float, L_d: float, psi_d: float, d: float, h: float
) -> float:
    """theta^d_j after h seconds: RK4 of d(theta^d)/dt = w^d_j with the leader's (v, w) held
    over the step and its heading advancing at w (the leader's motion under the hold)."""

    def rate(t: float, th: float) -> float:
        moved = RobotState(
            leader.x_m,
            leader.y_m,
            leader.theta_rad + leader.w_radps * t,
            leader.v_mps,
            leader.w_radps,
        )
        return auxiliary_rates(moved, th, L_d, psi_d, d)[1]

    k1 = rate(0.0, theta_d)
    k2 = rate(0.5 * h, theta_d + 0.5 * h * k1)
    k3 = rate(0.5 * h, theta_d + 0.5 * h * k2)
    k4 = rate(h, theta_d + h * k3)
    return theta_d + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


FOLLOWER_PARAMS: Mapping[str, Any] = {
    "leader": None,
    "L_d_m": None,
    "psi_d_rad": None,
    "k1": 1.0,
    "k2": 4.0,
    "k3": 2.0,
}
NEURON_PARAMS: Mapping[str, Any] = {"A": 5.0, "B": 5.0, "D": 5.0}


def _check_follower(scenario: Scenario, robot_id: str) -> list[str]:
    p = LawParams(scenario, robot_id)
    problems = []
    leader = p.text("leader")
    if leader not in scenario.ids:
        problems.append(f"leader {leader!r} is not a robot of this scenario")
    elif leader == robot_id:
        problems.append("a robot cannot follow itself")
    elif leader not in scenario.neighbours[robot_id]:
        problems.append(f"leader {leader!r} is not a graph neighbour of {robot_id} (add the edge)")
    if scenario.robot(robot_id).model != "kinematic":
        problems.append("a kinematic leader-follower law drives (v, w): model must be 'kinematic'")
    if p.number("L_d_m") <= 0:
        problems.append("L_d_m must be > 0")
    for k in ("k1", "k2", "k3"):
        if p.number(k) <= 0:
            problems.append(f"{k} must be > 0")
    for k in ("A", "B", "D"):
        if k in p.values and p.number(k) <= 0:
            problems.append(f"{k} must be > 0")
    return problems


@dataclass(frozen=True, slots=True)
class _Follower:
    """What every follower law holds: its leader, the desired offset, d, gains and dt."""

    PARAMS: ClassVar[Mapping[str, Any]] = FOLLOWER_PARAMS
    uses_reference_motion: ClassVar[bool] = False

    leader: str
    L_d: float
    psi_d: float
    d: float
    k1: float
    k2: float
    k3: float
    dt: float

    @classmethod
    def _args(cls, scenario: Scenario, robot_id: str) -> dict[str, Any]:
        p = LawParams(scenario, robot_id)
        return {
            "leader": p.text("leader"),
            "L_d": p.number("L_d_m"),
            "psi_d": p.number("psi_d_rad"),
            "d": p.physical("d_m"),
            "k1": p.number("k1"),
            "k2": p.number("k2"),
            "k3": p.number("k3"),
            "dt": scenario.time.dt_s,
        }

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> Any:
        return cls(**cls._args(scenario, robot_id))

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        return _check_follower(scenario, robot_id)

    def shared(self, state: Any, own: RobotState) -> Mapping[str, float]:
        return {}

    def _leader(self, obs: Observation) -> RobotState | None:
        nb = obs.neighbours.get(self.leader)
        return None if nb is None else nb.state


def _telemetry(e: Errors, L_d: float, psi_d: float, **extra: float) -> dict[str, float]:
    return {
        "e_x": e.x_je,
        "e_y": e.y_je,
        "e_norm": math.hypot(e.x_je, e.y_je),
        "L_err": e.L - L_d,
        "psi_err": wrap_angle(e.psi - psi_d),
        **extra,
    }


@dataclass(frozen=True, slots=True)
class NaiveBackstepping(_Follower):
    """(2.16): theta^d_j = theta_i, so w^d_j = w_i (Kanayama form, exact feed-forward)."""

    def init_state(self, own: RobotState) -> None:
        return None

    def update(self, state: None, obs: Observation) -> tuple[None, Output]:
        ld = self._leader(obs)
        if ld is None:
            return None, Output((0.0, 0.0), {})
        e = formation_errors(ld, obs.own, self.L_d, self.psi_d, self.d)
        th = e.theta_ij
        v = (
            ld.v_mps * math.cos(th)
            - self.L_d * ld.w_radps * math.sin(self.psi_d + th)
            + self.k1 * e.x_je
        )
        w = ld.w_radps + self.k2 * ld.v_mps * e.y_je + self.k3 * math.sin(th)
        return None, Output(
            (v, w),
            _telemetry(e, self.L_d, self.psi_d, e_theta=th, theta_d=ld.theta_rad, w_d=ld.w_radps),
        )


@dataclass(frozen=True, slots=True)
class AuxState:
    """The follower's reference heading theta^d_j (None until the leader is first heard)
    and, for the bio-inspired laws, the neuron states."""

    theta_d: float | None = None
    V_x: float = 0.0
    V_theta: float = 0.0


@dataclass(frozen=True, slots=True)
class Backstepping(_Follower):
    """(2.25): Kanayama law on the feasible reference of the auxiliary angular-velocity law."""

    def init_state(self, own: RobotState) -> AuxState:
        return AuxState()

    def _errors(
        self, st: AuxState, ld: RobotState, own: RobotState
    ) -> tuple[float, Errors, float, float, float, float, float]:
        theta_d = ld.theta_rad if st.theta_d is None else st.theta_d  # theta^d_j(0) = theta_i(0)
        e = formation_errors(ld, own, self.L_d, self.psi_d, self.d)
        v_d, w_d = auxiliary_rates(ld, theta_d, self.L_d, self.psi_d, self.d)
        th = wrap_angle(theta_d - own.theta_rad)
        x_bar = e.x_je - self.d * (math.cos(th) - 1.0)
        y_bar = e.y_je - self.d * math.sin(th)
        return theta_d, e, v_d, w_d, th, x_bar, y_bar

    def _aux_telemetry(
        self,
        e: Errors,
        th: float,
        theta_d: float,
        v_d: float,
        w_d: float,
        x_bar: float,
        y_bar: float,
        **extra: float,
    ) -> dict[str, float]:
        return _telemetry(
            e,
            self.L_d,
            self.psi_d,
            e_theta=th,
            theta_d=theta_d,
            v_d=v_d,
            w_d=w_d,
            x_bar=x_bar,
            y_bar=y_bar,
            **extra,
        )

    def update(self, state: AuxState, obs: Observation) -> tuple[AuxState, Output]:
        ld = self._leader(obs)
        if ld is None:
            return state, Output((0.0, 0.0), {})
        theta_d, e, v_d, w_d, th, x_bar, y_bar = self._errors(state, ld, obs.own)
        v = v_d * math.cos(th) + self.k1 * x_bar
        w = w_d + self.k2 * v_d * y_bar + self.k3 * math.sin(th)
        nxt = AuxState(integrate_theta_d(ld, theta_d, self.L_d, self.psi_d, self.d, self.dt))
        return nxt, Output((v, w), self._aux_telemetry(e, th, theta_d, v_d, w_d, x_bar, y_bar))


@dataclass(frozen=True, slots=True)
class BioBackstepping(Backstepping):
    """(2.25) with shunting neurons on x_bar and sin(theta_je), zero initial state (§2.6)."""

    PARAMS: ClassVar[Mapping[str, Any]] = {**FOLLOWER_PARAMS, **NEURON_PARAMS}
    neuron: Shunting = Shunting(5.0, 5.0, 5.0)  # noqa: RUF009 - frozen: one shared default is safe

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> Self:
        p = LawParams(scenario, robot_id)
        return cls(
            **cls._args(scenario, robot_id),
            neuron=Shunting(p.number("A"), p.number("B"), p.number("D")),
        )

    def _inputs(self, v_d: float, y_bar: float, th: float, x_bar: float) -> tuple[float, float]:
        return x_bar, math.sin(th)

    def _angular(self, w_d: float, v_d: float, y_bar: float, V_theta: float) -> float:
        return w_d + self.k2 * v_d * y_bar + self.k3 * V_theta

    def update(self, state: AuxState, obs: Observation) -> tuple[AuxState, Output]:
        ld = self._leader(obs)
        if ld is None:
            return state, Output((0.0, 0.0), {})
        theta_d, e, v_d, w_d, th, x_bar, y_bar = self._errors(state, ld, obs.own)
        v = v_d * math.cos(th) + self.k1 * state.V_x
        w = self._angular(w_d, v_d, y_bar, state.V_theta)
        in_x, in_theta = self._inputs(v_d, y_bar, th, x_bar)
        nxt = AuxState(
            integrate_theta_d(ld, theta_d, self.L_d, self.psi_d, self.d, self.dt),
            self.neuron.step(state.V_x, in_x, self.dt),
            self.neuron.step(state.V_theta, in_theta, self.dt),
        )
        tel = self._aux_telemetry(
            e, th, theta_d, v_d, w_d, x_bar, y_bar, V_x=state.V_x, V_theta=state.V_theta
        )
        return nxt, Output((v, w), tel)


@dataclass(frozen=True, slots=True)
class Bio3Backstepping(BioBackstepping):
    """Variant "bio3": one neuron on z = (k2/k3) v^d y_bar + sin(theta_je); w = w^d + k3 V_theta.
    Numerically smooth and convergent; no Lyapunov proof (docs/controllers.md §2.7)."""

    def _inputs(self, v_d: float, y_bar: float, th: float, x_bar: float) -> tuple[float, float]:
        return x_bar, (self.k2 / self.k3) * v_d * y_bar + math.sin(th)

    def _angular(self, w_d: float, v_d: float, y_bar: float, V_theta: float) -> float:
        return w_d + self.k3 * V_theta


@dataclass(frozen=True, slots=True)
class VelocityProfile(Stateless):
    """The open-loop leader: (v, w) = (v(t_k), w(t_k)), held over each tick."""

    PARAMS: ClassVar[Mapping[str, Any]] = {"v": PROFILE, "w": PROFILE}
    uses_reference_motion: ClassVar[bool] = False

    v: Profile
    w: Profile

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> VelocityProfile:
        p = LawParams(scenario, robot_id)
        return cls(p.profile("v"), p.profile("w"))

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        if scenario.robot(robot_id).model != "kinematic":
            return ["an open-loop velocity profile drives (v, w): model must be 'kinematic'"]
        return []

    def update(self, state: None, obs: Observation) -> tuple[None, Output]:
        return None, Output((self.v.value(obs.t_s), self.w.value(obs.t_s)), {})
