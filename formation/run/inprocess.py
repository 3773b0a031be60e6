"""The in-process layout (``run_inprocess``: every node in this process over the in-memory
bus), and what every layout writes: the plant with its trace, the manifest.

Every layout writes the same run directory::

    RUN_DIR/trace.msgpack    the trace (plant.trace)
    RUN_DIR/manifest.json    resolved scenario, seed, versions, processes, timings, counters
    RUN_DIR/summary.json     metrics (formation.observe.metrics), written by ``formation report``
    RUN_DIR/figures/*.png    the figures (formation.observe.report)
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Self

from agents.node import AgentNode
from agents.reference import ReferenceNode, reference_plan
from agents.ros2_env import ros_defaults, uses_ros2
from bus.keys import run_prefix
from bus.memory import InMemoryBus
from formation.run.manifest import (
    RunResult,
    default_run_dir,
    new_run_id,
    plant_manifest,
    trace_header,
    try_write_manifest,
)
from plant.backend import make_backends
from plant.node import PlantNode, ProgressFn
from plant.trace import TRACE_FILE, TraceWriter
from primitives.errors import ScenarioError
from scenarios.graph import sweep_order
from scenarios.schema import Scenario


def check_fmus(scenario: Scenario) -> dict[str, Any]:
    """Every FMU robot's mapping resolved against its FMU (once, for the run), or a
    ScenarioError with every problem at once (before anything of a run is written)."""
    from plant.backend import resolve_fmus

    return resolve_fmus(scenario)


def make_plant(
    scenario: Scenario,
    run_id: str,
    prefix: str,
    run_dir: Path,
    progress: ProgressFn | None,
    resolved: dict[str, Any] | None = None,
) -> PlantNode:
    """The plant node with its backends (FMUs resolved first, every problem at once, unless
    ``resolved`` has them) and trace writer."""
    backends = make_backends(scenario, check_fmus(scenario) if resolved is None else resolved)
    try:
        writer = TraceWriter(run_dir / TRACE_FILE, trace_header(scenario))
    except BaseException:
        for b in backends.values():
            b.close()
        raise
    # (a Progress line also shows a start that takes a while)
    starting = getattr(progress, "starting", None)
    return PlantNode(
        scenario, run_id, prefix, backends, writer, progress=progress, starting=starting
    )


def run_inprocess(
    scenario: Scenario,
    run_dir: Path | None = None,
    progress: ProgressFn | None = None,
    run_id: str | None = None,
    sweep: list[int] | None = None,
) -> RunResult:
    """Run every node in this process through the in-memory transport (same messages).

    ``sweep``: the order the plant sends each tick's measurements in, and the agents are made
    and started in (indices into ``scenario.ids``; by default ``sweep_order``'s, which keeps
    graph neighbours close for the cache). It changes how fast the run goes, never its trace."""
    if scenario.run.free_running:
        raise ScenarioError(
            ["run.clock = 'wall' (free-running) needs real processes: use the processes layout"],
            scenario.source,
        )
    run_id = run_id or new_run_id()
    prefix = run_prefix(run_id)
    run_dir = run_dir or default_run_dir(scenario, run_id)
    resolved = check_fmus(scenario)  # (no run directory for a run that cannot start)
    ids = scenario.ids
    sweep = sweep_order(ids, scenario.graph.edges) if sweep is None else sweep
    if sorted(sweep) != list(range(len(ids))):
        raise ValueError(f"sweep: not an order of the {len(ids)} robots: {sweep}")
    run_dir.mkdir(parents=True, exist_ok=True)
    bus = InMemoryBus()
    plant = make_plant(scenario, run_id, prefix, run_dir, progress, resolved)
    if uses_ros2(scenario):  # (its bridges' ROS environment: loopback, the run's domain)
        os.environ.update(ros_defaults(run_id, run_dir))
    plan = reference_plan(scenario)  # (one for every agent here: the same numbers)
    plant.sweep = sweep
    # each agent's objects are made (start makes most of them) beside those of the robots the
    # plant's sweep goes through before and after it
    agents = {ids[i]: AgentNode(scenario, ids[i], run_id, prefix, plan=plan) for i in sweep}
    nodes: list[Any] = [agents[r] for r in ids]
    others: list[Any] = []
    if scenario.reference is not None:
        others.append(ReferenceNode(scenario, run_id, prefix))
    others.append(plant)
    nodes += others
    # a node's name -> its endpoint (a restarted controller's own; a killed one's was closed)
    endpoint_of: dict[str, Any] = {}

    def start(node: Any) -> None:
        ep = bus.endpoint(node.name)
        endpoint_of[node.name] = ep
        node.start(ep)
        if isinstance(node, AgentNode):
            node.on_killed = lambda: kill(node, ep)

    def kill(node: AgentNode, ep: Any) -> None:
        """The fault plan's kill: the node leaves the bus (its tokens go, as a process's would);
        a planned restart starts a fresh node at once (it joins at the restart tick)."""
        ep.close()
        nodes.remove(node)
        kills[node.robot_id] = kills.get(node.robot_id, 0) + 1
        outages = [o for o in scenario.outages() if o.robot == node.robot_id]
        if outages[kills[node.robot_id] - 1].until is not None:
            fresh = AgentNode(scenario, node.robot_id, run_id, prefix, plan=plan)
            nodes.insert(0, fresh)
            start(fresh)

    kills: dict[str, int] = {}
    interrupted: str | None = None
    watchdog = Watchdog(bus, scenario.run.tick_timeout_s)
    try:
        for node in [agents[ids[i]] for i in sweep] + others:
            start(node)
        with _collector_for_ticks(len(ids)):
            _drive(bus, plant, endpoint_of, watchdog)
        _judge(plant, nodes)
    except (
        KeyboardInterrupt
    ) as exc:  # Ctrl-C (or Interrupted): the trace ends, the manifest says so
        interrupted = (
            f"interrupted by {getattr(exc, 'signal', 'SIGINT')} after {max(plant.k, 0)} ticks"
        )
        plant.abort(interrupted)
        raise
    finally:
        for ep in endpoint_of.values():
            ep.close()
        plant.close()
        if interrupted is not None:
            manifest = plant_manifest(plant, scenario, "inprocess", run_id, prefix)
            manifest["status"], manifest["error"] = "interrupted", interrupted
            if unwritten := try_write_manifest(run_dir, manifest):
                print(f"formation: {unwritten}", file=sys.stderr)
    manifest = plant_manifest(plant, scenario, "inprocess", run_id, prefix)
    status, error = plant.status, plant.error
    if unwritten := try_write_manifest(run_dir, manifest):
        status, error = "aborted", f"{error}; {unwritten}" if error else unwritten
    return RunResult(run_dir, status, error, manifest)


def _drive(
    bus: InMemoryBus, plant: PlantNode, endpoint_of: dict[str, Any], watchdog: Watchdog
) -> None:
    """Deliver messages until the plant is done or nothing moves; a controller that holds the
    run up past the tick's deadline is cut off and named, as in any layout."""
    with watchdog:
        while not plant.finished:
            try:
                if bus.pump() == 0:
                    if plant.paced_until is None:
                        break
                    time.sleep(max(plant.paced_until - time.monotonic(), 0.0))  # (a paced run)
                    plant.on_deadline(time.monotonic())
            except Stalled:
                name = watchdog.stalled or ""
                if name in endpoint_of:
                    endpoint_of[name].close()  # (it gets nothing more: its law is not run again)
                plant.stalled(name)


