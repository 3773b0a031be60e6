"""docker compose against the processes layout, with and without a router, on one machine.

Each round runs the same scenario (chapter 3 by default) as
- ``processes``: ``formation run`` (peers on 127.0.0.1, no router);
- ``router``: ``formation run --router`` (every process a client of one zenoh router);
- ``compose``: ``docker compose up`` of the file ``formation compose`` writes (the router's
  topology, each process in its own container on a bridge network);
- ``compose-host`` (with ``--host-network``): the same containers on the host's network (the
  router reached on 127.0.0.1): what the bridge network costs.
and prints each one's ticks/s (the plant's, from the manifest: ticking only, start and end
excluded), medians over the rounds and each layout's ratio to ``router`` within a round.

    eval "$(../shared/tools/docker-engine)"   # or any Docker engine with compose v2
    python benchmarks/bench_compose.py [--scenario ch3_consensus] [--ticks 2000] [--repeat 3]
                                       [--host-network]

The image is built first (``docker compose build``; cached after the first time).
``--host-network`` publishes the router on the host's port 7447, which must be free.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path
from statistics import median

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import run_processes
from formation.deploy.compose import compose_files
from formation.run.processes import Wiring
from scenarios import load_scenario

ROOT = Path(__file__).resolve().parents[1]
HOST_NETWORK = """\
x-host: &host
  network_mode: host
  extra_hosts: ["router:127.0.0.1"]
services:
"""


def _rate(manifest: dict) -> float:
    if manifest["status"] != "ok":
        raise RuntimeError(manifest["error"])
    return float(manifest["timings"]["ticks_per_s"])


def launched(name: str, sets: list[str], router: bool) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        r = run_processes(
            load_scenario(name, sets), Path(tmp) / "run", quiet=True, wiring=Wiring(router=router)
        )
        return _rate(r.manifest)


def composed(name: str, sets: list[str], host_network: bool) -> float:
    scenario = load_scenario(name, sets)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "runs").mkdir()
        os.chmod(d / "runs", 0o777)
        files = ["-f", str(d / "docker-compose.yml")]
        (d / "docker-compose.yml").write_text(compose_files(scenario, name, sets)[0])
        if host_network:
            services = ["router", "plant", *(["reference"] if scenario.reference else [])]
            services += [f"agent-{r.lower()}" for r in scenario.ids]
            text = HOST_NETWORK + "".join(f"  {s}:\n    <<: *host\n" for s in services)
            (d / "host.yml").write_text(text)
            files += ["-f", str(d / "host.yml")]
        base = ["docker", "compose", "-p", f"bench-{os.getpid()}", *files]
        base += ["--project-directory", str(d)]
        try:
            out = subprocess.run(
                [*base, "up", "--no-build", "--exit-code-from", "plant"],
                capture_output=True,
                text=True,
                timeout=900,
            )
            if out.returncode != 0:
                raise RuntimeError(out.stdout[-2000:] + out.stderr[-2000:])
            return _rate(json.loads((d / "runs" / scenario.name / "manifest.json").read_text()))
        finally:
            subprocess.run([*base, "down", "--timeout", "5"], capture_output=True, timeout=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenario", default="ch3_consensus")
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--host-network", action="store_true")
    args = ap.parse_args()
    dt = load_scenario(args.scenario).time.dt_s
    sets = [f"time.duration_s={args.ticks * dt:g}"]
    build = ["docker", "compose", "-f", str(ROOT / "docker-compose.yml"), "build", "-q"]
    subprocess.run(build, check=True, timeout=1800)
    layouts = {
        "processes": lambda: launched(args.scenario, sets, router=False),
        "router": lambda: launched(args.scenario, sets, router=True),
        "compose": lambda: composed(args.scenario, sets, host_network=False),
    }
    if args.host_network:
        layouts["compose-host"] = lambda: composed(args.scenario, sets, host_network=True)
    rates: dict[str, list[float]] = {k: [] for k in layouts}
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores; python "
        f"{platform.python_version()}; message path {MESSAGE_PATH}; {args.scenario}, "
        f"{args.ticks} ticks, median of {args.repeat} rounds"
    )
    for i in range(args.repeat):
        t0 = time.monotonic()
        for k, run in layouts.items():
            rates[k].append(run())
        row = "  ".join(f"{k} {v[-1]:.0f}" for k, v in rates.items())
        print(f"round {i + 1} ({time.monotonic() - t0:.0f} s): {row}", flush=True)
    print(f"{'layout':<14}{'ticks/s':>9}{'vs router':>11}")
    for k, v in rates.items():
        ratio = median(a / b for a, b in zip(v, rates["router"]))
        print(f"{k:<14}{median(v):>9.0f}{ratio:>10.0%}")


if __name__ == "__main__":
    main()
