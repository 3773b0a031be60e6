"""The launcher of the processes layout (``formation run``): one OS process per role.

It writes the resolved scenario into the run directory (and a copy without what only the
plant may know, for the others), starts every process (``python -m formation ROLE ...``: a new
interpreter, no session open in the launcher) with the bus plan of
``formation.run.wiring``, restarts
the controllers the fault plan restarts, shows the plant's progress, collects exit codes and
completes the manifest.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.ros2_env import ros_defaults, uses_ros2
from bus.config import BusConfig
from formation.files import read_manifest, write_atomic
from formation.run.inprocess import check_fmus
from formation.run.manifest import RunResult, exit_codes, new_run_id, try_write_manifest
from formation.run.process import EXIT_OUTPUT, PYTHON
from formation.run.signals import LAUNCHER_ENV, StopFlag
from formation.run.wiring import bus_plan, router_plan
from scenarios.controllers import law_directory
from scenarios.schema import Scenario

SCENARIO_FILE = "scenario.json"
STOP_WAIT_S = 10.0  # a plant told to stop that has not ended after this long is killed


AGENT_SCENARIO_FILE = "scenario-agents.json"  # the same without what only the plant may know


@dataclass
class ProcessSpec:
    """One process of the layout: its name, role and arguments."""

    name: str
    role: str
    args: list[str]
    log: Path | None = None
    delay_s: float = 0.0
    extra_env: dict[str, str] = field(default_factory=dict)
    prefix: list[str] = field(default_factory=list)  # e.g. ["ip", "netns", "exec", "host1"]


def write_scenario_files(scenario: Scenario, run_dir: Path) -> Path:
    """The resolved scenario for the plant, and a copy without plant-only values for the others."""
    path = run_dir / SCENARIO_FILE
    for where, view in ((path, scenario), (run_dir / AGENT_SCENARIO_FILE, scenario.agent_view())):
        write_atomic(where, json.dumps(view.to_dict(), indent=2) + "\n", "the scenario")
    return path


def process_specs(
    scenario_file: Path,
    scenario: Scenario,
    run_dir: Path,
    run_id: str,
    plan: dict[str, BusConfig],
    quiet: bool,
) -> list[ProcessSpec]:
    agents_file = scenario_file.parent / AGENT_SCENARIO_FILE
    if not agents_file.exists():
        agents_file = scenario_file
    specs = [
        ProcessSpec(
            "plant",
            "plant",
            [
                "plant",
                str(scenario_file),
                "--run-id",
                run_id,
                "--out",
                str(run_dir),
                "--no-report",  # (the launcher writes it, once every process is done)
                *(["--quiet"] if quiet else []),
                *plan["plant"].to_args(),
            ],
        )
    ]
    common = [str(agents_file), "--run-id", run_id]
    if scenario.reference is not None:
        specs.append(
            ProcessSpec(
                "reference", "reference", ["reference", *common, *plan["reference"].to_args()]
            )
        )
    for r in scenario.ids:
        specs.append(
            ProcessSpec(
                f"agent-{r}",
                "agent",
                ["agent", *common, "--robot", r, *plan[f"agent-{r}"].to_args()],
            )
        )
    if "router" in plan:
        specs.insert(0, ProcessSpec("router", "router", ["router", *plan["router"].to_args()]))
    logs = run_dir / "logs"
    for sp in specs:
        sp.log = logs / f"{sp.name}.log"
    return specs


def launch(
    specs: Sequence[ProcessSpec], echo_plant: int | None = None
) -> dict[str, subprocess.Popen[bytes]]:
    """Start the processes (in order, honouring each one's delay), each in a session of its own
    (a Ctrl-C at the terminal reaches the launcher, which stops the run in order) and stopping
    when the launcher ends. Each writes its log; the plant's says what it says to the file
    descriptor ``echo_plant`` too (the launcher's terminal), while it can."""
    procs: dict[str, subprocess.Popen[bytes]] = {}
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env[LAUNCHER_ENV] = str(os.getpid())
    start = time.monotonic()
    for sp in sorted(specs, key=lambda s: s.delay_s):
        wait = start + sp.delay_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        assert sp.log is not None
        sp.log.parent.mkdir(parents=True, exist_ok=True)
        # (a copy: the child's own 2 is its log, and a descriptor given as 2 would be that)
        echo = os.dup(echo_plant) if echo_plant is not None and sp.role == "plant" else None
        with open(sp.log, "wb") as log:  # (the child writes it for its whole life)
            procs[sp.name] = subprocess.Popen(
                [
                    *sp.prefix,
                    *PYTHON,
                    "-m",
                    "formation",
                    *sp.args,
                    *(["--echo-fd", str(echo)] if echo is not None else []),
                ],
                stdout=log,
                stderr=log,
                stdin=subprocess.DEVNULL,
                env={**env, **sp.extra_env},
                start_new_session=True,
                pass_fds=(echo,) if echo is not None else (),
            )
        if echo is not None:
            os.close(echo)
    return procs


class Restarter:
    """The launcher's side of the fault plan: a controller process killed as planned
    (``kill_agent``) is restarted at once when the plan restarts it (it then waits for its
    restart tick); its old process is kept for the manifest."""

    def __init__(self, scenario: Scenario, specs: Sequence[ProcessSpec]) -> None:
        self.plan = {r: [o for o in scenario.outages() if o.robot == r] for r in scenario.ids}
        self.kills: dict[str, int] = dict.fromkeys(scenario.ids, 0)
        self.specs = {sp.name: sp for sp in specs}
        self.retired: list[tuple[ProcessSpec, subprocess.Popen[bytes]]] = []
        self.down: set[str] = set()  # killed for good (exit by SIGKILL expected)

    def check(self, procs: dict[str, subprocess.Popen[bytes]]) -> None:
        for name, p in list(procs.items()):
            sp = self.specs.get(name)
            if (
                sp is None
                or sp.role != "agent"
                or name in self.down
                or p.poll() is None
                or p.returncode != -signal.SIGKILL
            ):
                continue
            r = name.removeprefix("agent-")
            n = self.kills[r]
            if n >= len(self.plan[r]):
                continue  # not planned: the plant reports it
            self.kills[r] = n + 1
            if self.plan[r][n].until is None:
                self.down.add(name)
                continue
            self.retired.append((sp, p))
            fresh = dataclasses.replace(
                sp,
                log=sp.log.with_name(f"{name}.restart{n + 1}.log") if sp.log else None,
                delay_s=0.0,
            )
            self.specs[name] = fresh
            procs[name] = launch([fresh])[name]


def wait_all(
    procs: dict[str, subprocess.Popen[bytes]],
    stop: StopFlag,
    grace_s: float = 8.0,
    restarter: Restarter | None = None,
) -> dict[str, int]:
    """Wait for the plant, then the others; pass a stop on to the plant first (it ends the run:
    its trace, its manifest, every controller told), then to what is left; kill what hangs."""
    forwarded_at: float | None = None
    plant = procs["plant"]
    while plant.poll() is None:
        if restarter is not None:
            restarter.check(procs)
        if stop and forwarded_at is None:
            plant.send_signal(signal.Signals[stop.signal or "SIGTERM"])
            forwarded_at = time.monotonic()
        elif forwarded_at is not None and time.monotonic() > forwarded_at + STOP_WAIT_S:
            plant.kill()  # (a plant that does not stop)
        time.sleep(0.02 if stop else 0.05)
    end = time.monotonic() + (min(grace_s, 3.0) if stop else grace_s)
    for name, p in procs.items():
        if name == "router":
            continue
        while p.poll() is None and time.monotonic() < end:
            time.sleep(0.02)
    if "router" in procs and procs["router"].poll() is None:
        procs["router"].send_signal(signal.SIGTERM)  # its clients are done
        try:
            procs["router"].wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
    codes = {}
    for name, p in procs.items():
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout=2)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        codes[name] = int(p.returncode)
    return codes


@dataclass(frozen=True)
class Wiring:
    """How the processes of a run reach each other: peers along the graph (the default), or
    clients of a router this run starts (``router``; ``auth``: per-process credentials and the
    graph's access rules; ``tls_dir``: mutual TLS with the certificates there)."""

    router: bool = False
    auth: bool = False
    tls_dir: Path | None = None
    router_port: int | None = None  # (default: a free one)
    lease_ms: int | None = None  # zenoh's lease: how soon a hung process is declared gone

    @property
    def via_router(self) -> bool:
        return self.router or self.auth or self.tls_dir is not None


@dataclass(frozen=True)
class Instrument:
    """For tests and profiles: start named processes (``plant``, ``agent-r1``, ...) that many
    seconds late (``delays``), or under a command (``wrap``:
    ``{"agent-r5": ["valgrind", "--tool=callgrind"]}``)."""

    delays: dict[str, float] = field(default_factory=dict)
    wrap: dict[str, list[str]] = field(default_factory=dict)


def run_processes(
    scenario: Scenario,
    run_dir: Path,
    progress: Any = None,
    run_id: str | None = None,
    quiet: bool = False,
    wiring: Wiring = Wiring(),
    instrument: Instrument | None = None,
) -> RunResult:
    """One OS process per role on this machine, over zenoh; the same run directory (``wiring``:
    peers, or clients of a router as across containers or hosts)."""
    run_id = run_id or new_run_id()
    check_fmus(scenario)  # (no run directory for a run that cannot start)
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = write_scenario_files(scenario, run_dir)
    if wiring.via_router:
        plan = router_plan(
            scenario,
            lease_ms=wiring.lease_ms,
            auth_dir=run_dir if wiring.auth else None,
            run_id=run_id,
            port=wiring.router_port,
            tls_dir=wiring.tls_dir,
        )
    else:
        plan = bus_plan(scenario, lease_ms=wiring.lease_ms)
    specs = process_specs(scenario_file, scenario, run_dir, run_id, plan, quiet or progress is None)
    laws = law_path(scenario)
    if uses_ros2(scenario):  # (its bridges' ROS environment: loopback, the run's domain)
        laws = {**ros_defaults(run_id, run_dir), **laws}
    hooks = instrument or Instrument()
    for sp in specs:
        sp.delay_s = hooks.delays.get(sp.name, 0.0)
        sp.prefix = [*hooks.wrap.get(sp.name, []), *sp.prefix]
        sp.extra_env = {**laws, **sp.extra_env}
    return supervise(scenario, specs, run_dir, quiet)


def law_path(scenario: Scenario) -> dict[str, str]:
    """The environment that lets the processes import the scenario's own law modules: they read
    the resolved scenario from the run directory, so the modules beside the scenario's file
    reach them on ``PYTHONPATH`` (nothing where no law stands there)."""
    where = law_directory(scenario)
    if where is None:
        return {}
    modules = {r.controller.law.partition(":")[0] for r in scenario.robots}
    if not any((where / f"{m}.py").is_file() for m in modules):
        return {}
    return {"PYTHONPATH": os.pathsep.join(filter(None, [str(where), os.environ.get("PYTHONPATH")]))}


def _stderr_fd() -> int | None:
    try:
        return sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):
        return None


