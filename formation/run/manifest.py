"""What a run directory holds and says of its run: the manifest (status, versions, timings,
processes, the resolved scenario), the trace's header, run ids, and the claim on a directory
(a run never writes over another's files)."""

from __future__ import annotations

import datetime as _dt
import functools
import json
import platform
import subprocess
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from formation.files import MANIFEST_FILE, write_atomic
from plant.node import PlantNode
from plant.session import RunStatus
from plant.trace import STATE_FIELDS, TRACE_FILE
from primitives.errors import OutputError, ScenarioError
from scenarios.checker import names_each, robot_names
from scenarios.schema import Scenario


@dataclass
class RunResult:
    run_dir: Path
    status: RunStatus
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
    """The header of a trace: what the run is, never how or where it ran (a paced run is a
    lockstep one: its pacing is in the manifest, and its trace is the unpaced run's)."""
    described = scenario.to_dict()
    if scenario.run.pace is not None:
        described["run"] = {**described["run"], "clock": "lockstep"}
        del described["run"]["realtime_factor"]
    return {
        "scenario": described,
        "seed": scenario.seed,
        "robots": list(scenario.ids),
        "ticks": scenario.time.ticks,
        "state_fields": list(STATE_FIELDS),
        "command_fields": {r.id: _command_fields(r.model) for r in scenario.robots},
    }


def _command_fields(model: str) -> list[str]:
    return ["v", "w"] if model == "kinematic" else ["tau_r", "tau_l"]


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


def try_write_manifest(run_dir: Path, manifest: dict[str, Any]) -> str | None:
    """Write the manifest; None, or why it could not be written (the run's result says it)."""
    try:
        write_manifest(run_dir, manifest)
    except OutputError as exc:
        return str(exc)
    return None


def exit_codes(failed: dict[str, int]) -> str:
    """``plant 1; agent-r3 -9``: each process and its exit code, in launch order; of many agents
    with one code, one entry that names the first and counts them (the manifest keeps each)."""
    entries = [f"{n} {c}" for n, c in failed.items() if not n.startswith("agent-")]
    agents: dict[int, list[str]] = {}
    for n, c in failed.items():
        if n.startswith("agent-"):
            agents.setdefault(c, []).append(n.removeprefix("agent-"))
    for c, ids in agents.items():
        if names_each(ids):
            entries += [f"agent-{r} {c}" for r in ids]
        else:
            entries.append(f"agents {robot_names(ids)}: {c}")
    return "; ".join(entries)
