"""The in-process layout (``run_inprocess``: every node in this process over the in-memory
bus), and what every layout writes: the plant with its trace, the manifest.

Every layout writes the same run directory::

    RUN_DIR/trace.msgpack    the trace (plant.trace)
    RUN_DIR/manifest.json    resolved scenario, seed, versions, processes, timings, counters
    RUN_DIR/summary.json     metrics (formation.observe.metrics), written by ``formation report``
    RUN_DIR/figures/*.png    the figures (formation.observe.report)
"""

from __future__ import annotations

import ctypes
import datetime as _dt
import functools
import json
import platform
import signal
import subprocess
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from agents.node import AgentNode
from agents.reference import ReferenceNode
from bus.keys import run_prefix
from bus.memory import InMemoryBus
from formation.files import write_atomic
from plant.backend import make_backends
from plant.node import PlantNode, ProgressFn
from plant.trace import STATE_FIELDS, TRACE_FILE, TraceWriter
from primitives.errors import OutputError, ScenarioError
from scenarios.schema import Scenario

MANIFEST_FILE = "manifest.json"


@dataclass
class RunResult:
    run_dir: Path
    status: str
    error: str | None
    manifest: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


# what a run writes in its directory: a directory holding any of the first three holds a run
RUN_RESULTS = (TRACE_FILE, MANIFEST_FILE, "summary.json")
RUN_FILES = (
    *RUN_RESULTS,
    "trace.header",
    "scenario.json",
    "scenario-agents.json",
    "credentials",
    "acl.json",
    "sweep-key",
)
RUN_DIRS = ("figures", "logs", "secrets")


def claim_run_dir(run_dir: Path, force: bool) -> None:
    """Make ``run_dir`` this run's: refused (naming what it holds) if it holds a run, unless
    ``force``, which removes that run's files first, so that two runs' files are never mixed."""
    import shutil

    held = [f for f in RUN_RESULTS if (run_dir / f).exists()]
    if not held:
        return
    if not force:
        problem = (
            f"--out {run_dir} holds a run already ({', '.join(held)}): give another directory, "
            "or --force to replace that run"
        )
        raise ScenarioError([problem], "run directory")
    for name in RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    for name in RUN_DIRS:
        if (run_dir / name).is_dir():
            shutil.rmtree(run_dir / name)


def new_run_id() -> str:
    return uuid.uuid4().hex[:12]


def default_run_dir(scenario: Scenario, run_id: str) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path(scenario.output.dir) / f"{scenario.name}-{stamp}-{run_id[:4]}"


def trace_header(scenario: Scenario) -> dict[str, Any]:
    """The header of a trace: what the run is, never how or where it ran."""
    return {
        "scenario": scenario.to_dict(),
        "seed": scenario.seed,
        "robots": list(scenario.ids),
        "ticks": scenario.time.ticks,
        "state_fields": list(STATE_FIELDS),
        "command_fields": {r.id: _command_fields(r.model) for r in scenario.robots},
    }


def _command_fields(model: str) -> list[str]:
    return ["v", "w"] if model == "kinematic" else ["tau_r", "tau_l"]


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
    return PlantNode(scenario, run_id, prefix, backends, writer, progress=progress)


def versions() -> dict[str, str]:
    from importlib import metadata  # (only the plant writes them: not imported by every process)

    from formation.message_path import status

    out = {"python": platform.python_version(), "message_path": status()}
    for dist in (
        "formation-cosim",
        "numpy",
        "scipy",
        "msgpack",
        "msgspec",
        "eclipse-zenoh",
        "fmpy",
    ):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    commit = _git_commit()
    if commit:
        out["git"] = commit
    return out


@functools.lru_cache(maxsize=1)
def _git_commit() -> str | None:
    """The checkout's commit, once a process (git in a session of its own: a Ctrl-C at the
    terminal is the run's to handle, not git's to print about)."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            stdin=subprocess.DEVNULL,
            text=True,
            timeout=5,
            start_new_session=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return rev.stdout.strip() if rev.returncode == 0 else None


def write_manifest(run_dir: Path, data: dict[str, Any]) -> Path:
    """Write (atomically) the manifest of a run.

    Raises:
        OutputError: it cannot be written (disk full, ...); no partial file is left behind.
    """
    text = json.dumps(data, indent=2, sort_keys=False, default=str) + "\n"
    return write_atomic(run_dir / MANIFEST_FILE, text, "the manifest")


def read_manifest(run_dir: Path) -> dict[str, Any]:
    path = run_dir / MANIFEST_FILE
    if not path.exists():
        return {}
    data: dict[str, Any] = json.loads(path.read_text())
    return data


def _fmu_records(plant: PlantNode) -> dict[str, dict[str, str]]:
    """Each FMU robot's file and where its measured velocities come from."""
    from plant.fmu import FmuRobot

    return {
        rid: {"file": str(b.path), "velocities": b.velocity_source}
        for rid, b in plant.backends.items()
        if isinstance(b, FmuRobot)
    }