def supervise(
    scenario: Scenario, specs: Sequence[ProcessSpec], run_dir: Path, quiet: bool = False
) -> RunResult:
    """Start the processes, restart the planned ones, wait, and complete the plant's manifest
    with the launcher's view (every process, its exit code; planned deaths are not failures)."""
    stop = StopFlag().install()
    t0 = time.monotonic()
    procs = launch(specs, echo_plant=None if quiet else _stderr_fd())
    restarter = Restarter(scenario, specs) if scenario.outages() else None
    codes = wait_all(procs, stop, restarter=restarter)
    manifest = read_manifest(run_dir)
    if not manifest:
        lost = (
            f"the plant could not write its output in {run_dir} (its message says which file and "
            "why: above, or in logs/plant.log)"
            if codes.get("plant") == EXIT_OUTPUT
            else "the plant wrote no manifest (it crashed before the end; see logs/plant.log)"
        )
        manifest = {"status": "aborted", "error": lost}
    planned = restarter.down if restarter is not None else set()
    failed = {
        n: c for n, c in codes.items() if c != 0 and not (n in planned and c == -signal.SIGKILL)
    }
    current = restarter.specs if restarter is not None else {sp.name: sp for sp in specs}
    rows = [
        (sp, p, "killed as planned")
        for sp, p in (restarter.retired if restarter is not None else [])
    ]
    rows += [
        (current[sp.name], procs[sp.name], "killed as planned" if sp.name in planned else "")
        for sp in specs
    ]
    manifest["launcher"] = {
        "wall_s": time.monotonic() - t0,
        "processes": [
            {
                "name": sp.name,
                "role": sp.role,
                "pid": p.pid,
                "exit_code": p.returncode,
                "command": ["formation", *sp.args],
                "log": str(sp.log),
                **({"note": note} if note else {}),
            }
            for sp, p, note in rows
        ],
    }
    status = manifest.get("status", "aborted")
    error = manifest.get("error")
    if stop:  # the user stopped it: what each process said of the others' ends is its echo
        ticks = manifest.get("timings", {}).get("ticks")
        at = f" after {ticks} ticks" if ticks is not None else ""
        manifest["status"], manifest["error"] = "interrupted", f"interrupted by {stop.signal}{at}"
        manifest["stopped_processes"] = {n: c for n, c in codes.items() if c != 0}
        if unwritten := try_write_manifest(run_dir, manifest):
            print(f"formation: {unwritten}", file=sys.stderr)
        return RunResult(run_dir, "interrupted", manifest["error"], manifest)
    if status == "ok" and failed:
        status = "aborted"
        error = "processes exited with errors: " + exit_codes(failed)
    elif failed:
        error = (error or "run failed") + " [exit codes: " + exit_codes(failed) + "]"
    manifest["status"] = status
    manifest["error"] = error
    if unwritten := try_write_manifest(run_dir, manifest):
        status, error = "aborted", f"{error}; {unwritten}" if error else unwritten
    return RunResult(run_dir, status, error, manifest)