@contextlib.contextmanager
def _collector_for_ticks(robots: int) -> Iterator[None]:
    """Python's cycle collector while the ticks run: what start-up made (nodes, laws, the bus)
    lives as long as the run and is frozen, so collections stop going through all of it, and
    the youngest generation holds a tick's worth of objects (the plant's measurements are
    queued all at once: with the default 700, a formation of 1,000 set off collections every
    tick). Left as it was where this process had frozen objects of its own."""
    if gc.get_freeze_count():
        yield
        return
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(max(threshold[0], 8 * robots), *threshold[1:])
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


def _judge(plant: PlantNode, nodes: list[Any]) -> None:
    """A run that stopped moving is aborted, naming what it waited for; a finished one whose
    nodes failed is aborted with their errors."""
    failed = [f"{n.name}: {n.error}" for n in nodes if n.error]
    if not plant.finished:
        where = f"tick {plant.k}" if plant.phase == "running" else plant.phase
        waiting = (
            f": no usable command from {plant.waiting_for()}" if plant.phase == "running" else ""
        )
        plant.abort(
            f"the run stalled at {where}{waiting}"
            + (" (" + "; ".join(failed) + ")" if failed else "")
        )
    elif plant.status == "ok" and failed:
        plant.status = "aborted"
        plant.error = "; ".join(failed)


class Stalled(BaseException):
    """Raised into a run in this process by its ``Watchdog``: a controller's handler held the
    run up longer than ``run.tick_timeout_s``."""


class Watchdog:
    """Watches a run in this process: where one controller's (or the reference's) handler
    takes longer than the tick's deadline (a law that is slow or stuck), it raises ``Stalled``
    in the run's thread, so that ``run.tick_timeout_s`` holds here as it does where the plant
    waits for processes. A law stuck in native code that never returns cannot be interrupted
    in one process (the processes layout ends such a run at the deadline)."""

    POLL_S = 0.05

    def __init__(self, bus: InMemoryBus, limit_s: float) -> None:
        self.bus = bus
        self.limit_s = limit_s
        self.stalled: str | None = None
        self._target = threading.get_ident()
        self._main = threading.current_thread() is threading.main_thread()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="formation-watchdog", daemon=True)
        self._before: Any = None

    def __enter__(self) -> Self:
        if self._main:  # a signal breaks a sleep the exception alone would wait out
            self._before = signal.signal(signal.SIGUSR1, lambda *_: None)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        if self._main:
            signal.signal(signal.SIGUSR1, self._before)

    def _watch(self) -> None:
        seen: Any = None
        since = time.monotonic()
        while not self._stop.wait(self.POLL_S):
            event, now = self.bus.current, time.monotonic()
            if event is None or event is not seen:
                seen, since = event, now
                continue
            name = InMemoryBus.receiver(event) or ""
            if now - since < self.limit_s or self.stalled or not name.startswith(("agent", "ref")):
                continue
            self.stalled = name
            ctypes.pythonapi.PyThreadState_SetAsyncExc(
                ctypes.c_ulong(self._target), ctypes.py_object(Stalled)
            )
            if self._main:
                signal.pthread_kill(self._target, signal.SIGUSR1)
