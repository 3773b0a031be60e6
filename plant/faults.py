"""The scenario's faults as the plant injects them, at fixed points of each tick.

- at the start of tick k (``start_tick``): ``displace`` moves a robot; every event of the tick
  is recorded in the trace; the controllers planned to die now are named (``kills``);
- when it measures (``sensed``): ``bias_sensor`` and ``freeze_sensor`` falsify what a robot's
  sensor reports;
- at the barrier: a robot whose controller is down (``kill_agent``) is not waited for, and is
  driven by its outage's policy (``stand_in``: zero, or its last command);
- a restarted controller joins at its restart tick once it is ready and everyone who publishes
  to it knows it (``Rejoin``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Protocol

from bus.messages import Command
from scenarios.schema import EventSpec, Scenario, is_down


class Displaceable(Protocol):
    def displace(self, dx: float, dy: float, dtheta: float) -> None: ...


class EventLog(Protocol):
    def event(self, k: int, robot: str, kind: str, data: Mapping[str, Any]) -> None: ...


class FaultPlan:
    """Every fault of a scenario, by tick and robot."""

    def __init__(self, scenario: Scenario) -> None:
        dt = scenario.time.dt_s
        self.dt = dt
        self._events: dict[int, list[EventSpec]] = {}
        self._sensor: dict[str, list[EventSpec]] = {}
        self._frozen: dict[tuple[str, int], tuple[float, ...]] = {}
        for ev in scenario.events:
            self._events.setdefault(ev.tick(dt), []).append(ev)
            if ev.kind in ("bias_sensor", "freeze_sensor"):
                self._sensor.setdefault(ev.robot, []).append(ev)
        self.outages = scenario.outages()
        self._last_u: dict[str, tuple[float, ...]] = {}  # the command each robot had last
        pinned_to = {
            r: scenario.reference is not None and scenario.is_pinned(r) for r in scenario.ids
        }
        # who publishes to each robot: what a restarted controller must be known to
        self.publishers_to: dict[str, set[str]] = {
            r: set(scenario.neighbours[r]) | ({"reference"} if pinned_to[r] else set())
            for r in scenario.ids
        }

    def start_tick(self, k: int, robots: Mapping[str, Displaceable], log: EventLog) -> None:
        """Apply the events of tick ``k`` (displacements) and record every one of them."""
        for ev in self._events.get(k, ()):
            if ev.kind == "displace":
                p = ev.params
                robots[ev.robot].displace(p["dx_m"], p["dy_m"], p["dtheta_rad"])
            data = {
                **dict(ev.params),
                **({"from": ev.peer} if ev.peer else {}),
                **({"policy": ev.policy} if ev.policy else {}),
            }
            log.event(k, ev.robot, ev.kind, data)

    def kills(self, k: int) -> list[str]:
        """The robots whose controller the plan kills at tick ``k``."""
        return [o.robot for o in self.outages if o.start == k]

    def restarts(self, k: int) -> list[str]:
        """The robots whose restarted controller joins at tick ``k``."""
        return [o.robot for o in self.outages if o.until == k]

    def down(self, r: str, k: int) -> bool:
        """Is robot r's controller down at tick k?"""
        return bool(self.outages) and is_down(self.outages, r, k)

    def sensed(self, r: str, k: int, x: tuple[float, ...]) -> tuple[float, ...]:
        """What robot r's sensor reports at tick k when its true state is x."""
        for ev in self._sensor.get(r, ()):
            a, b = ev.tick(self.dt), ev.until_tick(self.dt)
            if k >= a and (b is None or k < b):
                if ev.kind == "freeze_sensor":
                    x = self._frozen.setdefault((r, a), x)
                else:
                    p = ev.params
                    x = (x[0] + p["dx_m"], x[1] + p["dy_m"], x[2] + p["dtheta_rad"], x[3], x[4])
        return x

    def remember(self, ids: Sequence[str], commands: Sequence[tuple[float, ...]]) -> None:
        """The commands of a tick, for the ``hold`` policy of an outage that starts later."""
        if self.outages:
            self._last_u.update(zip(ids, commands))

    def stand_in(self, r: str, k: int) -> Command:
        """The command a robot gets while its controller is down: zero, or its last one (hold)."""
        policy = next(o.policy for o in self.outages if o.robot == r and o.covers(k))
        last = self._last_u.get(r)
        if policy == "hold" and last is not None:
            return Command(r, k, last)
        return Command(r, k, (0.0, 0.0))


class Rejoin:
    """Restarted controllers that tick ``k`` waits for, since ``since_s`` (monotonic)."""

    def __init__(self, robots: list[str], k: int, since_s: float) -> None:
        self.robots = robots
        self.k = k
        self.since_s = since_s

    def missing(
        self, plan: FaultPlan, ready: set[tuple[str, str]], sees: set[tuple[str, str]]
    ) -> list[str]:
        """What the rejoin still waits for, one phrase per robot (none: every robot is back)."""
        out = []
        for r in self.robots:
            if ("agent", r) not in ready:
                out.append(
                    f"robot {r}'s restarted controller never became ready (was its process "
                    "restarted?)"
                )
                continue
            unaware = sorted(p for p in plan.publishers_to[r] if (p, r) not in sees)
            if unaware:
                out.append(f"robot {r} is back but not yet known to {', '.join(unaware)}")
        return out
