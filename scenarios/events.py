"""The scenario's ``[[events]]``: faults at given times, each recorded in the trace.

displace       move a robot by (dx_m, dy_m, dtheta_rad): a sudden error
cut_link       lose every message from ``from`` to ``robot`` until until_s (-1: to the end)
bias_sensor    offset the robot's own measurement until until_s
freeze_sensor  repeat the robot's last measurement until until_s
kill_agent     kill the robot's controller process; restart it at until_s (-1: never), the
               robot meanwhile driven by ``policy``: zero (it stops) or hold (its last command)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from scenarios.checker import Checker, join, robot_names
from scenarios.schema import EventSpec

# kind -> its parameters (None: required)
EVENT_KINDS: Mapping[str, Mapping[str, float | None]] = {
    "displace": {"dx_m": 0.0, "dy_m": 0.0, "dtheta_rad": 0.0},
    "cut_link": {"until_s": -1.0},
    "bias_sensor": {"dx_m": 0.0, "dy_m": 0.0, "dtheta_rad": 0.0, "until_s": -1.0},
    "freeze_sensor": {"until_s": -1.0},
    "kill_agent": {"until_s": -1.0},
}
EXTRA_KEYS = {"cut_link": ("from",), "kill_agent": ("policy",)}  # beyond the numbers
OUTAGE_POLICIES = ("zero", "hold")  # what drives a robot while its controller is down


def read_events(
    c: Checker, raw: Any, ids: Sequence[str], dt: float, duration: float
) -> list[EventSpec]:
    """Every event of ``[[events]]``, in file order."""
    return [
        _event(c, ev, f"events[{i}]", ids, dt, duration)
        for i, ev in enumerate(c.tables(raw, "events"))
    ]


def _event(
    c: Checker, raw: Any, path: str, ids: Sequence[str], dt: float, duration: float
) -> EventSpec:
    et = c.table(raw, path, None)
    kind = c.string(et.get("kind"), f"{path}.kind", choices=tuple(EVENT_KINDS))
    spec = EVENT_KINDS.get(kind, {})
    c.table(et, path, {"kind", "at_s", "robot", *spec, *EXTRA_KEYS.get(kind, ())})
    at = c.number(et.get("at_s"), f"{path}.at_s", nonneg=True)
    robot = c.string(et.get("robot"), f"{path}.robot")
    if robot and robot not in ids:
        c.add(f"{path}.robot", f"unknown robot {robot!r} (robots: {robot_names(ids)})")
    if math.isfinite(at) and math.isfinite(duration) and at > duration:
        c.add(f"{path}.at_s", f"is after the end of the run ({at:g} s > {duration:g} s)")
    else:
        c.on_tick(at, dt, f"{path}.at_s")
    params = {k: c.number(et.get(k), join(path, k), default=d) for k, d in spec.items()}
    until = params.get("until_s", -1.0)
    if until >= 0 and math.isfinite(at) and until < at:
        c.add(f"{path}.until_s", f"is before at_s ({until:g} < {at:g})")
    peer = policy = ""
    if kind == "cut_link":
        peer = c.string(et.get("from"), f"{path}.from")
        if peer and peer not in ids and peer != "reference":
            c.add(f"{path}.from", f"unknown sender {peer!r} (robots or reference)")
    if kind == "kill_agent":
        policy = c.string(
            et.get("policy"), f"{path}.policy", default="zero", choices=OUTAGE_POLICIES
        )
        if math.isfinite(at) and at <= 0:
            c.add(
                f"{path}.at_s",
                "must be after the start (a controller is killed during the run, from tick 1)",
            )
        if until >= 0 and math.isfinite(at) and until <= at:
            c.add(f"{path}.until_s", f"the restart must come after the kill ({until:g} <= {at:g})")
        if math.isfinite(duration) and until > duration:
            c.add(f"{path}.until_s", f"is after the end of the run ({until:g} s > {duration:g} s)")
    return EventSpec(kind, at, robot, params, peer, policy)


def check_outages(
    c: Checker, events: Sequence[EventSpec], edges: Sequence[tuple[str, str]]
) -> None:
    """Controller outages of one robot must not overlap, nor those of two graph neighbours (a
    restarted controller joins through its neighbours)."""
    spans = [
        (i, e.robot, e.at_s, e.params.get("until_s", -1.0))
        for i, e in enumerate(events)
        if e.kind == "kill_agent"
    ]
    linked = {frozenset(e) for e in edges}
    for a in range(len(spans)):
        for b in range(a + 1, len(spans)):
            (i, ra, sa, ua), (j, rb, sb, ub) = spans[a], spans[b]
            end_a, end_b = (math.inf if ua < 0 else ua), (math.inf if ub < 0 else ub)
            if sa < end_b and sb < end_a and (ra == rb or frozenset((ra, rb)) in linked):
                who = f"robot {ra}" if ra == rb else f"neighbours {ra} and {rb}"
                c.add(f"events[{j}]", f"controller outage overlaps that of events[{i}] ({who})")


def check_lockstep_needs(c: Checker, events: Sequence[EventSpec]) -> None:
    """Free-running runs cannot schedule what only lockstep can time (cuts and outages)."""
    for i, e in enumerate(events):
        if e.kind in ("cut_link", "kill_agent"):
            c.add(f"events[{i}].kind", f"{e.kind} needs run.clock = 'lockstep'")
