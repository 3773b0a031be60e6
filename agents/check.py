"""Conformance checker for controller laws (in the manner of Gymnasium's ``check_env``).

``check_controller(law, obs)`` raises ``ControllerCheckError`` with every failed property: the
output is a pair of finite floats; the law does not change its inputs (its state and its
observation compare equal before and after ``update``, and a state that cannot be compared is a
failure too), over several consecutive updates, each fed the state the last one returned; it
tolerates no neighbours and no reference; it is deterministic for equal inputs.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any

from agents.contract import (
    NeighbourState,
    Observation,
    Output,
    ReferenceMotion,
    ReferenceState,
    RobotState,
    replace,
)
from primitives.errors import CosimError
from scenarios.schema import Scenario


class ControllerCheckError(CosimError):
    def __init__(self, problems: list[str]) -> None:
        self.problems = problems
        super().__init__("controller check failed:\n" + "\n".join(f"  - {p}" for p in problems))


def _output_problems(out: Any, what: str) -> list[str]:
    if not isinstance(out, Output):
        return [f"{what}: update must return (state, Output), got {type(out).__name__}"]
    problems = []
    if len(out.command) != 2 or not all(
        isinstance(x, float) and math.isfinite(x) for x in out.command
    ):
        problems.append(f"{what}: command must be two finite floats, got {out.command!r}")
    for k, v in out.telemetry.items():
        if not isinstance(k, str) or not isinstance(v, float) or not math.isfinite(v):
            problems.append(f"{what}: telemetry {k!r} = {v!r} is not a finite float")
    return problems


def _same(a: Any, b: Any) -> bool | None:
    """Are ``a`` and ``b`` equal, element by element for numpy arrays and the containers that
    hold them? None when they cannot be compared."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))  # (NaN is its own value here)
    if hasattr(a, "shape") and hasattr(a, "dtype"):  # a numpy array
        import numpy as np  # (only a law whose state holds arrays has numpy imported already)

        try:
            return bool(np.array_equal(a, b, equal_nan=True))
        except TypeError:  # no NaN in this dtype
            return bool(np.array_equal(a, b))
    if isinstance(a, (tuple, list)):
        if len(a) != len(b):
            return False
        results = [_same(x, y) for x, y in zip(a, b)]
        return None if None in results else all(results)
    if isinstance(a, dict):
        if a.keys() != b.keys():
            return False
        results = [_same(a[k], b[k]) for k in a]
        return None if None in results else all(results)
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return _same(dataclasses.astuple(a), dataclasses.astuple(b))
    try:
        equal = a == b
    except Exception:  # noqa: BLE001 - a user's type may raise anything from __eq__
        return None
    return equal if isinstance(equal, bool) else None


def check_controller(law: Any, obs: Observation) -> None:
    """Check one law on one observation; raise ``ControllerCheckError`` listing every failure."""
    problems: list[str] = []
    for attr in (
        "PARAMS",
        "uses_reference_motion",
        "build",
        "check",
        "init_state",
        "shared",
        "update",
    ):
        if not hasattr(law, attr):
            problems.append(f"missing {attr}")
    if problems:
        raise ControllerCheckError(problems)
    state = law.init_state(obs.own)
    state_copy = copy.deepcopy(state)
    obs_copy = copy.deepcopy(obs)
    shared = law.shared(state, obs.own)
    if not all(
        isinstance(k, str) and isinstance(v, float) and math.isfinite(v)
        for k, v in dict(shared).items()
    ):
        problems.append(f"shared() must map names to finite floats, got {shared!r}")
    _, out1 = law.update(state, obs)
    problems += _output_problems(out1, "update")
    if obs != obs_copy:
        problems.append("update mutated its observation")
    unchanged = _same(state, state_copy)
    if unchanged is None:
        problems.append(
            f"its state ({type(state).__name__}) cannot be compared with a copy of itself: "
            "make it a value (numbers, tuples, frozen dataclasses, numpy arrays)"
        )
    elif not unchanged:
        problems.append("update mutated its input state (return a new state instead)")
    _, out2 = law.update(copy.deepcopy(state_copy), obs_copy)
    if (
        isinstance(out1, Output)
        and isinstance(out2, Output)
        and (out1.command != out2.command or dict(out1.telemetry) != dict(out2.telemetry))
    ):
        problems.append("update is not deterministic for equal inputs")
    problems += _chain_problems(law, obs)
    alone = replace(obs, neighbours={}, reference=None, motion=None)
    try:
        _, out3 = law.update(law.init_state(obs.own), alone)
        problems += _output_problems(out3, "update with no neighbours and no reference")
    except Exception as exc:  # noqa: BLE001 - any crash is a finding
        problems.append(
            f"update with no neighbours and no reference raised {type(exc).__name__}: {exc}"
        )
    if problems:
        raise ControllerCheckError(problems)


