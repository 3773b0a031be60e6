"""A robot stepped through its FMU (FMI 2.0 or 3.0 co-simulation): the plant's side.

The FMU runs in a host (``plant.fmu.host``: a child process of the plant, or the plant itself);
this side converts at the boundary, from the plant's quantities (SI, radians, the front point)
to the FMU's (each variable in its own unit, the front point or the axle midpoint) and back,
and measures velocities the FMU does not output. After every tick it checks that the robot
moved no further than its command and model allow (``MotionGuard``): an FMU in other units than
mapped stops the run at once, naming the robot, the tick and both figures.
"""

from __future__ import annotations

import math
from typing import Any, Final

from plant.fmu.host import Host
from plant.fmu.isolated import make_host
from plant.fmu.mapping import ResolvedMap, describe_velocity, resolve
from primitives.errors import PlantError, ScenarioError
from primitives.geometry import wrap_angle
from scenarios.schema import RobotSpec

# x, y, theta, v, w of the front point (SI): kept as the tuple object it is made as, never
# unpacked into fields (each tick passes it on as it is)
State = tuple[float, ...]
GUARD_MARGIN: Final = 0.5  # the guard allows 50 % more motion in a tick than the model's bound
GUARD_ABS_M: Final = 1e-9  # and this much (rounding)


