"""``--set dotted.key=value`` overrides, applied to the raw data of a scenario file.

The value is read as TOML (``2``, ``"fmu"``, ``[0.0, 1.0, 0.5]``,
``{model = "uniform", max_ticks = 3}``), else taken as a string. ``robots.<id>.<key>`` names a
key of the robot with that id.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from typing import Any


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``dotted.key=value``; the value is read as TOML, else taken as a string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ValueError(f"--set {text!r}: expected dotted.key=value")
    value = value.strip()
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key, parsed


def apply_overrides(raw: dict[str, Any], overrides: Sequence[str]) -> list[str]:
    """Apply ``--set`` overrides to the raw file data in place; return the problems."""
    problems: list[str] = []
    for text in overrides:
        try:
            key, value = parse_override(text)
        except ValueError as exc:
            problems.append(str(exc))
            continue
        parts = key.split(".")
        node: Any = raw
        ok = True
        i = 0
        while i < len(parts) - 1:
            part = parts[i]
            if isinstance(node, dict) and part == "robots" and isinstance(node.get("robots"), list):
                rid = parts[i + 1]
                match = [r for r in node["robots"] if isinstance(r, dict) and r.get("id") == rid]
                if not match:
                    ids = [r.get("id") for r in node["robots"] if isinstance(r, dict)]
                    problems.append(
                        f"--set {key}: no robot {rid!r} (robots: {', '.join(map(str, ids))})"
                    )
                    ok = False
                    break
                node = match[0]
                i += 2
                continue
            if not isinstance(node, dict):
                problems.append(f"--set {key}: {'.'.join(parts[:i])} is not a table")
                ok = False
                break
            node = node.setdefault(part, {})
            i += 1
        if not ok:
            continue
        if i != len(parts) - 1:
            problems.append(f"--set {key}: names a robot, not one of its keys")
            continue
        if not isinstance(node, dict):
            problems.append(f"--set {key}: {'.'.join(parts[:-1])} is not a table")
            continue
        node[parts[-1]] = value
    return problems
