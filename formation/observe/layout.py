"""What a run is, read from its trace's header: the one reader every view of a run uses (the
page, Foxglove, the metrics), and the formation error at one tick.

Pure Python (no numpy): the viewer's process stays small however long the run.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

from scenarios import Scenario, scenario_from_dict
from scenarios.checker import MANY_ROBOTS

LINK_OK: Final = 0  # what a link's line shows
LINK_DELAYED: Final = 1
LINK_LOSING: Final = 2
LINK_CUT: Final = 3
# how the viewers colour a link of each status (r, g, b, a): grey, orange, red, dark red
LINK_COLOURS: Final = {
    LINK_OK: (0.6, 0.6, 0.6, 1.0),
    LINK_DELAYED: (0.9, 0.58, 0.0, 1.0),
    LINK_LOSING: (0.84, 0.15, 0.16, 1.0),
    LINK_CUT: (0.45, 0.0, 0.0, 1.0),
}
DEFAULT_COMMAND_FIELDS: Final = ("u1", "u2")
NAMED_AT_MOST: Final = 8  # the names a view shows of a large formation


@dataclass(frozen=True)
class RunLayout:
    """A run's robots, graph, pattern and clock as its trace's header records them."""

    scenario: Scenario
    robots: list[str]
    edges: list[list[str]]
    pinned: list[str]
    offsets: list[list[float]] | None  # each robot's pattern slot, in ``robots``' order
    dt: float
    command_fields: dict[str, list[str]]
    links: Links

    @classmethod
    def of(cls, header: Mapping[str, Any]) -> RunLayout:
        """Raises ScenarioError where the header's scenario is not one."""
        scenario = scenario_from_dict(header.get("scenario", {}), "the trace's header")
        robots = [str(r) for r in header.get("robots", scenario.ids)]
        fields = header.get("command_fields", {})
        return cls(
            scenario=scenario,
            robots=robots,
            edges=[list(e) for e in scenario.graph.edges],
            pinned=list(scenario.graph.pinned),
            offsets=pattern_offsets(scenario, robots),
            dt=scenario.time.dt_s,
            command_fields={r: list(fields.get(r, DEFAULT_COMMAND_FIELDS)) for r in robots},
            links=Links(scenario, robots),
        )

    @property
    def many(self) -> bool:
        """Whether views draw it as a large formation (past ``MANY_ROBOTS``)."""
        return len(self.robots) > MANY_ROBOTS

    @property
    def named(self) -> list[str]:
        """The robots a view names: every one; of a large formation its pinned ones (or, where
        none is, all), at most ``NAMED_AT_MOST`` of them, evenly chosen in the robots' order
        (the generator's ring pins every third robot: 334 names would hide a formation of
        1,000)."""
        if not self.many:
            return list(self.robots)
        pinned = set(self.pinned)
        chosen = [r for r in self.robots if r in pinned] or list(self.robots)
        step = max(len(chosen) / NAMED_AT_MOST, 1.0)
        return [chosen[int(i * step)] for i in range(min(len(chosen), NAMED_AT_MOST))]


def layout_of(trace: Any) -> RunLayout:
    """The layout of a loaded trace (``plant.trace.Trace``: its header's scenario and robots),
    read once for the trace last asked about (a summary and its figures ask many times)."""
    header = trace.header
    last = _LAST.get("layout")
    if last is not None and last[0] is header:
        return last[1]
    layout = RunLayout.of({"scenario": trace.scenario, "robots": list(trace.robots)})
    _LAST["layout"] = (header, layout)
    return layout


_LAST: dict[str, tuple[Any, RunLayout]] = {}


def pattern_offsets(scenario: Scenario, robots: Sequence[str]) -> list[list[float]] | None:
    """The pattern's offsets of ``robots``, in that order; None unless every robot has one."""
    out = []
    for rid in robots:
        offset = scenario.robot(rid).offset
        if offset is None:
            return None
        out.append(list(offset))
    return out


def formation_error(
    poses: Sequence[Sequence[float]],
    ref: Sequence[float] | None,
    offsets: Sequence[Sequence[float]] | None,
    tel: Sequence[Any],
) -> float | None:
    """The formation error at one tick, as the summary reports it over a run: with a reference
    and a pattern, the pattern error max_i ||h_i - p_i - r0|| (front points h_i, offsets p_i,
    reference r0); else (or where a robot's position is not finite) the followers' largest
    ``e_norm`` (leader-follower runs). None where it is not defined (nothing reported)."""
    if ref is not None and offsets is not None:
        rx, ry, hypot = ref[0], ref[1], math.hypot
        each = [hypot(p[0] - o[0] - rx, p[1] - o[1] - ry) for p, o in zip(poses, offsets)]
        if each and all(map(math.isfinite, each)):
            return max(each)
    errors = [float(m["e_norm"]) for m in tel if isinstance(m, dict) and "e_norm" in m]
    errors = [e for e in errors if math.isfinite(e)]
    return max(errors) if errors else None


class Links:
    """What the network did to each robot-to-robot link at each sending tick: from the trace's
    link rows (delayed, lost) and the scenario's cut_link events."""

    def __init__(self, scenario: Scenario, robots: Sequence[str]) -> None:
        self.robots = set(robots)
        self.cuts = [
            (e.peer, e.robot, e.at_s, _until(e.params.get("until_s", -1.0)))
            for e in scenario.events
            if e.kind == "cut_link"
        ]
        self._at: dict[int, dict[tuple[str, str], int]] = {}

    def add(self, rows: Sequence[Sequence[Any]]) -> None:
        """Rows (receiver, stream, sent tick, usable-from tick or -1): per sending tick, the
        worst that happened on each link."""
        for receiver, stream, sent, usable in rows:
            if stream not in self.robots:
                continue
            status = LINK_LOSING if usable < 0 else LINK_DELAYED if usable > sent else LINK_OK
            if status:
                at = self._at.setdefault(int(sent), {})
                pair = (str(stream), str(receiver))
                at[pair] = max(at.get(pair, 0), status)

    def status(self, a: str, b: str, k: int, t: float) -> int:
        """LINK_OK, _DELAYED, _LOSING or _CUT for the link between ``a`` and ``b`` at tick k."""
        for frm, to, at, until in self.cuts:
            if {frm, to} == {a, b} and at <= t < until:
                return LINK_CUT
        at_k = self._at.get(k)
        if not at_k:
            return LINK_OK
        return max(at_k.get((a, b), 0), at_k.get((b, a), 0))

    def statuses(self, edges: Sequence[Sequence[str]], k: int, t: float) -> list[int]:
        """``status`` of each of ``edges`` at tick k: all LINK_OK at once where nothing
        happened to any link then (most ticks of most runs)."""
        if k not in self._at and not any(at <= t < until for _, _, at, until in self.cuts):
            return [LINK_OK] * len(edges)
        return [self.status(a, b, k, t) for a, b in edges]


def _until(until_s: float) -> float:
    return math.inf if float(until_s) < 0 else float(until_s)  # (-1: to the end)
