"""The processes layout: each role in its own OS process over zenoh.

Entry points (``formation plant|agent|reference``) each open one zenoh session, run their
node until it finishes and exit 0 for a good run. ``run_processes`` is the launcher of
``formation run --layout processes``: it writes the resolved scenario into the run
directory, picks a port per process, wires the zenoh links the graph needs (plant <-> every
agent and the reference; reference <-> the pinned agents; agent <-> its neighbours), starts
every process (spawned: fork + exec, no session is open in the launcher), shows the plant's
progress, collects exit codes and completes the manifest.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from bus.cli import BusConfig
from bus.keys import run_prefix
from bus.transport import Node, Transport
from scenarios.schema import Scenario

if TYPE_CHECKING:  # the plant's and the launcher's side: a controller process does not import it
    from formation.launch import RunResult

SCENARIO_FILE = "scenario.json"
AGENT_SCENARIO_FILE = "scenario-agents.json"  # the same without what only the plant may know
LINGER_S = 3.0
# The longest a serving loop sleeps. Nodes wake it when they finish or their next deadline
# moves earlier, token changes and stop signals wake it too: this is only a safety net. (At
# 0.05 s, the polls of a ring of 48 robots were 1000 wake-ups a second on two cores, one for
# every five messages, each with cold caches; see the README's performance section.)
POLL_S = 1.0


class StopFlag:
    """Set by SIGTERM/SIGINT; the loop turns it into a clean stop (``wake`` rouses it)."""

    def __init__(self) -> None:
        self.signal: str | None = None
        self.wake: Callable[[], None] | None = None

    def install(self) -> StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.signal = signal.Signals(signum).name
        if self.wake is not None:
            # from another thread: the handler runs on the main thread, which may hold the
            # lock that waking takes (then a call from here would never return)
            threading.Thread(target=self.wake, daemon=True).start()

    def __bool__(self) -> bool:
        return self.signal is not None


def serve(node: Node, transport: Transport, stop: StopFlag, on_stop: Callable[[str], None]) -> None:
    """Run a node until it finishes: dispatch events, fire deadlines, honour signals."""
    stop.wake = transport.wake
    with transport.locked():
        node.start(transport)
    while True:
        with transport.locked():
            if node.finished:
                return
            if stop:
                on_stop(f"stopped by {stop.signal}")
                return
            deadline = node.next_deadline()
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                node.on_deadline(now)
                continue
        timeout = POLL_S if deadline is None else min(POLL_S, max(deadline - now, 0.0))
        transport.poll(timeout)


def linger(transport: Transport, until: Callable[[], bool], stop: StopFlag | None = None, timeout_s: float = LINGER_S) -> None:
    """Keep dispatching until ``until()``, a stop signal or the timeout (lets last messages leave)."""
    if stop is not None:
        stop.wake = transport.wake
    end = time.monotonic() + timeout_s
    while (now := time.monotonic()) < end:
        with transport.locked():
            if until() or stop:
                return
        transport.poll(min(POLL_S, end - now))


def open_transport(bus: BusConfig) -> Transport:
    from bus.zenoh_transport import ZenohTransport

    return ZenohTransport(bus)


def plant_main(scenario: Scenario, run_dir: Path, run_id: str, bus: BusConfig, progress: Any = None, layout: str = "processes") -> int:
    """The plant process: returns its exit status (0 for a good run)."""
    from formation.launch import make_plant, plant_manifest, write_manifest

    prefix = run_prefix(run_id)
    stop = StopFlag().install()
    run_dir.mkdir(parents=True, exist_ok=True)
    plant = make_plant(scenario, run_id, prefix, run_dir, progress)
    try:
        with open_transport(bus) as transport:  # type: ignore[attr-defined]
            serve(plant, transport, stop, plant.abort)
    finally:
        plant.close()
        manifest = plant_manifest(plant, scenario, layout, run_id, prefix)
        manifest["bus"] = {"mode": bus.mode, "connect": list(bus.connect), "listen": list(bus.listen), "gossip": bus.gossip}
        write_manifest(run_dir, manifest)
    if plant.error:
        print(f"formation plant: run failed: {plant.error}", file=sys.stderr)
        return 1
    return 0


def yield_on_wakeup() -> None:
    """Schedule this process (and the threads it starts after this) as SCHED_BATCH.

    In a lockstep run a controller (or the reference) woken by a message no longer preempts
    the process that is running (the plant in the middle of putting a tick's measurements,
    or another controller in its handler): each runs its handler through instead of being
    switched out and back, with cold caches both times. The plant stays SCHED_OTHER and is
    still scheduled at once when the last command wakes it. Measured (alternating runs):
    chapter 3 +5-15 % ticks/s, rings of 12 and 24 robots +15-25 %. Free-running
    runs keep the default: there a controller must answer within a tick of real time.
    No privilege is needed; where the OS has no SCHED_BATCH this does nothing.
    """
    batch = getattr(os, "SCHED_BATCH", None)
    if batch is None or not hasattr(os, "sched_setscheduler"):
        return
    try:
        os.sched_setscheduler(0, batch, os.sched_param(0))
    except OSError:  # a sandbox that refuses it: the run is only slower
        pass


def _peer_main(node: Any, bus: BusConfig, label: str) -> int:
    stop = StopFlag().install()
    if not node.scenario.run.free_running:
        yield_on_wakeup()  # before the session: zenoh's threads inherit it
    with open_transport(bus) as transport:  # type: ignore[attr-defined]
        serve(node, transport, stop, node.fail)
        if node.error is None:
            linger(transport, lambda: ("plant", "plant") not in node.alive, stop)
    if node.error:
        print(f"formation {label}: {node.error}", file=sys.stderr)
        return 1
    return 0


def agent_main(scenario: Scenario, robot_id: str, run_id: str, bus: BusConfig) -> int:
    from agents.node import AgentNode

    node = AgentNode(scenario, robot_id, run_id, run_prefix(run_id))
    return _peer_main(node, bus, f"agent {robot_id}")


def reference_main(scenario: Scenario, run_id: str, bus: BusConfig) -> int:
    from agents.reference import ReferenceNode

    node = ReferenceNode(scenario, run_id, run_prefix(run_id))
    return _peer_main(node, bus, "reference")


# --- the launcher ---------------------------------------------------------------------


def free_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """n distinct free TCP ports on ``host`` (bound, read, released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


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


def link_plan(scenario: Scenario) -> dict[str, set[str]]:
    """Which processes need a direct zenoh link: process name -> partners."""
    links: dict[str, set[str]] = {n: set() for n in process_names(scenario)}

    def link(a: str, b: str) -> None:
        links[a].add(b)
        links[b].add(a)

    for r in scenario.ids:
        link("plant", f"agent-{r}")
    if scenario.reference is not None:
        link("plant", "reference")
        for r in scenario.graph.pinned:
            link("reference", f"agent-{r}")
    for u, v in scenario.graph.edges:
        link(f"agent-{u}", f"agent-{v}")
    return links


def router_plan(
    scenario: Scenario, host: str = "127.0.0.1", lease_ms: int | None = None, port: int | None = None, auth_dir: Path | None = None,
    run_id: str | None = None, tls_dir: Path | None = None,
) -> dict[str, BusConfig]:
    """Every process a client of one router at ``host`` (as across containers or hosts).

    With ``auth_dir``, the router accepts only the usrpwd credentials it lists in
    ``auth_dir/credentials`` (written there, mode 0600): one user and a random password per process;
    and it enforces the access-control rules of the graph (``auth_dir/acl.json``, see ``bus.acl``)
    on the keys of ``run_id`` (of any run if None).

    With ``tls_dir`` (certificates the user supplies: ``ca.pem``, and ``NAME.pem``/``NAME.key`` for
    the router and every process), the links are TLS with mutual authentication; the rules then
    also name each process by its certificate's common name (its process name).
    """
    port = port or free_ports(1, host)[0]
    names = process_names(scenario)
    creds = write_security(scenario, auth_dir, run_id, tls=tls_dir is not None) if auth_dir is not None else {}
    proto = "tls" if tls_dir is not None else "tcp"

    def tls(name: str) -> dict[str, Any]:  # BusConfig's tls_ca, tls_cert and tls_key
        if tls_dir is None:
            return {}
        return {"tls_ca": tls_dir / "ca.pem", "tls_cert": tls_dir / f"{name}.pem", "tls_key": tls_dir / f"{name}.key"}

    plan = {
        "router": BusConfig(
            mode="router", listen=(f"{proto}/{host}:{port}",), lease_ms=lease_ms,
            auth_file=auth_dir / CREDENTIALS_FILE if auth_dir is not None else None,
            acl_file=auth_dir / ACL_FILE if auth_dir is not None else None, **tls("router"),
        )
    }
    for n in names:
        plan[n] = BusConfig(mode="client", connect=(f"{proto}/{host}:{port}",), lease_ms=lease_ms,
                            user=n if creds else None, password=creds.get(n), **tls(n))
    return plan


def process_names(scenario: Scenario) -> list[str]:
    """The processes of a run, by the names the launcher, credentials and rules use."""
    return ["plant"] + (["reference"] if scenario.reference is not None else []) + [f"agent-{r}" for r in scenario.ids]


def tls_problems(scenario: Scenario, tls_dir: Path) -> list[str]:
    """Which of the certificate files ``router_plan`` expects in ``tls_dir`` are missing."""
    if not tls_dir.is_dir():
        return [f"not a directory (it should hold ca.pem and NAME.pem/NAME.key for {', '.join(['router', *process_names(scenario)])})"]
    wanted = ["ca.pem", *(f"{n}.{ext}" for n in ["router", *process_names(scenario)] for ext in ("pem", "key"))]
    return [f"missing {f}" for f in wanted if not (tls_dir / f).is_file()]


CREDENTIALS_FILE = "credentials"
ACL_FILE = "acl.json"


def write_security(scenario: Scenario, out_dir: Path, run_id: str | None = None, tls: bool = False) -> dict[str, str]:
    """A router's security files for ``scenario``, in ``out_dir``; returns user -> password.

    ``credentials``: one usrpwd user per process (``plant``, ``reference``, ``agent-<id>``) with a
    random password, mode 0600. ``acl.json``: the graph's access-control rules (``bus.acl``) on
    the keys of ``run_id``, or of any run if None; with ``tls``, a process must also present a
    client certificate whose common name is its name.
    """
    import secrets

    from bus.acl import access_control, permissions
    from bus.keys import Keys

    creds = {n: secrets.token_hex(12) for n in process_names(scenario)}
    out_dir.mkdir(parents=True, exist_ok=True)
    auth_file = out_dir / CREDENTIALS_FILE
    auth_file.touch(mode=0o600)
    auth_file.chmod(0o600)
    auth_file.write_text("".join(f"{u}:{p}\n" for u, p in creds.items()))
    keys = Keys(run_prefix(run_id) if run_id else run_prefix("*"))
    (out_dir / ACL_FILE).write_text(json.dumps(access_control(permissions(scenario, keys), keys, cert_common_names=tls), indent=1) + "\n")
    return creds


def router_main(bus: BusConfig) -> int:
    from bus.zenoh_transport import run_router

    stop = StopFlag().install()
    print(f"formation router: listening on {', '.join(bus.listen)}", file=sys.stderr, flush=True)
    run_router(bus, lambda: bool(stop))
    return 0


def bus_plan(scenario: Scenario, host: str = "127.0.0.1", lease_ms: int | None = None) -> dict[str, BusConfig]:
    """Per process: listen on its own port, connect to the partners listed before it."""
    links = link_plan(scenario)
    order = list(links)
    ports = dict(zip(order, free_ports(len(order), host)))
    plan = {}
    for i, name in enumerate(order):
        earlier = [p for p in order[:i] if p in links[name]]
        plan[name] = BusConfig(
            mode="peer",
            listen=(f"tcp/{host}:{ports[name]}",),
            connect=tuple(f"tcp/{host}:{ports[p]}" for p in earlier),
            gossip=False,
            lease_ms=lease_ms,
        )
    return plan


def write_scenario_files(scenario: Scenario, run_dir: Path) -> Path:
    """The resolved scenario for the plant, and a copy without plant-only values for the others."""
    path = run_dir / SCENARIO_FILE
    path.write_text(json.dumps(scenario.to_dict(), indent=2) + "\n")
    (run_dir / AGENT_SCENARIO_FILE).write_text(json.dumps(scenario.agent_view().to_dict(), indent=2) + "\n")
    return path


def process_specs(
    scenario_file: Path, scenario: Scenario, run_dir: Path, run_id: str, plan: dict[str, BusConfig], quiet: bool
) -> list[ProcessSpec]:
    agents_file = scenario_file.parent / AGENT_SCENARIO_FILE
    if not agents_file.exists():
        agents_file = scenario_file
    specs = [ProcessSpec("plant", "plant", ["plant", str(scenario_file), "--run-id", run_id, "--out", str(run_dir), *(["--quiet"] if quiet else []), *plan["plant"].to_args()])]
    common = [str(agents_file), "--run-id", run_id]
    if scenario.reference is not None:
        specs.append(ProcessSpec("reference", "reference", ["reference", *common, *plan["reference"].to_args()]))
    for r in scenario.ids:
        specs.append(ProcessSpec(f"agent-{r}", "agent", ["agent", *common, "--robot", r, *plan[f"agent-{r}"].to_args()]))
    if "router" in plan:
        specs.insert(0, ProcessSpec("router", "router", ["router", *plan["router"].to_args()]))
    logs = run_dir / "logs"
    for sp in specs:
        sp.log = logs / f"{sp.name}.log"
    return specs


def launch(specs: Sequence[ProcessSpec], plant_stderr: Any = None) -> dict[str, subprocess.Popen[bytes]]:
    """Start the processes (in order, honouring each one's delay)."""
    procs: dict[str, subprocess.Popen[bytes]] = {}
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    start = time.monotonic()
    for sp in sorted(specs, key=lambda s: s.delay_s):
        wait = start + sp.delay_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        assert sp.log is not None
        sp.log.parent.mkdir(parents=True, exist_ok=True)
        log = open(sp.log, "wb")  # noqa: SIM115 - the child writes it for its whole life
        stderr = plant_stderr if (sp.role == "plant" and plant_stderr is not None) else log
        procs[sp.name] = subprocess.Popen(
            [*sp.prefix, sys.executable, "-m", "formation.cli", *sp.args],
            stdout=log,
            stderr=stderr,
            stdin=subprocess.DEVNULL,
            env={**env, **sp.extra_env},
        )
        log.close()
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
            if sp is None or sp.role != "agent" or name in self.down or p.poll() is None or p.returncode != -signal.SIGKILL:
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
            fresh = dataclasses.replace(sp, log=sp.log.with_name(f"{name}.restart{n + 1}.log") if sp.log else None, delay_s=0.0)
            self.specs[name] = fresh
            procs[name] = launch([fresh])[name]


def wait_all(
    procs: dict[str, subprocess.Popen[bytes]], stop: StopFlag, grace_s: float = 8.0, restarter: Restarter | None = None
) -> dict[str, int]:
    """Wait for the plant, then the others; forward a stop signal; kill what hangs."""
    forwarded = False
    plant = procs["plant"]
    while plant.poll() is None:
        if restarter is not None:
            restarter.check(procs)
        if stop and not forwarded:
            for p in procs.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            forwarded = True
        time.sleep(0.05)
    end = time.monotonic() + grace_s
    for name, p in procs.items():
        if name == "router":
            continue
        while p.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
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
            codes[name] = -9
        else:
            codes[name] = int(p.returncode)
    return codes


def run_processes(
    scenario: Scenario,
    run_dir: Path,
    progress: Any = None,
    run_id: str | None = None,
    quiet: bool = False,
    lease_ms: int | None = None,
    delays: dict[str, float] | None = None,
    wrap: dict[str, list[str]] | None = None,
    router: bool = False,
    auth: bool = False,
    router_port: int | None = None,
    tls_dir: Path | None = None,
) -> RunResult:
    """One OS process per role on this machine, over zenoh; the same run directory.

    With ``router``, a zenoh router process starts first and every other process is its client
    (the topology of containers or several hosts); else peers wired along the graph. ``delays``
    starts named processes (``plant``, ``agent-r1``, ...) that many seconds late; ``wrap`` runs
    them under a command (a profiler: ``{"agent-r5": ["valgrind", "--tool=callgrind"]}``).
    """
    from formation.launch import new_run_id

    run_id = run_id or new_run_id()
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = write_scenario_files(scenario, run_dir)
    if router or auth or tls_dir is not None:
        plan = router_plan(scenario, lease_ms=lease_ms, auth_dir=run_dir if auth else None, run_id=run_id, port=router_port,
                           tls_dir=tls_dir)
    else:
        plan = bus_plan(scenario, lease_ms=lease_ms)
    specs = process_specs(scenario_file, scenario, run_dir, run_id, plan, quiet or progress is None)
    for sp in specs:
        sp.delay_s = (delays or {}).get(sp.name, 0.0)
        sp.prefix = [*(wrap or {}).get(sp.name, []), *sp.prefix]
    return supervise(scenario, specs, run_dir, quiet)


def supervise(scenario: Scenario, specs: Sequence[ProcessSpec], run_dir: Path, quiet: bool = False) -> RunResult:
    """Start the processes, restart the planned ones, wait, and complete the plant's manifest
    with the launcher's view (every process, its exit code; planned deaths are not failures)."""
    from formation.launch import RunResult, read_manifest, write_manifest

    stop = StopFlag().install()
    t0 = time.monotonic()
    procs = launch(specs, plant_stderr=None if quiet else sys.stderr)
    restarter = Restarter(scenario, specs) if scenario.outages() else None
    codes = wait_all(procs, stop, restarter=restarter)
    manifest = read_manifest(run_dir)
    if not manifest:
        manifest = {"status": "aborted", "error": "the plant wrote no manifest (it crashed before the end; see logs/plant.log)"}
    planned = restarter.down if restarter is not None else set()
    failed = {n: c for n, c in codes.items() if c != 0 and not (n in planned and c == -signal.SIGKILL)}
    current = restarter.specs if restarter is not None else {sp.name: sp for sp in specs}
    rows = [(sp, p, "killed as planned") for sp, p in (restarter.retired if restarter is not None else [])]
    rows += [(current[sp.name], procs[sp.name], "killed as planned" if sp.name in planned else "") for sp in specs]
    manifest["launcher"] = {
        "wall_s": time.monotonic() - t0,
        "processes": [
            {"name": sp.name, "role": sp.role, "pid": p.pid, "exit_code": p.returncode, "command": ["formation", *sp.args],
             "log": str(sp.log), **({"note": note} if note else {})}
            for sp, p, note in rows
        ],
    }
    status = manifest.get("status", "aborted")
    error = manifest.get("error")
    if status == "ok" and failed:
        status = "aborted"
        error = "processes exited with errors: " + ", ".join(f"{n} ({c})" for n, c in failed.items())
    elif failed:
        error = (error or "run failed") + " [exit codes: " + ", ".join(f"{n} {c}" for n, c in failed.items()) + "]"
    if stop:
        error = (error or "") + f" (interrupted by {stop.signal})"
    manifest["status"] = status
    manifest["error"] = error
    write_manifest(run_dir, manifest)
    return RunResult(run_dir, status, error, manifest)
