"""The plant's view of the run's other processes: who is expected, what each reports (a tick
it waits for, an alarm), whether all have said their last word, and the words for who never
came or went away."""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from typing import Any, NamedTuple

from scenarios.checker import names_each, robot_names


class Waiting(NamedTuple):
    """An agent still waits for these inputs of ``tick`` half its deadline in."""

    tick: int
    sources: list[str]


class Alarm(NamedTuple):
    """A participant says the run must stop: ``forged`` (a second sender of ``key``) or a
    failure of its own (a law that raised), in ``text``."""

    kind: str
    key: str
    text: str


def read_report(report: Mapping[str, Any]) -> Waiting | Alarm | None:
    """A participant's report (``bus.node.NodeBase.send_report``), or None if it is neither."""
    waiting = report.get("waiting")
    if isinstance(waiting, dict):
        tick, sources = waiting.get("tick"), waiting.get("for")
        if isinstance(tick, int) and isinstance(sources, list):
            return Waiting(tick, [str(x) for x in sources])
        return None
    alarm = report.get("alarm")
    if isinstance(alarm, dict):
        return Alarm(
            str(alarm.get("kind", "")), str(alarm.get("key", "")), str(alarm.get("text", ""))
        )
    return None


def who(role: str, ident: str) -> str:
    """A participant as the plant's messages name it: ``robot r3``, ``reference``."""
    return f"robot {ident}" if role == "agent" else role


def all_final(
    expected: Collection[tuple[str, str]],
    infos: Mapping[str, Mapping[str, Any]],
    alive: Collection[tuple[str, str]],
    aborted: bool,
    down: Callable[[str], bool],
) -> bool:
    """Has every participant that is (or was) there sent its final report? (After an abort,
    only those still there: one that has gone will send none; ``down``: a robot whose
    controller the fault plan keeps down sends none either.)"""
    return all(
        infos.get(f"{role}/{ident}", {}).get("final")
        for role, ident in expected
        if ((role, ident) in alive or (f"{role}/{ident}" in infos and not aborted))
        and not (role == "agent" and down(ident))
    )


def absent(
    ids: Sequence[str],
    alive: Collection[tuple[str, str]],
    ready: Collection[tuple[str, str]],
    has_reference: bool,
) -> str:
    """Who the start barrier waits for: the robots in the scenario's order (of many, the first
    and how many), then the reference."""

    def named(pick: Callable[[tuple[str, str]], bool]) -> str:
        robots = [r for r in ids if pick(("agent", r))]
        text = []
        if robots:
            text.append(
                ", ".join(f"robot {r}" for r in robots)
                if names_each(robots)
                else f"robots {robot_names(robots)}"
            )
        if has_reference and pick(("reference", "reference")):
            text.append("reference")
        return ", ".join(text)

    parts = []
    if never := named(lambda x: x not in alive):
        parts.append("never appeared: " + never)
    if waiting := named(lambda x: x in alive and x not in ready):
        parts.append("present but waiting for their peers: " + waiting)
    return "; ".join(parts)


def went_away(gone: list[str], k: int, none_left: bool, via_router: bool) -> str:
    """Who went away at tick k (``none_left``: no other process of the run is still there)."""
    if len(gone) > 1 and none_left:
        via = (
            "the router they all reach went away (or this plant's link to it)"
            if via_router
            else "this plant lost its network"
        )
        return f"every other process of the run went away at once at tick {k}: {via}"
    names = ", ".join(gone)
    return (
        f"{names} went away at tick {k} (its process ended or lost its session)"
        if len(gone) == 1
        else f"{names} went away at tick {k} (their processes ended or lost their sessions)"
    )
