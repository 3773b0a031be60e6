"""A run over a real network with real delay and loss (``formation realnet``).

The hub namespace holds the router, the plant and the reference; each robot's controller runs in
its own namespace and reaches the router over its own emulated link (``formation.deploy.netemu``): a
measurement or a command crosses one link, a neighbour's shared state two (robot j to the hub,
the hub to robot i). Needs root, iproute2 and /dev/net/tun.

In lockstep (the default clock) the result is the deterministic one whatever the network does:
delay and loss only slow the run down. Free-running (``run.clock = "wall"``, what ``formation
realnet`` uses unless told ``--lockstep``), the real network's timing acts on the controllers:
compare with the simulated model of the same delay and loss (``benchmarks/realnet_vs_model.py``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path
from typing import Any, Self

from formation.deploy.netemu import MAX_LINKS, NET, hub_address, ip
from formation.run.manifest import RunResult, new_run_id, write_manifest
from formation.run.process import PYTHON
from formation.run.processes import process_specs, supervise, write_scenario_files
from formation.run.wiring import router_plan
from primitives.errors import CosimError
from scenarios.schema import Scenario

ROUTER_PORT = 7447


def size_problems(scenario: Scenario) -> list[str]:
    """Why the emulated network cannot hold ``scenario``'s robots (one link a robot, each a
    subnet of its own: at most ``MAX_LINKS``)."""
    n = len(scenario.robots)
    if n <= MAX_LINKS:
        return []
    why = f"{n} robots: an emulated network holds at most {MAX_LINKS}, one link a robot"
    return [f"{why} (robot i's is {NET}.i.0/24)"]


def realnet_problems() -> list[str]:
    """Why this machine cannot run an emulated network (empty if it can)."""
    out = []
    if os.geteuid() != 0:
        out.append("needs root (network namespaces and TUN devices)")
    if shutil.which("ip") is None:
        out.append("needs iproute2 (the ip command)")
    if not os.path.exists("/dev/net/tun"):
        out.append("needs /dev/net/tun")
    return out


class Namespaces:
    """A hub namespace and one per robot, removed on exit."""

    def __init__(self, n: int, tag: str | None = None) -> None:
        tag = tag or f"{os.getpid() % 100000}"
        self.hub = f"rn{tag}-hub"
        self.spokes = [f"rn{tag}-{i}" for i in range(1, n + 1)]

    def __enter__(self) -> Self:
        try:
            for ns in [self.hub, *self.spokes]:
                ip("netns", "add", ns)
                ip("-n", ns, "link", "set", "lo", "up")
        except OSError:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        for ns in [self.hub, *self.spokes]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def run_realnet(
    scenario: Scenario,
    run_dir: Path,
    delay_ms: float,
    loss: float,
    seed: int = 0,
    quiet: bool = True,
) -> RunResult:
    """Run ``scenario`` with every robot behind its own emulated link of ``delay_ms`` one-way
    delay and ``loss`` packet loss (each direction)."""
    if problems := realnet_problems() + size_problems(scenario):
        raise CosimError("an emulated network: " + "; ".join(problems))
    run_id = new_run_id()
    run_dir.mkdir(parents=True, exist_ok=True)
    scenario_file = write_scenario_files(scenario, run_dir)
    with Namespaces(len(scenario.ids)) as ns:
        emu = subprocess.Popen(
            [
                *PYTHON,
                "-m",
                "formation.deploy.netemu",
                "--hub",
                ns.hub,
                "--spokes",
                ",".join(ns.spokes),
                "--delay-ms",
                str(delay_ms),
                "--loss",
                str(loss),
                "--seed",
                str(seed),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            line = emu.stdout.readline().strip() if emu.stdout else ""
            if line != "ready":
                emu.kill()
                raise CosimError(
                    f"the network emulator did not start: {line} {emu.communicate()[1].strip()}"
                )
            plan = router_plan(scenario, host="127.0.0.1", port=ROUTER_PORT)
            plan["router"] = replace(plan["router"], listen=(f"tcp/0.0.0.0:{ROUTER_PORT}",))
            for i, r in enumerate(scenario.ids, start=1):
                plan[f"agent-{r}"] = replace(
                    plan[f"agent-{r}"], connect=(f"tcp/{hub_address(i)}:{ROUTER_PORT}",)
                )
            specs = process_specs(scenario_file, scenario, run_dir, run_id, plan, quiet=quiet)
            where = {f"agent-{r}": ns.spokes[i] for i, r in enumerate(scenario.ids)}
            for sp in specs:
                sp.prefix = ["ip", "netns", "exec", where.get(sp.name, ns.hub)]
            result = supervise(scenario, specs, run_dir, quiet)
        finally:
            if emu.poll() is None:
                emu.terminate()
            out, _ = emu.communicate(timeout=10)
    counters: dict[str, Any] = {}
    for ln in out.splitlines():
        if ln.startswith("{"):
            counters = json.loads(ln)
    result.manifest["network_emulator"] = {
        "delay_ms": delay_ms,
        "loss": loss,
        "seed": seed,
        **counters,
        "topology": "hub (router, plant, reference) and one namespace per robot, one link each",
    }
    write_manifest(run_dir, result.manifest)
    return result
