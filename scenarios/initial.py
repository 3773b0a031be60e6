"""``[initial]``: initial poses drawn from the scenario's seed, so that seeds mean something.

Two ways, for every robot that does not give its own ``initial``::

    [initial]                 # uniform ranges, as the thesis drew chapter 3's poses
    x = [-4.0, 0.0]           # numpy's default_rng(seed): x of every such robot (in file order),
    y = [-3.0, 3.0]           # then y of every one, then theta
    theta = [-1.0471975511965976, 1.0471975511965976]

    [initial]                 # around each robot's formation slot
    around = "slots"          # the reference's start plus the robot's offset
    spread_m = 0.5            # x and y each within +- spread_m of the slot
    spread_rad = 0.3          # heading within +- spread_rad of the reference's

The draws are the same on every host and in every process (each reads the same file and seed);
the resolved scenario (manifest, trace header) holds the drawn poses.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

from scenarios.checker import Checker
from scenarios.schema import RobotSpec

RANGE_KEYS = ("x", "y", "theta")
SLOT_KEYS = ("around", "spread_m", "spread_rad")


def drawn_initial(
    c: Checker,
    raw: Any,
    robots: Sequence[RobotSpec],
    given: Sequence[bool],
    seed: int,
    reference_start: tuple[float, float, float] | None,
) -> list[RobotSpec]:
    """``robots`` with the poses of those not ``given`` one drawn as ``[initial]`` asks."""
    t = c.table(raw, "initial", {*RANGE_KEYS, *SLOT_KEYS})
    if not isinstance(raw, Mapping):
        return list(robots)
    todo = [i for i, g in enumerate(given) if not g]
    if not todo:
        c.note("initial", "every robot gives its own initial pose: [initial] draws none")
        return list(robots)
    ranges = [k for k in RANGE_KEYS if k in t]
    slots = [k for k in SLOT_KEYS if k in t]
    if ranges and slots:
        c.add("initial", f"give either ranges ({', '.join(RANGE_KEYS)}) or around = 'slots'")
        return list(robots)
    import numpy as np

    rng = np.random.default_rng(seed)
    n = len(todo)
    if slots:
        return _around_slots(c, t, robots, todo, rng, reference_start)
    columns = []
    for k in RANGE_KEYS:
        lo, hi = _range(c, t.get(k), f"initial.{k}")
        sound = math.isfinite(lo + hi) and lo <= hi
        columns.append(rng.uniform(lo, hi, n) if sound else np.full(n, math.nan))
    out = list(robots)
    for j, i in enumerate(todo):
        pose = (float(columns[0][j]), float(columns[1][j]), float(columns[2][j]))
        out[i] = dataclasses.replace(robots[i], initial=pose)
    return out


def _range(c: Checker, raw: Any, path: str) -> tuple[float, float]:
    if raw is None:
        c.add(path, "is required: [lo, hi] (a range of x, y and theta is drawn for each robot)")
        return math.nan, math.nan
    lo, hi = c.vector(raw, path, 2)
    if lo > hi:
        c.add(path, f"must be [lo, hi] with lo <= hi (got {list(raw)})")
    return lo, hi


def _around_slots(
    c: Checker,
    t: Mapping[str, Any],
    robots: Sequence[RobotSpec],
    todo: Sequence[int],
    rng: Any,
    reference_start: tuple[float, float, float] | None,
) -> list[RobotSpec]:
    c.string(t.get("around"), "initial.around", choices=("slots",))
    spread = c.number(t.get("spread_m"), "initial.spread_m", nonneg=True)
    turn = c.number(t.get("spread_rad"), "initial.spread_rad", nonneg=True, default=0.0)
    if reference_start is None:
        c.add("initial.around", "'slots' needs a [reference] (the slots are around its start)")
        return list(robots)
    x0, y0, th0 = reference_start
    out = list(robots)
    for i in todo:
        r = robots[i]
        if r.offset is None:
            c.add(f"robots.{r.id}.offset", "is required: [initial] draws around the slots")
            continue
        dx, dy, dth = rng.uniform(-1.0, 1.0, 3)
        pose = (
            x0 + r.offset[0] + spread * float(dx),
            y0 + r.offset[1] + spread * float(dy),
            th0 + turn * float(dth),
        )
        out[i] = dataclasses.replace(r, initial=pose)
    return out
