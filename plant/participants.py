"""The plant's view of the run's other processes: who is expected, what each reports (a tick
it waits for, an alarm), whether all have said their last word, and the words for who never
came or went away."""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping
from typing import Any, NamedTuple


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
    expected: Collection[tuple[str, str]],
    alive: Collection[tuple[str, str]],
    ready: Collection[tuple[str, str]],
) -> str:
    """Who the start barrier waits for."""

    never = sorted(x for x in expected if x not in alive)
    waiting = sorted(x for x in expected if x in alive and x not in ready)
    parts = []
    if never:
        parts.append("never appeared: " + ", ".join(who(r, i) for r, i in never))
    if waiting:
        parts.append(
            "present but waiting for their peers: " + ", ".join(who(r, i) for r, i in waiting)
        )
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
