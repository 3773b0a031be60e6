"""``formation fmu inspect FILE.fmu``: an FMU's variables, and a suggested ``fmu_map``.

The suggestion guesses from names and units (an angle in degrees, inputs named like torques or
wheel speeds); what it cannot guess it leaves as ``"?"`` for the user to fill in. ``formation
check`` then checks whatever is written against the FMU.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from plant.fmu.instance import NUMERIC
from primitives.errors import ScenarioError
from primitives.units import ANGLE, ANGULAR_SPEED, LENGTH, QUANTITIES, SPEED
from scenarios.fmu_map import ROLE_QUANTITY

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
    counts = [v for v in variables if v.causality == "parameter" and v.type in NUMERIC]
    sub = [p for p in counts if _tokens(p.name) & {"substeps", "nsteps", "steps", "substep"}]
    if sub:
        out["substeps"] = sub[0].name
    return out


def declared_unit(v: Any) -> str | None:
    unit: str | None = getattr(v, "unit", None) or getattr(
        getattr(v, "declaredType", None), "unit", None
    )
    return unit


def _guess_unit(v: Any, quantity: str) -> str:
    """The unit a variable that declares none likely has, by its name and description."""
    words = _tokens(v.name) | {w.lower() for w in re.split(r"\W+", v.description or "") if w}
    deg = bool(words & {"deg", "degree", "degrees"})
    if quantity == ANGLE:
        return "deg" if deg else "rad"
    if quantity == ANGULAR_SPEED:
        return "rpm" if words & {"rpm", "rev"} else "deg/s" if deg else "rad/s"
    if quantity == LENGTH:
        return "cm" if "cm" in words else "mm" if "mm" in words else "m"
    if quantity == SPEED:
        return "km/h" if words & {"kmh", "kph"} else "m/s"
    return QUANTITIES[quantity][0]


def suggest_units(
    variables: list[Any], suggestion: dict[str, Any]
) -> tuple[dict[str, str], dict[str, str]]:
    """The units of the variables a suggested mapping names: (guessed for those that declare
    none, declared by the others)."""
    by_name = {v.name: v for v in variables}
    roles: list[tuple[str, str]] = []  # (variable, quantity)
    inputs = suggestion.get("inputs", {})
    kind = tuple(inputs)
    for role, name in inputs.items():
        quantity = ROLE_QUANTITY.get(role) or (SPEED if role == "u1" else None)
        if kind == ("u1", "u2"):
            quantity = None  # (what u1, u2 are depends on the robot's model)
        if quantity:
            roles.append((name, quantity))
    for section in ("outputs", "initial"):
        roles += [(n, ROLE_QUANTITY[r]) for r, n in suggestion.get(section, {}).items()]
    guessed, declared = {}, {}
    for name, quantity in roles:
        v = by_name.get(name)
        if v is None:
            continue
        unit = declared_unit(v)
        if unit:
            declared[name] = unit
        else:
            guessed[name] = _guess_unit(v, quantity)
    return guessed, declared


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
        unit = declared_unit(v)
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
    guessed, declared = suggest_units(variables, suggestion)
    lines += [
        "",
        "# a suggested mapping (check it: `formation check SCENARIO` opens the FMU and tries it by",
        '# how the robot moves); x, y are the front point unless pose = "axle"; inputs: u1, u2 |',
        "# v, w | tau_R, tau_L | omega_R, omega_L (wheel speeds, with the robot's wheel_radius_m",
        "# and half_axle_m)",
        "[robots.fmu_map]",
        *(f"{k} = {_toml_value(v)}" for k, v in suggestion.items()),
    ]
    if guessed:
        lines.append("# units not declared by the FMU, guessed from names: check them")
        lines.append(f"units = {_toml_value(guessed)}")
    if declared:
        listed = ", ".join(f"{n} {u}" for n, u in declared.items())
        lines.append(f"# units declared by the FMU (read from it): {listed}")
    lines.append('# pose = "axle"')
    return "\n".join(lines) + "\n"
