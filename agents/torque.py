"""Chapters 4 and 5: torque control on top of the chapter-3 kinematic layer (docs/controllers.md
§4.2-4.3, §5.2-5.3). Robots are ``dynamic``: the command is the wheel torques (tau_R, tau_L).

Kinematic layer: law 3.A gives the velocity command u_c = (v_c, w_c) = T(theta) u_f with
u_f = dr0/dt - alpha s_i, and its analytic derivative (using the measured velocities of the
robot and its neighbours). The velocity error is u~ = u_c - u.

- ``AdaptiveTorque`` (§4.3): tau_bar = Y(du_c, u_c, w) theta_hat + K u~,
  d theta_hat/dt = Gamma Y^T u~, projected on a box; theta = (m, I0, m d).
- ``RobustAdaptiveTorque`` (5.44, §5.2): the regressor extended by viscous and Coulomb friction,
  plus k_s sat(u~ / boundary) against the bounded disturbance.
- ``NeuralTorque`` (5.60, §5.3): tau_bar = W_hat^T sigma(V^T x) + K u~ + k_s sat(u~ / boundary),
  dW_hat/dt = F sigma u~^T (projected on ||W_hat||_F <= W_max), V fixed random.

tau = B_bar^-1 tau_bar: tau_R = (r/2)(tau_bar_1 + tau_bar_2 / R),
                       tau_L = (r/2)(tau_bar_1 - tau_bar_2 / R).
Only the geometry (d, r, R) comes from the robot; everything dynamic is estimated.
"""

from __future__ import annotations

import math
import random
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from agents.contract import LawParams, Observation, Output, RobotState
from agents.laws import (
    _check_consensus,
    _consensus_geometry,
    _ConsensusGeometry,
    consensus_error,
    saturate,
)
from primitives.geometry import front_point_velocity
from scenarios.schema import Scenario


@dataclass(frozen=True, slots=True)
class KinematicCommand:
    v_c: float
    w_c: float
    dv_c: float
    dw_c: float


def kinematic_layer(geo: _ConsensusGeometry, alpha: float, obs: Observation) -> KinematicCommand:
    """Law 3.A as a velocity command, and its time derivative (§4.2)."""
    own = obs.own
    d = geo.d_m
    th = own.theta_rad
    c, s = math.cos(th), math.sin(th)
    sx, sy = consensus_error(geo, obs)
    m = obs.motion
    rdx = rdy = rddx = rddy = 0.0
    if m is not None:
        d0 = geo.reference_d_m
        rdx, rdy = front_point_velocity(m.theta_rad, m.v_mps, m.w_radps, d0)
        c0, s0 = math.cos(m.theta_rad), math.sin(m.theta_rad)
        # r0'' = w0 J r0' + R(theta0) [v0'; d w0']
        rddx = -m.w_radps * rdy + c0 * m.dv_mps2 - s0 * d0 * m.dw_radps2
        rddy = m.w_radps * rdx + s0 * m.dv_mps2 + c0 * d0 * m.dw_radps2
    ufx, ufy = rdx - alpha * sx, rdy - alpha * sy
    # s_i' from the measured front-point velocities h' = R(theta)[v; d w]
    hx, hy = front_point_velocity(th, own.v_mps, own.w_radps, d)
    sdx = sdy = 0.0
    for j, nb in obs.neighbours.items():
        if j in geo.neighbour_offsets:
            jx, jy = front_point_velocity(nb.state.theta_rad, nb.state.v_mps, nb.state.w_radps, d)
            sdx += hx - jx
            sdy += hy - jy
    if geo.pinned and obs.reference is not None:
        sdx += hx - rdx
        sdy += hy - rdy
    ufdx, ufdy = rddx - alpha * sdx, rddy - alpha * sdy
    w = own.w_radps
    v_c = c * ufx + s * ufy
    w_c = (-s * ufx + c * ufy) / d
    dv_c = w * (-s * ufx + c * ufy) + c * ufdx + s * ufdy
    dw_c = w * (-c * ufx - s * ufy) / d + (-s * ufdx + c * ufdy) / d
    return KinematicCommand(v_c, w_c, dv_c, dw_c)