CHAIN = 5  # consecutive updates the check runs, each from the state the last one returned


def _chain_problems(law: Any, obs: Observation) -> list[str]:
    """Updates 1 to ``CHAIN`` on consecutive ticks, each fed the state the last returned: none
    may change the state it was given (a law that makes its state at the first update and
    changes that object in place at the next one would give other runs in other layouts), and
    the chain gives the same commands run again from the start."""

    def chain() -> tuple[list[Any], list[str]]:
        state, outs, problems = law.init_state(obs.own), [], []
        for i in range(CHAIN):
            step = replace(obs, tick=obs.tick + i, t_s=obs.t_s + i * 0.01)
            before = copy.deepcopy(state)
            new, out = law.update(state, step)
            same = _same(state, before)
            if same is None:
                problems.append(
                    f"the state update {i} returned ({type(state).__name__}) cannot be compared "
                    "with a copy of itself: make it a value (numbers, tuples, frozen dataclasses, "
                    "numpy arrays)"
                )
                break
            if not same:
                problems.append(
                    f"update {i + 1} changed in place the state "
                    + ("init_state" if i == 0 else f"update {i}")
                    + " returned (return a new state instead)"
                )
                break
            outs.append(out)
            state = new
        return outs, problems

    try:
        first, problems = chain()
        if problems:
            return problems
        again, _ = chain()
    except Exception as exc:  # noqa: BLE001 - any crash is a finding
        return [f"{CHAIN} consecutive updates raised {type(exc).__name__}: {exc}"]
    for i, (a, b) in enumerate(zip(first, again)):
        if (
            isinstance(a, Output)
            and isinstance(b, Output)
            and (a.command != b.command or dict(a.telemetry) != dict(b.telemetry))
        ):
            return [f"update {i + 1} of a run from the start is not deterministic for equal inputs"]
    return []


def start_observation(scenario: Scenario, robot_id: str) -> Observation:
    """What the robot's law sees at the start: every robot at its initial pose, at rest; a
    pinned robot the reference at its initial pose (moving, so that its terms are exercised)."""

    def state(rid: str) -> RobotState:
        return RobotState(*scenario.robot(rid).initial, 0.0, 0.0)

    neighbours = {j: NeighbourState(state(j), 0) for j in scenario.neighbours[robot_id]}
    motion = ReferenceMotion(0.0, 0.1, 0.05, 0.0, 0.0, 0)
    reference = None
    if scenario.reference is not None and scenario.is_pinned(robot_id):
        x, y, th = scenario.reference.initial
        reference = ReferenceState(x, y, th, 0.1, 0.05, 0.0, 0.0, 0)
        motion = ReferenceMotion(th, 0.1, 0.05, 0.0, 0.0, 0)
    return Observation(0, 0.0, state(robot_id), neighbours, reference, motion)


def check_scenario_laws(scenario: Scenario) -> list[str]:
    """Every robot's law, built as the scenario asks, checked on its start observation
    (``check_controller``): the problems, each naming the robot and the law."""
    from agents.running_law import build_law
    from scenarios.controllers import law_directory, resolve_entry_point

    problems = []
    for r in scenario.robots:
        where = f"robots.{r.id}.controller ({r.controller.law})"
        cls = resolve_entry_point(r.controller.law, law_directory(scenario))
        if getattr(cls, "runs_outside", False):
            continue  # (a ROS 2 node's, say: it is checked as it runs, tick by tick)
        try:
            check_controller(build_law(scenario, r.id), start_observation(scenario, r.id))
        except ControllerCheckError as exc:
            problems += [f"{where}: {p}" for p in exc.problems]
        except Exception as exc:  # noqa: BLE001 - a law that crashes is a finding
            problems.append(f"{where}: raised {type(exc).__name__}: {exc}")
    return problems