def plant_manifest(
    plant: PlantNode, scenario: Scenario, layout: str, run_id: str, prefix: str
) -> dict[str, Any]:
    """What the plant knows of a run, for the manifest."""
    participants = dict(plant.infos)
    participants["plant"] = plant.info(final=True)
    rejected: dict[str, int] = {}
    latency: dict[str, dict[str, float]] = {}
    for info in participants.values():
        for cat, n in (info.get("rejected") or {}).items():
            rejected[cat] = rejected.get(cat, 0) + int(n)
        for kind, st in (info.get("latency_ms") or {}).items():
            worst = latency.setdefault(kind, {"n": 0, "p50": 0.0, "p99": 0.0, "max": 0.0})
            worst["n"] += st["n"]
            for q in ("p50", "p99", "max"):  # the worst receiver's figure
                worst[q] = max(worst[q], st[q])
    return {
        "run_id": run_id,
        "key_prefix": prefix,
        "layout": layout,
        "status": plant.status,
        "error": plant.error,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "scenario_source": scenario.source,
        "seed": scenario.seed,
        "deterministic": not scenario.run.free_running,
        "clock": scenario.run.clock,
        "versions": versions(),
        "timings": {
            **plant.timings(),
            **({"late_ticks": plant.times.late_ticks} if plant.free else {}),
        },
        **(
            {"fmus": _fmu_records(plant)}
            if any(r.backend == "fmu" for r in scenario.robots)
            else {}
        ),
        "rejoins": plant.rejoins,  # restarted controllers: the tick they joined at, after what wait
        "rejected_messages": rejected,
        # real one-way latency of the bus (monotonic clock; meaningful on one host), per kind,
        # beside the simulated network effects of the scenario (which never depend on it)
        "bus_latency_ms": latency,
        "participants": participants,
        "scenario": scenario.to_dict(),
    }


def run_inprocess(
    scenario: Scenario,
    run_dir: Path | None = None,
    progress: ProgressFn | None = None,
    run_id: str | None = None,
) -> RunResult:
    """Run every node in this process through the in-memory transport (same messages)."""
    if scenario.run.free_running:
        raise ScenarioError(
            ["run.clock = 'wall' (free-running) needs real processes: use the processes layout"],
            scenario.source,
        )
    run_id = run_id or new_run_id()
    prefix = run_prefix(run_id)
    run_dir = run_dir or default_run_dir(scenario, run_id)
    resolved = check_fmus(scenario)  # (no run directory for a run that cannot start)
    run_dir.mkdir(parents=True, exist_ok=True)
    bus = InMemoryBus()
    plant = make_plant(scenario, run_id, prefix, run_dir, progress, resolved)
    nodes: list[Any] = [AgentNode(scenario, r, run_id, prefix) for r in scenario.ids]
    if scenario.reference is not None:
        nodes.append(ReferenceNode(scenario, run_id, prefix))
    nodes.append(plant)
    endpoints = []

    def start(node: Any) -> None:
        ep = bus.endpoint(node.name)
        endpoints.append(ep)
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
            fresh = AgentNode(scenario, node.robot_id, run_id, prefix)
            nodes.insert(0, fresh)
            start(fresh)

    kills: dict[str, int] = {}
    interrupted: str | None = None
    watchdog = Watchdog(bus, scenario.run.tick_timeout_s)
    try:
        for node in list(nodes):
            start(node)
        with watchdog:
            while not plant.finished:
                try:
                    if bus.pump() == 0:
                        break
                except Stalled:  # a controller held the run up: the tick's deadline, as elsewhere
                    name = watchdog.stalled or ""
                    for node, ep in zip(list(nodes), list(endpoints)):
                        if node.name == name:
                            ep.close()  # (it gets nothing more: its law is not run again)
                    plant.stalled(name)
        if not plant.finished:
            failed = [f"{n.name}: {n.error}" for n in nodes if n.error]
            where = f"tick {plant.k}" if plant.phase == "running" else plant.phase
            waiting = (
                f": no usable command from {plant.waiting_for()}"
                if plant.phase == "running"
                else ""
            )
            plant.abort(
                f"the run stalled at {where}{waiting}"
                + (" (" + "; ".join(failed) + ")" if failed else "")
            )
        elif plant.status == "ok":
            failed = [f"{n.name}: {n.error}" for n in nodes if n.error]
            if failed:
                plant.status = "aborted"
                plant.error = "; ".join(failed)
    except (
        KeyboardInterrupt
    ) as exc:  # Ctrl-C (or Interrupted): the trace ends, the manifest says so
        interrupted = (
            f"interrupted by {getattr(exc, 'signal', 'SIGINT')} after {max(plant.k, 0)} ticks"
        )
        plant.abort(interrupted)
        raise
    finally:
        for ep in endpoints:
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


def try_write_manifest(run_dir: Path, manifest: dict[str, Any]) -> str | None:
    """Write the manifest; None, or why it could not be written (the run's result says it)."""
    try:
        write_manifest(run_dir, manifest)
    except OutputError as exc:
        return str(exc)
    return None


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


class Interrupted(KeyboardInterrupt):
    """A stop signal (SIGTERM) raised in a run in this process, as Ctrl-C raises SIGINT."""

    def __init__(self, signal: str) -> None:
        super().__init__(signal)
        self.signal = signal
