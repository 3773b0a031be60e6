"""The processes of a run, each a role over its own zenoh session: ``formation plant``,
``formation agent``, ``formation reference`` and ``formation router``.

Each opens one session, serves its node until it finishes (dispatching messages, firing
deadlines, honouring SIGTERM and SIGINT, which Docker and the launcher send) and returns its
exit status: 0 for a good run.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bus.config import BusConfig
from bus.keys import run_prefix
from bus.transport import Node, Transport
from formation.run.signals import STOP_SIGNALS, StopFlag
from primitives.errors import OutputError
from scenarios.schema import Scenario

# how the project starts a process of its own: -P keeps the working directory off the module path,
# so that a user's folder named like a package of ours (scenarios/, say) never shadows it
PYTHON = (sys.executable, "-P")
EXIT_OUTPUT = 74  # the plant could not write its output (sysexits' EX_IOERR)

LINGER_S = 3.0  # how long a finished process keeps serving, so that its last messages leave
# how long, after the end, a controller or the reference waits for the plant to go
END_WAIT_S = 120.0


# The longest a serving loop sleeps. Nodes wake it when they finish or their next deadline
# moves earlier, token changes and stop signals wake it too: this is only a safety net (a loop
# that polls often costs every process a wake-up each time).
POLL_S = 1.0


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
                on_stop(stop.reason())
                return
            deadline = node.next_deadline()
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                node.on_deadline(now)
                continue
        timeout = POLL_S if deadline is None else min(POLL_S, max(deadline - now, 0.0))
        transport.poll(timeout)


def linger(
    transport: Transport,
    until: Callable[[], bool],
    stop: StopFlag | None = None,
    timeout_s: float = LINGER_S,
) -> None:
    """Keep dispatching until ``until()``, a stop signal or the timeout (last messages leave)."""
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


def plant_main(
    scenario: Scenario,
    run_dir: Path,
    run_id: str,
    bus: BusConfig,
    progress: Any = None,
    layout: str = "processes",
    after: Callable[[Path], None] | None = None,
) -> int:
    """The plant process: returns its exit status (0 for a good run).

    ``after`` (the report: summary and figures) runs once the trace and the manifest are
    written, before the session closes: the other processes wait for the plant to go, so that
    a container runtime stopping everything once one of them has exited stops nothing early.
    """
    from formation.run.inprocess import make_plant  # (the plant's side only)

    run_dir.mkdir(parents=True, exist_ok=True)
    # (a stop signal while the FMUs are made interrupts their making: Python's own handlers)
    plant = make_plant(scenario, run_id, run_prefix(run_id), run_dir, progress)
    plant.via_router = bus.mode == "client"
    stop = StopFlag().install()
    stop.hooks.append(plant.interrupt)
    recorded = False
    unwritten = False  # the trace or the manifest could not be written

    def record() -> None:
        nonlocal recorded, unwritten
        if not recorded:
            recorded = True
            plant.close()
            try:
                _write_plant_manifest(plant, scenario, layout, run_id, bus, run_dir)
            except OutputError as exc:
                unwritten = True
                plant.status = "aborted"
                plant.error = f"{plant.error}; {exc}" if plant.error else str(exc)

    try:

        def stopped(reason: str) -> None:
            plant.abort(reason)
            if plant.status == "aborted" and plant.error == reason:
                plant.status = "interrupted"  # (a stop, not a failure of the run's)

        with open_transport(bus) as transport:  # type: ignore[attr-defined]
            try:
                serve(plant, transport, stop, stopped)
            finally:
                record()
            if after is not None:
                after(run_dir)
            for sig in STOP_SIGNALS:  # nothing is left to stop: leave as done
                signal.signal(sig, signal.SIG_IGN)
    finally:
        record()
    if plant.status == "interrupted":
        return 128 + signal.Signals[stop.signal or "SIGTERM"].value
    if plant.error:
        with contextlib.suppress(OSError):  # (its log may be on the disk that is full)
            print(f"formation plant: run failed: {plant.error}", file=sys.stderr, flush=True)
        return EXIT_OUTPUT if unwritten or plant.writer.failed is not None else 1
    return 0


def _write_plant_manifest(
    plant: Any, scenario: Scenario, layout: str, run_id: str, bus: BusConfig, run_dir: Path
) -> None:
    from formation.run.manifest import plant_manifest, write_manifest

    manifest = plant_manifest(plant, scenario, layout, run_id, run_prefix(run_id))
    manifest["bus"] = {
        "mode": bus.mode,
        "connect": list(bus.connect),
        "listen": list(bus.listen),
        "gossip": bus.gossip,
    }
    write_manifest(run_dir, manifest)


def yield_on_wakeup() -> None:
    """Schedule this process (and the threads it starts after this) as SCHED_BATCH.

    In a lockstep run a controller (or the reference) woken by a message no longer preempts
    the process that is running (the plant in the middle of putting a tick's measurements,
    or another controller in its handler): each runs its handler through instead of being
    switched out and back, with cold caches both times. The plant stays SCHED_OTHER and is
    still scheduled at once when the last command wakes it (docs/performance.md has the
    figures). Free-running runs keep the default: there a controller must answer within a
    tick of real time.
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
    node.via_router = bus.mode == "client"
    stop = StopFlag().install()
    if not node.scenario.run.free_running:
        yield_on_wakeup()  # before the session: zenoh's threads inherit it
    with open_transport(bus) as transport:  # type: ignore[attr-defined]
        serve(node, transport, stop, node.fail)
        # the end, good or not: wait for the plant to go (it writes its report first)
        linger(transport, lambda: ("plant", "plant") not in node.alive, stop, END_WAIT_S)
    if node.error:
        print(f"formation {label}: {node.error}", file=sys.stderr)
        return 1
    return 0


