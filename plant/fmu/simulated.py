"""A robot's native model behind an FMU robot's host, with a mistake of mapping made on
purpose (``Truth``): what a real FMU would do if its mapping had that mistake, so that the check
by motion can name the likely one."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from plant.fmu.host import Host
from plant.fmu.mapping import ResolvedMap, Variable
from plant.fmu.robot import FmuRobot
from primitives.units import Unit
from scenarios.schema import RobotSpec


@dataclass
class Truth:
    """How a simulated FMU really is, where the mapping may say otherwise: the true unit of
    some variables (by value reference), its pose's point, its inputs' meaning, its wheels."""

    units: dict[int, Unit] = field(default_factory=dict)
    axle: bool | None = None  # None: as mapped
    swap: bool = False
    negate_turn: bool = False
    radius: float = 1.0  # its wheel radius, as a factor of the robot's
    half_axle: float = 1.0  # its half axle, as a factor of the robot's


class SimulatedHost(Host):
    """A host whose one instance is the robot's native model behind ``truth``: what a real FMU
    would do if the mistake ``truth`` describes were in the mapping."""

    isolated = False

    def __init__(self, spec: RobotSpec, resolved: ResolvedMap, truth: Truth, substeps: int) -> None:
        self.spec, self.m, self.truth, self.substeps = spec, resolved, truth, substeps
        self.axle = resolved.axle if truth.axle is None else truth.axle
        self.d = float(spec.params.get("d_m", 0.0))
        self.client: FmuRobot | None = None
        self.queued: tuple[float, float] | None = None
        self.robot: Any = None

    def unit(self, var: Variable) -> Unit:
        return self.truth.units.get(var.vr, var.unit)

    def open(
        self, client: FmuRobot, plan: dict[str, Any], timeout_s: float
    ) -> tuple[int, list[float]]:
        from plant.backend import make_backend

        self.client = client
        start = {int(vr): value for vr, _, value, _ in plan["start"]}
        spec, m = self.spec, self.m
        pose = list(spec.initial)
        velocity = list(spec.initial_velocity)
        for i, role in enumerate(("x", "y", "theta")):
            var = m.initial.get(role)
            if var is not None and var.vr in start:
                pose[i] = self.unit(var).to_si(float(start[var.vr]))
        for i, role in enumerate(("v", "w")):
            var = m.initial.get(role)
            if var is not None and var.vr in start:
                velocity[i] = self.unit(var).to_si(float(start[var.vr]))
        if self.axle and "x" in m.initial:  # it takes the values for its axle midpoint
            pose[0] += self.d * math.cos(pose[2])
            pose[1] += self.d * math.sin(pose[2])
        params = dict(spec.params)
        if "wheel_radius_m" in params:
            params["wheel_radius_m"] *= self.truth.radius
        if "half_axle_m" in params:
            params["half_axle_m"] *= self.truth.half_axle
        native = replace(
            spec,
            backend="native",
            params=params,
            initial=(pose[0], pose[1], pose[2]),
            initial_velocity=(velocity[0], velocity[1]),
        )
        self.robot = make_backend(native, self.substeps)
        return 0, self.outputs()

    def outputs(self) -> list[float]:
        x, y, th, v, w = self.robot.measure()
        if self.axle:
            x, y = x - self.d * math.cos(th), y - self.d * math.sin(th)
        values = {"x": x, "y": y, "theta": th, "v": v, "w": w}
        roles = ("x", "y", "theta", "v", "w")
        return [self.unit(var).to_unit(values[r]) for r, var in zip(roles, self.m.outputs)]

    def queue(self, index: int, in0: float, in1: float) -> None:
        self.queued = (in0, in1)

    def flush(self, t: float, h: float) -> None:
        if self.queued is None:
            return
        raw, self.queued = self.queued, None
        c0 = self.unit(self.m.inputs[0]).to_si(raw[0])
        c1 = self.unit(self.m.inputs[1]).to_si(raw[1])
        if self.truth.swap:
            c0, c1 = c1, c0
        if self.m.kind == ("omega_R", "omega_L"):
            r = self.spec.params["wheel_radius_m"] * self.truth.radius
            b = self.spec.params["half_axle_m"] * self.truth.half_axle
            c0, c1 = r * (c0 + c1) / 2, r * (c0 - c1) / (2 * b)
        if self.truth.negate_turn:
            c1 = -c1
        self.robot.step((c0, c1), t, h)
        assert self.client is not None
        self.client.stepped(tuple(self.outputs()))

    def set_real(self, index: int, refs: list[int], values: list[float]) -> None:
        pass
