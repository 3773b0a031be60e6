"""``formation fmu inspect FILE.fmu``: an FMU's variables, and a suggested ``fmu_map``.

The suggestion guesses from names and units (an angle in degrees, inputs named like torques or
wheel speeds); what it cannot guess it leaves as ``"?"`` for the user to fill in. ``formation
check`` then checks whatever is written against the FMU.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from primitives.errors import ScenarioError

# role -> the name tokens that suggest it (names are split at '.', '_' and case changes)
OUTPUT_TOKENS = {
    "x": {"x", "px", "xpos", "posx"},
    "y": {"y", "py", "ypos", "posy"},
    "theta": {"theta", "phi", "psi", "heading", "yaw", "angle", "th"},
    "v": {"v", "vel", "speed", "velocity", "vx"},
    "w": {"w", "omega", "yawrate", "wz", "turn"},
}
RIGHT, LEFT = {"r", "right"}, {"l", "left"}


def _tokens(name: str) -> set[str]:
    last = name.rsplit(".", 1)[-1]
    parts = re.split(r"[_\W]+|(?<=[a-z])(?=[A-Z])", last)
    return {p.lower() for p in parts if p}


def read_variables(path: Path) -> list[Any]:
    from fmpy import read_model_description

    if not path.is_file():
        raise ScenarioError([f"no such file {str(path)!r}"], "formation fmu inspect")
    try:
        md = read_model_description(str(path))
    except Exception as exc:  # noqa: BLE001 - fmpy raises several types for a bad file
        raise ScenarioError(
            [f"{path.name} is not a readable FMU ({type(exc).__name__}: {exc})"],
            "formation fmu inspect",
        ) from None
    return list(md.modelVariables)


def _pick(candidates: list[Any], tokens: set[str], taken: set[str]) -> Any:
    for v in candidates:
        if v.name not in taken and _tokens(v.name) & tokens:
            return v
    return None


def suggest_map(variables: list[Any]) -> dict[str, Any]:
    """A guess at the fmu_map of an FMU's variables; ``"?"`` where nothing fits."""
    real = [v for v in variables if v.type in ("Real", "Float64")]
    outputs = [v for v in real if v.causality == "output"]
    inputs = [v for v in real if v.causality == "input"]
    params = [v for v in real if v.causality == "parameter"]
    out: dict[str, Any] = {}
    taken: set[str] = set()
    mapped_outputs = {}
    for role, tokens in OUTPUT_TOKENS.items():
        v = _pick(outputs, tokens, taken)
        if v is not None:
            mapped_outputs[role] = v.name
            taken.add(v.name)
    for role in ("x", "y", "theta"):
        mapped_outputs.setdefault(role, "?")
    out["inputs"] = _suggest_inputs(inputs)
    out["outputs"] = mapped_outputs
    initial = {}
    for role, tokens in OUTPUT_TOKENS.items():
        starts = [p for p in params if _tokens(p.name) & {"0", "init", "initial", "start"}]
        hits = [p for p in starts if _tokens(p.name) & tokens] or [
            p for p in params if _tokens(p.name) & {f"{t}0" for t in tokens}
        ]
        if hits:
            initial[role] = hits[0].name
    if initial:
        out["initial"] = initial
    sub = [p for p in params if _tokens(p.name) & {"substeps", "nsteps", "steps", "substep"}]
    if sub:
        out["substeps"] = sub[0].name
    theta = next((v for v in outputs if v.name == mapped_outputs.get("theta")), None)
    if theta is not None and (getattr(theta, "unit", None) or "").lower() in ("deg", "degree"):
        out["angles"] = "deg"
    return out


def _suggest_inputs(inputs: list[Any]) -> dict[str, str]:
    def side(vs: list[Any], which: set[str]) -> Any:
        return next((v for v in vs if _tokens(v.name) & which), None)

    for kind, tokens in (
        (("tau_R", "tau_L"), {"tau", "torque"}),
        (("omega_R", "omega_L"), {"omega", "wheel", "wr", "wl", "speed", "phidot"}),
    ):
        vs = [v for v in inputs if _tokens(v.name) & tokens]
        r, l = side(vs, RIGHT), side(vs, LEFT)
        if r is not None and l is not None and r is not l:
            return {kind[0]: r.name, kind[1]: l.name}
    v, w = _pick(inputs, OUTPUT_TOKENS["v"], set()), _pick(inputs, OUTPUT_TOKENS["w"], set())
    if v is not None and w is not None and v is not w:
        return {"v": v.name, "w": w.name}
    names = [x.name for x in inputs[:2]] + ["?", "?"]
    return {"u1": names[0], "u2": names[1]}


def _toml_value(v: Any) -> str:
    if isinstance(v, dict):
        return "{ " + ", ".join(f'{k} = "{x}"' for k, x in v.items()) + " }"
    return f'"{v}"'


def describe(path: Path) -> str:
    """The text ``formation fmu inspect`` prints."""
    variables = read_variables(path)
    rows = [("name", "causality", "variability", "type", "unit", "start", "description")]
    for v in variables:
        unit = getattr(v, "unit", None) or getattr(getattr(v, "declaredType", None), "unit", None)
        rows.append(
            (
                v.name,
                v.causality or "",
                v.variability or "",
                v.type,
                unit or "",
                "" if v.start is None else str(v.start),
                (v.description or "")[:60],
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]) - 1)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r[:-1], widths)) + "  " + r[-1] for r in rows]
    suggestion = suggest_map(variables)
    lines += [
        "",
        "# a suggested mapping (check it: `formation check SCENARIO` opens the FMU); x, y are",
        '# the front point unless pose = "axle"; inputs: u1, u2 | v, w | tau_R, tau_L |',
        "# omega_R, omega_L (wheel speeds, with the robot's wheel_radius_m and half_axle_m)",
        "[robots.fmu_map]",
        *(f"{k} = {_toml_value(v)}" for k, v in suggestion.items()),
        '# pose = "axle"',
    ]
    return "\n".join(lines) + "\n"
