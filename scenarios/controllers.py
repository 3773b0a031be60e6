"""The controllers of a scenario: laws named by entry point (``"module:Class"``), their
parameters read against what each law declares, then each law's own check of the whole scenario.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import re
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from primitives.profiles import PROFILE, PROFILE_PARAMS, STEP_PARAMS, Profile, Step
from scenarios.checker import Checker, join
from scenarios.schema import ControllerSpec, Scenario

# what an entry point may be: dotted Python names, ``package.module:Name`` (nothing else reaches
# the importer: no path, no relative name)
ENTRY_POINT = re.compile(
    r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*"
)


# laws named by a word: a robot driven by a ROS 2 node (agents/ros2_bridge.py)
SHORTHANDS = {"ros2": "agents.ros2_bridge:Ros2Bridge"}


def resolve_entry_point(entry: str, beside: Path | None = None) -> Any:
    """Import ``"module:attr"`` and return the attribute. A module that is not importable but
    stands as ``module.py`` in ``beside`` (the scenario file's directory) is loaded from there:
    a law of the user's next to the scenario that names it. The name is checked before anything
    is imported (``ValueError``)."""
    if not isinstance(entry, str) or not ENTRY_POINT.fullmatch(entry):
        shown = entry.encode("unicode_escape").decode("ascii") if isinstance(entry, str) else entry
        raise ValueError(
            f"entry point must look like 'package.module:Name', Python names only (got {shown!r})"
        )
    module_name, _, attr = entry.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        local = beside / f"{module_name}.py" if beside is not None else None
        if local is None or "." in module_name or exc.name != module_name or not local.is_file():
            raise
        module = _load_beside(module_name, local)
    obj: Any = module
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def _load_beside(name: str, path: Path) -> Any:
    """Import the module ``name`` from ``path`` (once: then it is in ``sys.modules``)."""
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"cannot load {path}", name=name)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # (before it runs: dataclasses look their module up there)
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def law_directory(scenario: Scenario) -> Path | None:
    """Where a scenario's own law modules may stand: its file's directory."""
    return _directory_of(scenario.source, os.getcwd())


@functools.lru_cache(maxsize=64)
def _directory_of(source: str, cwd: str) -> Path | None:
    """(once a file: every robot's law asks, in a formation of thousands)"""
    path = Path(cwd, source)
    return path.resolve().parent if path.is_file() else None


def read_profile(c: Checker, raw: Any, path: str) -> Profile:
    """A number (a constant) or a profile table (``{profile = \"sinusoid\", ...}``)."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return Profile("constant", {"value": c.number(raw, path)})
    t = c.table(raw, path, None)
    kind = c.string(t.get("profile"), join(path, "profile"), choices=tuple(PROFILE_PARAMS))
    spec = PROFILE_PARAMS.get(kind)
    if spec is None:
        return Profile("constant", {"value": 0.0})
    allowed = {"profile", *spec} | ({"steps"} if kind == "steps" else set())
    c.table(t, path, allowed)
    params = {
        k: c.number(t.get(k), join(path, k), default=d, positive=(k in ("tau_s",)))
        for k, d in spec.items()
    }
    steps: list[Step] = []
    if kind == "steps":
        rs = t.get("steps", [])
        if not isinstance(rs, list):
            c.add(join(path, "steps"), "must be a list of tables")
            rs = []
        for i, s in enumerate(rs):
            sp = f"{path}.steps[{i}]"
            st = c.table(s, sp, set(STEP_PARAMS))
            vals = {
                k: c.number(st.get(k), join(sp, k), default=d, positive=(k == "width_s"))
                for k, d in STEP_PARAMS.items()
            }
            steps.append(Step(vals["at_s"], vals["height"], vals["width_s"]))
    return Profile(kind, params, tuple(steps))


def read_controller(
    c: Checker,
    raw: Mapping[str, Any],
    path: str,
    beside: Path | None = None,
    inherited: frozenset[str] = frozenset(),
) -> ControllerSpec:
    """A robot's ``controller`` table: the law by entry point (a module of the user's may stand
    in ``beside``), its parameters checked against the law's ``PARAMS`` (defaults filled in,
    profiles read). A problem with a key the robot ``inherited`` from the scenario's
    ``[controller]`` is reported under that table's key (once for all robots)."""

    def at(key: str) -> str:
        return join("controller", key) if key in inherited else join(path, key)

    law = c.string(raw.get("law"), at("law"))
    law = SHORTHANDS.get(law, law)
    params = {k: v for k, v in raw.items() if k != "law"}
    if raw.get("law") == "":
        c.add(at("law"), "is empty: name a law ('package.module:Name')")
    if not law:
        return ControllerSpec(law, params)
    if not ENTRY_POINT.fullmatch(law):
        c.add(
            at("law"),
            f"{law.encode('unicode_escape').decode('ascii')!r} is not a law's name: give "
            "'package.module:Name' (Python names only, a module beside the scenario file or "
            "importable)",
        )
        _check_without_the_law(c, params, at)
        return ControllerSpec(law, params)
    if c.recorded:
        return ControllerSpec(law, params)
    try:
        cls = resolve_entry_point(law, beside)
    except (ImportError, AttributeError, ValueError, TypeError) as exc:
        c.add(at("law"), f"cannot load {law!r}: {exc}")
        _check_without_the_law(c, params, at)
        return ControllerSpec(law, params)
    declared: Mapping[str, Any] | None = getattr(cls, "PARAMS", None)
    if declared is None:
        c.add(at("law"), f"{law!r} is not a controller law (it has no PARAMS)")
        _check_without_the_law(c, params, at)
        return ControllerSpec(law, params)
    resolved: dict[str, Any] = {}
    others_kept = bool(getattr(cls, "KEEPS_OTHER_PARAMS", False))  # (a ROS 2 node's gains, say)
    for k, v in params.items():
        if k in declared:
            continue
        if others_kept:
            resolved[k] = c.number(v, at(k)) if isinstance(v, (int, float)) else v
            continue
        c.add(
            at(k),
            f"unknown parameter of {law} (allowed: {', '.join(sorted(declared))})",
        )
    for k, default in declared.items():
        v = params.get(k)
        if default is PROFILE:
            if v is None:
                c.add(at(k), f"is required by {law} (a number or a profile table)")
            else:
                resolved[k] = v if isinstance(v, Profile) else read_profile(c, v, at(k))
            continue
        if v is None and default is None:
            c.add(at(k), f"is required by {law}")
            continue
        if v is None:
            resolved[k] = default
            continue
        if isinstance(default, str) or (default is None and isinstance(v, str)):
            resolved[k] = c.string(v, at(k))
        elif isinstance(default, bool):
            resolved[k] = c.boolean(v, at(k), default=default)
        elif isinstance(default, int) and not isinstance(default, bool) and isinstance(v, int):
            resolved[k] = c.integer(v, at(k))
        else:
            resolved[k] = c.number(v, at(k))
    return ControllerSpec(law, resolved)


def _check_without_the_law(c: Checker, params: Mapping[str, Any], at: Callable[[str], str]) -> None:
    """What can be said of parameters whose law is unknown: a number must be finite (so that a
    bad law does not hide a bad gain)."""
    for k, v in params.items():
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            c.number(v, at(k))


def check_laws(c: Checker, scenario: Scenario) -> None:
    """Let each law check its resolved parameters against the whole scenario."""
    for r in scenario.robots:
        cls = resolve_entry_point(r.controller.law, law_directory(scenario))
        check: Callable[[Scenario, str], list[str]] | None = getattr(cls, "check", None)
        if check is not None:
            for p in check(scenario, r.id):
                c.add(f"robots.{r.id}.controller", p)