class FmuRobot:
    """A robot stepped through its FMU in ``host`` (a private one if none is given)."""

    def __init__(
        self,
        spec: RobotSpec,
        substeps: int,
        resolved: ResolvedMap | None = None,
        host: Host | None = None,
        timeouts: tuple[float, float] = (30.0, 5.0),
        guarded: bool = True,
    ) -> None:
        if resolved is None:
            resolved, problems = resolve(spec, substeps)
            if problems or resolved is None:
                raise ScenarioError(problems, f"robot {spec.id}")
        self.robot_id = spec.id
        self.spec = spec
        self.map = resolved
        self.path = resolved.path
        self.fmu_name = resolved.path.name
        self.velocity_source = describe_velocity(spec.model, resolved)
        self.d = float(spec.params.get("d_m", 0.0))
        self.tick = 0
        self.guard = MotionGuard(spec, self.fmu_name) if guarded else None
        self._own_host = host is None
        self.host: Host = host if host is not None else make_host(1, timeouts[1])
        self.index = -1
        m = resolved
        self._in_units = (m.inputs[0].unit, m.inputs[1].unit)
        self._wheels = m.kind == ("omega_R", "omega_L")
        if self._wheels:
            self._r, self._b = spec.params["wheel_radius_m"], spec.params["half_axle_m"]
        # the FMU speaks the plant's own quantities: no conversion on the way in or out
        self._plain_in = not self._wheels and all(u.is_si for u in self._in_units)
        self._out_units = tuple(v.unit for v in m.outputs)
        self._plain_out = (
            m.velocity is not None and not m.axle and all(u.is_si for u in self._out_units)
        )
        self._velocity = (float(spec.initial_velocity[0]), float(spec.initial_velocity[1]))
        self._queued = False  # inputs queued in the host, not yet stepped
        self._u: tuple[float, ...] = (0.0, 0.0)  # the queued tick's command, start and length
        self._t0 = 0.0
        self._h = 0.0
        try:
            self.index, raw = self.host.open(self, m.plan(), timeouts[0])
        except BaseException:
            self._release_host()
            raise
        self._last: State = self._convert(raw)
        self._check_start()

    def _check_start(self) -> None:
        """The FMU starts where the scenario says (else its start values are not its pose's)."""
        spec, got = self.spec, self._last[:3]
        if all(abs(a - b) <= 1e-9 * max(1.0, abs(b)) for a, b in zip(got, spec.initial)):
            return
        self.close()
        wanted = ", ".join(f"{v:g}" for v in spec.initial)
        at = f"({got[0]:g}, {got[1]:g}, {got[2]:g})"
        if "x" in self.map.initial:
            names = ", ".join(self.map.initial[r].name for r in ("x", "y", "theta"))
            problem = (
                f"robots.{spec.id}.fmu_map.initial: the start pose is not applied: {self.fmu_name} "
                f"starts at {at}, not at the scenario's initial ({wanted}), although {names} were "
                "set to it: are they the variables its initial pose comes from (and their units, "
                "its pose's point, right)?"
            )
        else:
            problem = (
                f"robots.{spec.id}.fmu_map.initial: not mapped, and {self.fmu_name} starts at "
                f"{at}, not at the scenario's initial ({wanted}): map the FMU's start values "
                "(x, y, theta)"
            )
        raise ScenarioError([problem], f"robot {spec.id}")

    # --- conversions ---------------------------------------------------------------------
    def _convert(self, out: Any) -> State:
        """The FMU's outputs as the plant's front-point pose and velocities (SI)."""
        if self._plain_out:
            return (out[0], out[1], out[2], out[3], out[4])
        units = self._out_units
        th = units[2].to_si(out[2])
        x, y = units[0].to_si(out[0]), units[1].to_si(out[1])
        if self.map.axle:
            x, y = x + self.d * math.cos(th), y + self.d * math.sin(th)
        v, w = (units[3].to_si(out[3]), units[4].to_si(out[4])) if len(out) == 5 else self._velocity
        return (x, y, th, v, w)

    def _command(self, u: tuple[float, ...]) -> tuple[float, float]:
        """The command (v, w or torques) as the FMU's two inputs, in their units."""
        if self._wheels:
            r, b = self._r, self._b
            c0, c1 = (u[0] + b * u[1]) / r, (u[0] - b * u[1]) / r
        else:
            c0, c1 = u[0], u[1]
        return self._in_units[0].to_unit(c0), self._in_units[1].to_unit(c1)

    # --- the backend -----------------------------------------------------------------------
    def measure(self) -> State:
        if self._queued:  # (stepped alone, not by the plant's fleet)
            self.host.flush(self._t0, self._h)
        return self._last

    def step(self, u: tuple[float, ...], t0: float, h: float) -> None:
        """Queue the tick's inputs: the host steps every robot queued at its ``flush``."""
        self._queued = True
        self._u, self._t0, self._h = u, t0, h
        if self._plain_in:
            self.host.queue(self.index, u[0], u[1])
        else:
            in0, in1 = self._command(u)
            self.host.queue(self.index, in0, in1)

    def stepped(self, out: tuple[float, ...]) -> None:
        """The tick's outputs, from the host: the new measurement (guarded)."""
        self._queued = False
        u, h = self._u, self._h
        before = self._last
        self.tick += 1
        after: State
        if self._plain_out:
            after = out
        elif self.map.velocity is not None:
            after = self._convert(out)
        elif self.velocity_source == "commanded":
            self._velocity = (u[0], u[1])
            after = self._convert(out)
        else:  # the axle midpoint's velocity over the tick just stepped
            self._velocity = (0.0, 0.0)
            pose = self._convert(out)
            self._velocity = self._axle_velocity(before, pose, h)
            after = (pose[0], pose[1], pose[2], self._velocity[0], self._velocity[1])
        guard = self.guard
        if guard is not None and not guard.ok(before, after, u, h):
            guard.fail(self.tick - 1, before, after, u, h)
        self._last = after

    def _axle_velocity(
        self, before: tuple[float, ...], after: tuple[float, ...], h: float
    ) -> tuple[float, float]:
        (x0, y0, th0), (x1, y1, th1) = before[:3], after[:3]
        x0, y0 = x0 - self.d * math.cos(th0), y0 - self.d * math.sin(th0)
        x1, y1 = x1 - self.d * math.cos(th1), y1 - self.d * math.sin(th1)
        dth = wrap_angle(th1 - th0)
        mid = th0 + dth / 2
        return (((x1 - x0) * math.cos(mid) + (y1 - y0) * math.sin(mid)) / h, dth / h)

    def displace(self, dx: float, dy: float, dtheta: float) -> None:
        """Move the robot: the FMU adds it to its pose at the start of its next step (the plant
        measures the displaced pose now, as it does for native robots)."""
        m = self.map
        if m.displace is None:
            raise PlantError(
                f"robot {self.robot_id}: its FMU {self.fmu_name} has no displacement inputs (map "
                "fmu_map.displace dx, dy, dtheta)"
            )
        x, y, th, v, w = self._last
        self._last = (x + dx, y + dy, th + dtheta, v, w)
        if m.axle:  # the front point moves by (dx, dy): the axle midpoint by this
            dx -= self.d * (math.cos(th + dtheta) - math.cos(th))
            dy -= self.d * (math.sin(th + dtheta) - math.sin(th))
        units = [var.unit for var in m.displace]
        values = [units[0].to_unit(dx), units[1].to_unit(dy), units[2].to_unit(dtheta)]
        self.host.set_real(self.index, [var.vr for var in m.displace], values)

    def close(self) -> None:
        if self.index >= 0:
            index, self.index = self.index, -1
            self.host.release(index)
        self._release_host()

    def _release_host(self) -> None:
        if self._own_host and self.index < 0:
            self.host.shutdown()