def regressor(
    a: tuple[float, float], b: tuple[float, float], w: float
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Y(a, b, w) with M_bar a + V_bar(w) b = Y theta, theta = (m, I0, m d)."""
    return (a[0], 0.0, -w * b[1]), (0.0, a[1], w * b[0])


def wheel_torques(tau_bar: tuple[float, float], r: float, R: float) -> tuple[float, float]:
    return 0.5 * r * (tau_bar[0] + tau_bar[1] / R), 0.5 * r * (tau_bar[0] - tau_bar[1] / R)


TORQUE_PARAMS: Mapping[str, Any] = {"alpha": 1.0, "k_v": 20.0, "k_w": 20.0}
ADAPTIVE_PARAMS: Mapping[str, Any] = {
    "gamma": 2.0,
    "m_hat0": 5.0,
    "I0_hat0": 2.5,
    "md_hat0": 1.0,
    "m_min": 1.0,
    "m_max": 50.0,
    "I0_min": 0.5,
    "I0_max": 20.0,
    "md_min": -5.0,
    "md_max": 5.0,
}
ROBUST_PARAMS: Mapping[str, Any] = {"k_s": 2.0, "boundary": 0.01, "f_max": 5.0}


def _check_torque(scenario: Scenario, robot_id: str) -> list[str]:
    problems = _check_consensus(scenario, robot_id, model="dynamic")
    p = LawParams(scenario, robot_id)
    for k in ("alpha", "k_v", "k_w"):
        if p.number(k) <= 0:
            problems.append(f"{k} must be > 0")
    if "gamma" in p.values:
        for name in ("m", "I0", "md"):
            lo, hi, x0 = p.number(f"{name}_min"), p.number(f"{name}_max"), p.number(f"{name}_hat0")
            if not lo <= x0 <= hi:
                problems.append(
                    f"{name}_hat0 = {x0:g} is outside its projection box [{lo:g}, {hi:g}]"
                )
    return problems


@dataclass(frozen=True, slots=True)
class _TorqueBase:
    alpha: float
    K: tuple[float, float]
    geo: _ConsensusGeometry
    r: float
    R: float
    dt: float

    uses_reference_motion: ClassVar[bool] = True

    @classmethod
    def _base(cls, scenario: Scenario, robot_id: str) -> dict[str, Any]:
        p = LawParams(scenario, robot_id)
        return {
            "alpha": p.number("alpha"),
            "K": (p.number("k_v"), p.number("k_w")),
            "geo": _consensus_geometry(scenario, robot_id),
            "r": p.physical("wheel_radius_m"),
            "R": p.physical("half_axle_m"),
            "dt": scenario.time.dt_s,
        }

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        return _check_torque(scenario, robot_id)

    def shared(self, state: Any, own: RobotState) -> Mapping[str, float]:
        return {}

    def _errors(self, obs: Observation) -> tuple[KinematicCommand, float, float]:
        kc = kinematic_layer(self.geo, self.alpha, obs)
        return kc, kc.v_c - obs.own.v_mps, kc.w_c - obs.own.w_radps

    def _output(
        self,
        tau_bar: tuple[float, float],
        kc: KinematicCommand,
        ev: float,
        ew: float,
        extra: dict[str, float],
    ) -> Output:
        tr, tl = wheel_torques(tau_bar, self.r, self.R)
        tel = {
            "ut_v": ev,
            "ut_w": ew,
            "v_c": kc.v_c,
            "w_c": kc.w_c,
            "tau_r": tr,
            "tau_l": tl,
            **extra,
        }
        return Output((tr, tl), tel)


def _project(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


@dataclass(frozen=True, slots=True)
class AdaptiveTorque(_TorqueBase):
    """Adaptive computed torque (§4.3), estimates projected on their box."""

    PARAMS: ClassVar[Mapping[str, Any]] = {**TORQUE_PARAMS, **ADAPTIVE_PARAMS}

    gamma: float = 2.0
    theta0: tuple[float, float, float] = (5.0, 2.5, 1.0)
    lo: tuple[float, float, float] = (1.0, 0.5, -5.0)
    hi: tuple[float, float, float] = (50.0, 20.0, 5.0)

    @classmethod
    def _adaptive(cls, scenario: Scenario, robot_id: str) -> dict[str, Any]:
        p = LawParams(scenario, robot_id)
        return {
            "gamma": p.number("gamma"),
            "theta0": (p.number("m_hat0"), p.number("I0_hat0"), p.number("md_hat0")),
            "lo": (p.number("m_min"), p.number("I0_min"), p.number("md_min")),
            "hi": (p.number("m_max"), p.number("I0_max"), p.number("md_max")),
        }

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> AdaptiveTorque:
        return cls(**cls._base(scenario, robot_id), **cls._adaptive(scenario, robot_id))

    def init_state(self, own: RobotState) -> tuple[float, ...]:
        return self.theta0

    def _rows(
        self, kc: KinematicCommand, obs: Observation
    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        return regressor((kc.dv_c, kc.dw_c), (kc.v_c, kc.w_c), obs.own.w_radps)

    def _robust(self, ev: float, ew: float) -> tuple[float, float]:
        return 0.0, 0.0

    def update(
        self, state: tuple[float, ...], obs: Observation
    ) -> tuple[tuple[float, ...], Output]:
        kc, ev, ew = self._errors(obs)
        y1, y2 = self._rows(kc, obs)
        rv, rw = self._robust(ev, ew)
        tau_bar = (
            sum(a * b for a, b in zip(y1, state)) + self.K[0] * ev + rv,
            sum(a * b for a, b in zip(y2, state)) + self.K[1] * ew + rw,
        )
        g, h = self.gamma, self.dt
        nxt = tuple(
            _project(th + h * g * (a * ev + b * ew), lo, hi)
            for th, a, b, lo, hi in zip(state, y1, y2, self.lo, self.hi)
        )
        names = ("m_hat", "I0_hat", "md_hat", "fv_v_hat", "fv_w_hat", "fc_v_hat", "fc_w_hat")
        return nxt, self._output(tau_bar, kc, ev, ew, dict(zip(names, state)))


@dataclass(frozen=True, slots=True)
class RobustAdaptiveTorque(AdaptiveTorque):
    """(5.44): friction in the regressor, k_s sat(u~ / boundary) for the disturbance."""

    PARAMS: ClassVar[Mapping[str, Any]] = {**TORQUE_PARAMS, **ADAPTIVE_PARAMS, **ROBUST_PARAMS}

    k_s: float = 2.0
    boundary: float = 0.01

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> RobustAdaptiveTorque:
        p = LawParams(scenario, robot_id)
        a = cls._adaptive(scenario, robot_id)
        f = p.number("f_max")
        a["theta0"] = (*a["theta0"], 0.0, 0.0, 0.0, 0.0)
        a["lo"] = (*a["lo"], 0.0, 0.0, 0.0, 0.0)
        a["hi"] = (*a["hi"], f, f, f, f)
        return cls(
            **cls._base(scenario, robot_id), **a, k_s=p.number("k_s"), boundary=p.number("boundary")
        )

    def _rows(
        self, kc: KinematicCommand, obs: Observation
    ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        y1, y2 = regressor((kc.dv_c, kc.dw_c), (kc.v_c, kc.w_c), obs.own.w_radps)
        v, w = obs.own.v_mps, obs.own.w_radps
        sv = 1.0 if v > 0 else -1.0 if v < 0 else 0.0
        sw = 1.0 if w > 0 else -1.0 if w < 0 else 0.0
        return (*y1, v, 0.0, sv, 0.0), (*y2, 0.0, w, 0.0, sw)

    def _robust(self, ev: float, ew: float) -> tuple[float, float]:
        return self.k_s * saturate(ev / self.boundary), self.k_s * saturate(ew / self.boundary)


@dataclass(frozen=True, slots=True)
class NNState:
    W: tuple[tuple[float, float], ...]  # hidden x 2


@dataclass(frozen=True, slots=True)
class NeuralTorque(_TorqueBase):
    """(5.60): one hidden layer of logistic neurons with fixed random input weights."""

    PARAMS: ClassVar[Mapping[str, Any]] = {
        **TORQUE_PARAMS,
        **ROBUST_PARAMS,
        "hidden": 10,
        "F": 50.0,
        "W_max": 100.0,
        "nn_seed": 0,
    }
    SEEDED: ClassVar[bool] = True  # its input weights are drawn from the scenario's seed

    k_s: float = 2.0
    boundary: float = 0.01
    F: float = 50.0
    W_max: float = 100.0
    V: tuple[tuple[float, ...], ...] = ()  # hidden x 7

    @classmethod
    def build(cls, scenario: Scenario, robot_id: str) -> NeuralTorque:
        p = LawParams(scenario, robot_id)
        rnd = random.Random(
            f"{scenario.seed}/{p.integer('nn_seed')}/{robot_id}"
        )  # fixed, per robot
        V = tuple(tuple(rnd.gauss(0.0, 1.0) for _ in range(7)) for _ in range(p.integer("hidden")))
        return cls(
            **cls._base(scenario, robot_id),
            k_s=p.number("k_s"),
            boundary=p.number("boundary"),
            F=p.number("F"),
            W_max=p.number("W_max"),
            V=V,
        )

    @classmethod
    def check(cls, scenario: Scenario, robot_id: str) -> list[str]:
        problems = _check_torque(scenario, robot_id)
        p = LawParams(scenario, robot_id)
        if p.integer("hidden") < 1 or p.number("F") <= 0 or p.number("W_max") <= 0:
            problems.append("hidden must be >= 1, F and W_max > 0")
        return problems

    def init_state(self, own: RobotState) -> NNState:
        return NNState(tuple((0.0, 0.0) for _ in self.V))

    def update(self, state: NNState, obs: Observation) -> tuple[NNState, Output]:
        kc, ev, ew = self._errors(obs)
        x = (1.0, obs.own.v_mps, obs.own.w_radps, kc.v_c, kc.w_c, kc.dv_c, kc.dw_c)
        sig = [
            1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, sum(a * b for a, b in zip(row, x))))))
            for row in self.V
        ]
        f1 = sum(s * w[0] for s, w in zip(sig, state.W))
        f2 = sum(s * w[1] for s, w in zip(sig, state.W))
        tau_bar = (
            f1 + self.K[0] * ev + self.k_s * saturate(ev / self.boundary),
            f2 + self.K[1] * ew + self.k_s * saturate(ew / self.boundary),
        )
        h = self.dt * self.F
        W = [(w[0] + h * s * ev, w[1] + h * s * ew) for s, w in zip(sig, state.W)]
        norm = math.sqrt(sum(a * a + b * b for a, b in W))
        if norm > self.W_max:
            W = [(a * self.W_max / norm, b * self.W_max / norm) for a, b in W]
        old = math.sqrt(sum(a * a + b * b for a, b in state.W))
        return NNState(tuple(W)), self._output(tau_bar, kc, ev, ew, {"W_norm": old})
