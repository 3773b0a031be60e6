"""The variables of the project's own robot FMUs (plant/fmu/src/robot.c): one table that the
model descriptions, the mapping of each model and the C source's value references agree on."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Var:
    name: str
    vr: int
    causality: str  # parameter | input | output
    start: float | None = None
    description: str = ""
    unit: str | None = None


COMMON = [
    Var("d", 0, "parameter", 0.2, "front-point offset", "m"),
    Var("x0", 1, "parameter", 0.0, "initial x of the front point", "m"),
    Var("y0", 2, "parameter", 0.0, "initial y of the front point", "m"),
    Var("theta0", 3, "parameter", 0.0, "initial heading", "rad"),
    Var("v0", 4, "parameter", 0.0, "initial linear velocity", "m/s"),
    Var("w0", 5, "parameter", 0.0, "initial angular velocity", "rad/s"),
]
OUTPUTS = [
    Var("x", 8, "output", None, "front point x", "m"),
    Var("y", 9, "output", None, "front point y", "m"),
    Var("theta", 10, "output", None, "heading", "rad"),
    Var("v", 11, "output", None, "linear velocity", "m/s"),
    Var("w", 12, "output", None, "angular velocity", "rad/s"),
]
SUBSTEPS = Var("substeps", 13, "parameter", 1.0, "RK4 steps per communication step")
DISPLACE = [
    Var("dx", 26, "input", 0.0, "displacement of x applied at the next step", "m"),
    Var("dy", 27, "input", 0.0, "displacement of y applied at the next step", "m"),
    Var("dtheta", 28, "input", 0.0, "displacement of theta applied at the next step", "rad"),
]
MODELS: dict[str, list[Var]] = {
    "kinematic": [
        *COMMON,
        Var("v_cmd", 6, "input", 0.0, "commanded linear velocity", "m/s"),
        Var("w_cmd", 7, "input", 0.0, "commanded angular velocity", "rad/s"),
        *OUTPUTS,
        SUBSTEPS,
        *DISPLACE,
    ],
    "single_integrator": [
        *COMMON,
        Var("ux", 6, "input", 0.0, "velocity input, x", "m/s"),
        Var("uy", 7, "input", 0.0, "velocity input, y", "m/s"),
        *OUTPUTS,
        SUBSTEPS,
        *DISPLACE,
    ],
    "dynamic": [
        *COMMON,
        Var("tau_r", 6, "input", 0.0, "right wheel torque", "N.m"),
        Var("tau_l", 7, "input", 0.0, "left wheel torque", "N.m"),
        *OUTPUTS,
        SUBSTEPS,
        Var("m", 14, "parameter", 10.0, "mass", "kg"),
        Var("I0", 15, "parameter", 5.0, "inertia about the front point", "kg.m2"),
        Var("r", 16, "parameter", 0.05, "wheel radius", "m"),
        Var("R", 17, "parameter", 0.5, "half axle length", "m"),
        Var("fv_v", 18, "parameter", 0.0, "viscous friction, v"),
        Var("fv_w", 19, "parameter", 0.0, "viscous friction, w"),
        Var("fc_v", 20, "parameter", 0.0, "Coulomb friction, v"),
        Var("fc_w", 21, "parameter", 0.0, "Coulomb friction, w"),
        Var("dist_v", 22, "parameter", 0.0, "disturbance amplitude, v"),
        Var("dist_v_omega", 23, "parameter", 0.0, "disturbance frequency, v", "rad/s"),
        Var("dist_w", 24, "parameter", 0.0, "disturbance amplitude, w"),
        Var("dist_w_omega", 25, "parameter", 0.0, "disturbance frequency, w", "rad/s"),
        *DISPLACE,
    ],
}

# The mapping of a builtin FMU: plant role -> FMU variable.
BUILTIN_MAP: dict[str, dict[str, dict[str, str]]] = {
    "single_integrator": {"inputs": {"u1": "ux", "u2": "uy"}, "parameters": {}},
    "kinematic": {
        "inputs": {"u1": "v_cmd", "u2": "w_cmd"},
        "parameters": {"d_m": "d"},
    },
    "dynamic": {
        "inputs": {"u1": "tau_r", "u2": "tau_l"},
        "parameters": {
            "d_m": "d",
            "mass_kg": "m",
            "inertia_kgm2": "I0",
            "wheel_radius_m": "r",
            "half_axle_m": "R",
            "friction_viscous_v": "fv_v",
            "friction_viscous_w": "fv_w",
            "friction_coulomb_v": "fc_v",
            "friction_coulomb_w": "fc_w",
            "disturbance_v_nm": "dist_v",
            "disturbance_v_omega_radps": "dist_v_omega",
            "disturbance_w_nm": "dist_w",
            "disturbance_w_omega_radps": "dist_w_omega",
        },
    },
}
for _m in BUILTIN_MAP.values():
    _m["outputs"] = {"x": "x", "y": "y", "theta": "theta", "v": "v", "w": "w"}
    _m["initial"] = {"x": "x0", "y": "y0", "theta": "theta0", "v": "v0", "w": "w0"}
    _m["substeps"] = {"substeps": "substeps"}
    _m["displace"] = {"dx": "dx", "dy": "dy", "dtheta": "dtheta"}