class MotionGuard:
    """How far a robot may move in one tick, by its command and model (with a margin): an FMU
    that moves further, or whose pose is not a finite number, stops the run."""

    def __init__(self, spec: RobotSpec, fmu: str) -> None:
        self.robot = spec.id
        self.fmu = fmu
        self.model = spec.model
        p = spec.params
        self.d = float(p.get("d_m", 0.0))
        if spec.model == "dynamic":
            self.r, self.b = p["wheel_radius_m"], p["half_axle_m"]
            self.m, self.inertia = p["mass_kg"], p["inertia_kgm2"]
            self.fv = (p["friction_viscous_v"], p["friction_viscous_w"])
            self.fc = (p["friction_coulomb_v"], p["friction_coulomb_w"])
            self.dist = (abs(p["disturbance_v_nm"]), abs(p["disturbance_w_nm"]))

    def ok(
        self, before: tuple[float, ...], after: tuple[float, ...], u: tuple[float, ...], h: float
    ) -> bool:
        """Did the robot move and turn no more than its model allows? (False for a pose that is
        not a finite number.) The test of every tick: a few operations."""
        dx, dy, dth = after[0] - before[0], after[1] - before[1], after[2] - before[2]
        if self.model == "kinematic":
            turn = abs(u[1]) * h
            distance = (abs(u[0]) + self.d * abs(u[1])) * h
        else:
            distance, turn, _ = self.bounds(before, u, h)
        scale = 1.0 + GUARD_MARGIN
        far = distance * scale + GUARD_ABS_M
        if dx * dx + dy * dy <= far * far and abs(dth) <= turn * scale + GUARD_ABS_M:
            return True
        return abs(wrap_angle(dth)) <= turn * scale + GUARD_ABS_M and dx * dx + dy * dy <= far * far

    def bounds(
        self, before: tuple[float, ...], u: tuple[float, ...], h: float
    ) -> tuple[float, float, str]:
        """The most the front point may move and the heading may turn in a tick of ``h`` from
        the state ``before`` under command ``u`` (before the margin), and on what it depends."""
        if self.model == "kinematic":
            v, w = abs(u[0]), abs(u[1])
            return h * (v + self.d * w), h * w, "kinematic"
        if self.model == "single_integrator":
            return h * math.hypot(u[0], u[1]), 0.0, "single"
        v0, w0 = abs(before[3]), abs(before[4])
        force, torque = (abs(u[0]) + abs(u[1])) / self.r, self.b * abs(u[0] - u[1]) / self.r
        a_v = (force + self.fv[0] * v0 + self.fc[0] + self.dist[0]) / self.m + self.d * w0 * w0
        a_w = (
            torque + self.fv[1] * w0 + self.fc[1] + self.dist[1] + self.m * self.d * w0 * v0
        ) / self.inertia
        v, w = v0 + 2 * h * a_v, w0 + 2 * h * a_w
        return h * (v + self.d * w), h * w, "dynamic"

    def _why(self, before: tuple[float, ...], u: tuple[float, ...], kind: str) -> str:
        if kind == "kinematic":
            return f"|v| {abs(u[0]):.4g} m/s, |w| {abs(u[1]):.4g} rad/s, d {self.d:g} m"
        if kind == "single":
            return f"|u| {math.hypot(u[0], u[1]):.4g} m/s"
        return (
            f"|v| {abs(before[3]):.4g} m/s and |w| {abs(before[4]):.4g} rad/s at the tick's start, "
            f"torques {u[0]:.4g}, {u[1]:.4g} N.m"
        )

    def fail(
        self,
        tick: int,
        before: tuple[float, ...],
        after: tuple[float, ...],
        u: tuple[float, ...],
        h: float,
    ) -> None:
        """Raise the error of a tick that ``ok`` refused, with both figures."""
        dx, dy = after[0] - before[0], after[1] - before[1]
        dth = wrap_angle(after[2] - before[2])
        moved = math.sqrt(dx * dx + dy * dy)
        if not (math.isfinite(moved) and math.isfinite(dth)):
            raise PlantError(
                f"robot {self.robot}: FMU {self.fmu} gave a pose that is not a finite number after "
                f"tick {tick} ({', '.join(f'{a:g}' for a in after[:3])}): the run stops at tick "
                f"{tick}"
            )
        distance, turn, kind = self.bounds(before, u, h)
        if moved > distance * (1.0 + GUARD_MARGIN) + GUARD_ABS_M:
            what = f"moved {moved:.4g} m in tick {tick} ({h:g} s), at most {distance:.4g} m"
        else:
            what = f"turned {abs(dth):.4g} rad in tick {tick} ({h:g} s), at most {turn:.4g} rad"
        raise PlantError(
            f"robot {self.robot}: FMU {self.fmu} {what} by its command and model "
            f"({self._why(before, u, kind)}; with a margin of {GUARD_MARGIN:.0%}): its units or "
            "mapping are likely wrong (`formation check` tries the mapping by how the robot moves)"
        )