def agent_main(scenario: Scenario, robot_id: str, run_id: str, bus: BusConfig) -> int:
    from agents.node import AgentNode

    node = AgentNode(scenario, robot_id, run_id, run_prefix(run_id))
    return _peer_main(node, bus, f"agent {robot_id}")


def supervise_agent(
    argv: Sequence[str], scenario: Scenario, robot_id: str, run_id: str, bus: BusConfig
) -> int:
    """``formation agent --restart-planned``: the controller of ``robot_id`` as a child process
    (``formation ARGV``), started again each time the fault plan kills it and restarts it, as
    the launcher does on one machine; for a container, whose process must outlive the kill (a
    runtime that ends the run when one of its containers exits would end it there). Killed for
    good, it stays until the plant has gone. Returns the last child's exit status (0 for the
    planned kills)."""
    plan = [o for o in scenario.outages() if o.robot == robot_id]
    stop = StopFlag().install()
    kills = 0
    while True:
        child = subprocess.Popen([*PYTHON, "-m", "formation", *argv])
        stop.wake = functools.partial(child.send_signal, signal.SIGTERM)  # a stop reaches it
        code = child.wait()
        if code != -signal.SIGKILL or kills >= len(plan):
            return code
        kills += 1
        if stop:
            return 0
        if plan[kills - 1].until is None:  # killed for good, as planned
            wait_for_the_plant(run_id, bus, stop)
            return 0


def wait_for_the_plant(run_id: str, bus: BusConfig, stop: StopFlag) -> None:
    """Until the run's plant has gone (or a stop signal; or, if it is not seen at all, for
    ``END_WAIT_S``)."""
    from bus.keys import Keys

    key = Keys(run_prefix(run_id)).alive("plant", "plant")
    seen: list[bool] = []

    def on_token(k: str, present: bool) -> None:
        if k == key:
            seen.append(present)

    end = time.monotonic() + END_WAIT_S
    with open_transport(bus) as transport:  # type: ignore[attr-defined]
        stop.wake = transport.wake
        transport.watch_tokens(key, on_token)
        while not stop:
            with transport.locked():
                if (seen and not seen[-1]) or (not seen and time.monotonic() > end):
                    return
            transport.poll(POLL_S)


def reference_main(scenario: Scenario, run_id: str, bus: BusConfig) -> int:
    from agents.reference import ReferenceNode

    node = ReferenceNode(scenario, run_id, run_prefix(run_id))
    return _peer_main(node, bus, "reference")


def router_main(bus: BusConfig, until_run: str | None = None) -> int:
    """A zenoh router until stopped, or (``until_run``) until that run is over."""
    from bus.keys import Keys
    from bus.zenoh_transport import run_router

    stop = StopFlag().install()
    print(f"formation router: listening on {', '.join(bus.listen)}", file=sys.stderr, flush=True)
    plant = Keys(run_prefix(until_run)).alive("plant", "plant") if until_run else None
    run_router(bus, lambda: bool(stop), until_gone=plant)
    if until_run:
        print(f"formation router: the run {until_run} is over", file=sys.stderr, flush=True)
    return 0
