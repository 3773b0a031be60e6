"""The scenario's ``[[robots]]``, each on top of the defaults of ``[robot]`` and ``[controller]``.

A robot has an id, an initial front-point pose, a model and its physical parameters
(``MODEL_PARAMS``), a backend (native or an FMU), a controller and, for consensus laws, its
slot in the formation (``offset``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

from scenarios.checker import Checker, join
from scenarios.controllers import read_controller
from scenarios.fmu_map import WHEELS, read_fmu_map
from scenarios.schema import (
    BACKENDS,
    FRICTION_AND_DISTURBANCE,
    MODEL_PARAMS,
    Backend,
    Model,
    RobotSpec,
)

ROBOT_KEYS = {
    "id",
    "initial",
    "model",
    "backend",
    "controller",
    "offset",
    "initial_velocity",
    "fmu",
    "fmu_map",
}
RESERVED_IDS = ("reference", "plant")
# what an id may hold: it becomes a zenoh key segment, a file and a process name, a column
SAFE_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")
ALL_MODEL_PARAMS = frozenset(k for spec in MODEL_PARAMS.values() for k in spec)
# model -> the physical parameters of the other models (an error on a robot of this one)
NOT_OF_MODEL = {
    model: tuple(sorted(ALL_MODEL_PARAMS - set(spec))) for model, spec in MODEL_PARAMS.items()
}


def read_robots(c: Checker, top: Mapping[str, Any], base: Path | None = None) -> list[RobotSpec]:
    """Every robot of ``[[robots]]``, on the defaults of ``[robot]`` and ``[controller]``; a
    relative FMU path is one from ``base`` (the scenario file's directory)."""
    defaults = c.table(
        top.get("robot", {}), "robot", (ROBOT_KEYS - {"id", "initial", "offset"}) | ALL_MODEL_PARAMS
    )
    controller = c.table(top.get("controller", {}), "controller", None)
    raw = top.get("robots")
    if not isinstance(raw, list) or not raw:
        c.add("robots", "at least one robot is required ([[robots]] tables)")
        return []
    seen: set[str] = set()
    robots = []
    for i, rr in enumerate(raw):
        robot = _robot(c, rr, f"robots[{i}]", defaults, controller, base, frozenset(top))
        if robot.id:
            if robot.id in seen:
                c.add(f"robots.{robot.id}", "duplicate robot id")
            seen.add(robot.id)
        robots.append(robot)
    return robots


def _robot_id(c: Checker, r: Mapping[str, Any], listed: str) -> str:
    """A robot's id, checked: not empty, not another role's name, a key segment and file name
    (named at ``listed``, robots[i], where it cannot be a key)."""
    rid = c.string(r.get("id"), f"{listed}.id")
    if r.get("id") == "":
        c.add(
            f"{listed}.id",
            "is empty: ids are zenoh key segments and file names: use 1 to 32 of A-Z, a-z, 0-9, "
            "'_' and '-'",
        )
    if rid in RESERVED_IDS:
        c.add(f"robots.{rid}.id", "must not be 'reference' or 'plant' (the other roles' names)")
    elif rid and not SAFE_ID.fullmatch(rid):
        shown = rid.encode("unicode_escape").decode("ascii")  # (what cannot be seen, shown)
        c.add(
            f"{listed}.id",
            f"'{shown}': ids are zenoh key segments and file names: use 1 to 32 of A-Z, a-z, "
            "0-9, '_' and '-'",
        )
    return rid


def _fmu(
    c: Checker,
    r: Mapping[str, Any],
    merged: Mapping[str, Any],
    path: str,
    model: Model,
    backend: Backend,
    params: Mapping[str, float],
    base: Path | None,
) -> tuple[str, Any]:
    """A robot's FMU (a path relative to the scenario's file made absolute) and its mapping,
    checked as far as it can be without the FMU (None where it has problems)."""
    fmu = c.string(merged.get("fmu"), f"{path}.fmu", default=f"builtin:{model}")
    if fmu and not fmu.startswith("builtin:") and base is not None:
        fmu = str(base / Path(fmu).expanduser())  # (an absolute path stays as it is)
    fmu_map = merged.get("fmu_map")
    if backend == "fmu" and fmu_map is not None:
        _, problems = read_fmu_map(fmu_map, f"{path}.fmu_map", model, params)
        for problem in problems:
            key, _, message = problem.partition(": ")
            c.add(key, message)
        if problems:
            fmu_map = None
    if backend != "fmu" and "fmu" in r:
        c.add(f"{path}.fmu", "is given but the backend is not 'fmu'")
    return fmu, fmu_map


def _robot(
    c: Checker,
    raw: Any,
    path: str,
    defaults: Mapping[str, Any],
    controller: Mapping[str, Any],
    base: Path | None,
    top_keys: frozenset[str] = frozenset(),
) -> RobotSpec:
    r = c.table(raw, path, ROBOT_KEYS | ALL_MODEL_PARAMS)
    rid = _robot_id(c, r, path)
    if rid:
        path = f"robots.{rid}"
    merged = {**defaults, **r}
    model = cast(  # (one of them: checked)
        Model,
        c.string(
            merged.get("model"), f"{path}.model", default="kinematic", choices=tuple(MODEL_PARAMS)
        ),
    )
    backend = cast(
        Backend,
        c.string(merged.get("backend"), f"{path}.backend", default="native", choices=BACKENDS),
    )
    spec = dict(MODEL_PARAMS.get(model, {}))
    if backend == "fmu" and model == "kinematic":  # (an FMU's wheel speeds are converted)
        spec |= {k: None for k in WHEELS if k in merged}
    for k in NOT_OF_MODEL.get(model, ()):
        if k in merged and k not in spec:
            c.add(join(path, k), f"is not a parameter of model {model!r}")
    params = {
        k: c.number(
            merged.get(k),
            join(path, k),
            default=d,
            positive=k not in FRICTION_AND_DISTURBANCE,
            nonneg=k in FRICTION_AND_DISTURBANCE,
        )
        for k, d in spec.items()
    }
    if r.get("initial") is None and "initial" in top_keys:  # drawn ([initial], from the seed)
        initial: tuple[float, ...] = (math.nan,) * 3
    else:
        initial = c.vector(r.get("initial"), f"{path}.initial", 3)
    offset = None if r.get("offset") is None else c.vector(r.get("offset"), f"{path}.offset", 2)
    iv = c.vector(merged.get("initial_velocity"), f"{path}.initial_velocity", 2, default=(0.0, 0.0))
    own_controller = c.table(merged.get("controller", {}), f"{path}.controller", None)
    ctrl = read_controller(
        c,
        {**controller, **own_controller},
        f"{path}.controller",
        base,
        inherited=frozenset(controller) - frozenset(own_controller),
    )
    fmu, fmu_map = _fmu(c, r, merged, path, model, backend, params, base)
    return RobotSpec(
        rid,
        (initial[0], initial[1], initial[2]),
        model,
        backend,
        params,
        ctrl,
        None if offset is None else (offset[0], offset[1]),
        (iv[0], iv[1]),
        fmu if backend == "fmu" else "",
        fmu_map if backend == "fmu" else None,
    )
