"""A robot's law as its agent calls it: built from the scenario, its state kept from one call
to the next, and whatever it raises turned into one line that names the robot, the law, the
exception, the tick, the call and where in the law's source it was raised."""

from __future__ import annotations

import traceback
from pathlib import Path
from typing import Any

from agents.contract import Observation, ReferenceState, RobotState
from bus.messages import Reference
from scenarios.controllers import law_directory, resolve_entry_point
from scenarios.schema import Scenario


def where_it_raised(exc: BaseException) -> str:
    """The last frame of an exception's traceback, as ``(file.py, line 12, in update)``."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    f = frames[-1]
    return f" ({Path(f.filename).name}, line {f.lineno}, in {f.name})"


def build_law(scenario: Scenario, robot_id: str) -> Any:
    """The controller of one robot, as the scenario names it."""
    cls = resolve_entry_point(scenario.robot(robot_id).controller.law, law_directory(scenario))
    return cls.build(scenario, robot_id)


def robot_state(s: tuple[Any, ...]) -> RobotState:
    """A message's five numbers (the codec checked them) as the law reads them."""
    return RobotState(s[0], s[1], s[2], s[3], s[4])


def reference_state(msg: Reference, sent: int) -> ReferenceState:
    """A reference message (seven numbers), sent at tick ``sent``, as the law reads it."""
    s = msg.state
    return ReferenceState(s[0], s[1], s[2], s[3], s[4], s[5], s[6], sent)


class LawFailed(Exception):
    """The law raised ``cause`` at ``tick`` (the text says where; the cause keeps the traceback)."""

    def __init__(self, text: str, tick: int, cause: Exception) -> None:
        super().__init__(text)
        self.text = text
        self.tick = tick
        self.cause = cause


class RunningLaw:
    """One robot's law and its state."""

    def __init__(self, scenario: Scenario, robot_id: str) -> None:
        self.law = build_law(scenario, robot_id)
        self.robot_id = robot_id
        self.name = scenario.robot(robot_id).controller.law
        self.uses_reference_motion = bool(self.law.uses_reference_motion)
        self.state: Any = None
        self.started = False

    def shared(self, own: RobotState, k: int) -> Any:
        """What the robot shares at tick k (the law starts from its first state here)."""
        call = "shared" if self.started else "init_state"
        try:
            if not self.started:
                self.state = self.law.init_state(own)
            extra = self.law.shared(self.state, own)
        except Exception as exc:
            raise self._failed(k, call, exc) from exc
        self.started = True
        return extra

    def update(
        self, obs: Observation, extra_telemetry: dict[str, float] | None = None
    ) -> tuple[Any, dict[str, float]]:
        """The command of tick ``obs.tick`` and its telemetry (with ``extra_telemetry``)."""
        try:
            self.state, out = self.law.update(self.state, obs)
            telemetry = (
                out.telemetry if extra_telemetry is None else {**out.telemetry, **extra_telemetry}
            )
            return out.command, telemetry
        except Exception as exc:
            raise self._failed(obs.tick, "update", exc) from exc

    def _failed(self, k: int, call: str, exc: Exception) -> LawFailed:
        return LawFailed(
            f"robot {self.robot_id}: its law {self.name} raised {type(exc).__name__} at tick {k} "
            f"in {call}: {exc}{where_it_raised(exc)}",
            k,
            exc,
        )
