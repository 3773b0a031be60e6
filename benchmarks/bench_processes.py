"""Processes layout over zenoh against a bare-zenoh floor with the same messages per tick.

For the chapter-3 scenario and generated rings of N = 6, 12, 24, 48 robots: ticks/s and
barrier latency p50/p99 of ``formation run --layout processes`` (from the manifest), and
ticks/s of the floor (benchmarks/zenoh_floor.py: bare zenoh processes, the same links and
the same plant->robot, robot->neighbours, robot->plant messages, no codec/law/trace).

    python benchmarks/bench_processes.py [--sizes 6 12 24 48] [--ticks 1000] [--repeat 3]
                                         [--stock-floor] [--codec-floor]

Each round runs ours, then each floor. A ratio is the median over the rounds of ours against
the floor of the same round, with its range over the rounds: the machine's speed drifts by
20 % or more within minutes, and one-second runs differ by as much, so the range says how far
one figure can be trusted.

``--codec-floor`` adds the floor whose messages are ours, built, encoded and decoded by the
project's codec at every put and delivery: between it and the floor is what the wire format
costs, between it and ours what the nodes (bookkeeping, law, dynamics, trace) cost.

``start s`` is the start barrier (the plant up until tick 0: every process started, connected
and ready); ``+ s`` is everything of ``formation run`` that is not ticking (launch, start,
end, exit), median of the runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from statistics import median

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from bus.zenoh_transport import DEFAULT_RUNTIME
from formation import ring_scenario, run_processes
from formation.run.wiring import bus_plan
from scenarios import Scenario, build_scenario, load_scenario

HERE = Path(__file__).resolve().parent


def floor(
    scenario: Scenario,
    ticks: int,
    stock: bool = False,
    codec: bool = False,
    wrap: dict[str, list[str]] | None = None,
) -> float:
    """Ticks/s of the bare zenoh floor for this scenario's graph and reference.

    The floor runs zenoh as the project's processes do (its runtime threads, a kept thread
    state per callback thread, robots and reference as SCHED_BATCH), so the ratio is the cost
    of what the project adds; ``stock`` runs it as zenoh comes (default runtime, plain
    callbacks, default scheduling), a program using zenoh naively; ``codec`` builds, encodes
    and decodes every message with the project's codec (what the wire format costs). ``wrap``
    runs processes named as ours are (``plant``, ``agent-r5``, ``reference``) under a command."""
    wrap = wrap or {}
    env = _floor_env(stock, codec)
    plan = bus_plan(scenario)
    prefix = f"floor/{uuid.uuid4().hex[:8]}"
    ids = list(scenario.ids)
    index = {r: i for i, r in enumerate(ids)}

    def argv(name: str, role: str, before: list[str], after: list[str]) -> list[str]:
        """``zenoh_floor.py ROLE BEFORE... LISTEN CONNECT_JSON AFTER...`` of process ``name``."""
        bc = plan[name]
        return [
            *wrap.get(name, []),
            sys.executable,
            str(HERE / "zenoh_floor.py"),
            role,
            *before,
            bc.listen[0],
            json.dumps(list(bc.connect)),
            *after,
        ]

    procs = []
    for r in ids:
        neighbours = json.dumps([index[j] for j in scenario.neighbours[r]])
        pinned = "1" if scenario.is_pinned(r) else "0"
        cmd = argv(f"agent-{r}", "robot", [str(index[r])], [neighbours, prefix, pinned])
        procs.append(subprocess.Popen(cmd, stderr=subprocess.DEVNULL, env=env))
    pinned_ids = json.dumps([index[r] for r in scenario.graph.pinned])
    procs.append(
        subprocess.Popen(argv("reference", "reference", [], [prefix, pinned_ids]), env=env)
    )
    plant = argv("plant", "plant", [str(len(ids)), str(ticks)], [prefix])
    out = subprocess.run(plant, capture_output=True, text=True, timeout=900, env=env)
    for p in procs:
        try:
            p.wait(timeout=60 if wrap else 10)  # (a profiled process writes its profile on exit)
        except subprocess.TimeoutExpired:
            p.kill()
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return float(json.loads(out.stdout.strip().splitlines()[-1])["ticks_per_s"])


def _floor_env(stock: bool, codec: bool) -> dict[str, str]:
    """The floor's environment: zenoh's runtime as ours (or as it comes), the options."""
    env = {
        **os.environ,
        "FLOOR_ADOPT": "0" if stock else "1",
        "FLOOR_BATCH": "0" if stock else "1",
        "FLOOR_CODEC": "1" if codec else "0",
    }
    if stock:
        env.pop("ZENOH_RUNTIME", None)
    else:
        env.setdefault("ZENOH_RUNTIME", DEFAULT_RUNTIME)
    return env


def ours(scenario: Scenario) -> dict[str, float]:
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        r = run_processes(scenario, Path(tmp) / "run", quiet=True)
        total = time.monotonic() - t0
    if not r.ok:
        raise RuntimeError(r.error)
    t = r.manifest["timings"]
    return {
        "ticks_per_s": t["ticks_per_s"],
        "p50_ms": t["barrier_ms"]["p50"],
        "p99_ms": t["barrier_ms"]["p99"],
        "start_s": t["start_wait_s"],
        "overhead_s": total - t["wall_s"],
    }


def versus(ours_rates: list[float], floor_rates: list[float]) -> str:
    """The floor's median rate, and ours against it: the median of the ratios of each round's
    runs (one after the other, so the machine's drift hits both alike) and their range."""
    ratios = sorted(o / f for o, f in zip(ours_rates, floor_rates))
    ratio = f"{median(ratios):.0%} ({ratios[0]:.0%}-{ratios[-1]:.0%})"
    return f"{median(floor_rates):>11.0f}{ratio:>17}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", type=int, nargs="*", default=[6, 12, 24, 48])
    ap.add_argument("--ticks", type=int, default=1000)
    ap.add_argument(
        "--repeat", type=int, default=3, help="rounds (ours, then each floor); medians are shown"
    )
    ap.add_argument(
        "--stock-floor",
        action="store_true",
        help="also run the floor with zenoh as it comes (default runtime, plain callbacks)",
    )
    ap.add_argument(
        "--codec-floor",
        action="store_true",
        help="also run the floor with our payloads, encoded and decoded by our codec",
    )
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores; python "
        f"{platform.python_version()}; message path {MESSAGE_PATH}; median of {args.repeat}"
    )
    cases: list[tuple[str, Scenario]] = [
        (
            "ch3_consensus (6)",
            load_scenario("ch3_consensus", [f"time.duration_s={args.ticks * 0.01:g}"]),
        )
    ]
    for n in args.sizes:
        cases.append(
            (
                f"ring_{n}",
                build_scenario(ring_scenario(n, duration_s=args.ticks * 0.01), f"ring_{n}"),
            )
        )
    more_head = f"{'stock t/s':>11}{'ratio (range)':>17}" if args.stock_floor else ""
    more_head += f"{'codec t/s':>11}{'ratio (range)':>17}" if args.codec_floor else ""
    print(
        f"{'scenario':<20}{'msgs/tick':>10}{'ours t/s':>10}{'p50 ms':>9}{'p99 ms':>9}"
        f"{'floor t/s':>11}{'ratio (range)':>17}{'us/msg':>9}"
        f"{'start s':>9}{'+ s':>7}{more_head}"
    )
    for name, sc in cases:
        n = len(sc.robots)
        msgs = 3 * n + 2  # measurement, shared and command per robot; clock and reference state
        runs = []
        floors: dict[str, list[float]] = {"floor": [], "stock": [], "codec": []}
        for _ in range(args.repeat):  # interleaved, so drifting machine load hits both alike
            runs.append(ours(sc))
            floors["floor"].append(floor(sc, sc.time.ticks))
            if args.stock_floor:
                floors["stock"].append(floor(sc, sc.time.ticks, stock=True))
            if args.codec_floor:
                floors["codec"].append(floor(sc, sc.time.ticks, codec=True))
            print(
                f"  {name}, round {len(runs)}: ours {runs[-1]['ticks_per_s']:.0f} ticks/s, "
                + ", ".join(f"{k} {v[-1]:.0f}" for k, v in floors.items() if v),
                file=sys.stderr,
                flush=True,
            )
        rates = [r["ticks_per_s"] for r in runs]

        o = sorted(runs, key=lambda r: r["ticks_per_s"])[len(runs) // 2]
        per_msg = 1e6 / (o["ticks_per_s"] * msgs)
        more = "".join(
            versus(rates, floors[k]) for k in ("stock", "codec") if floors[k]
        )  # the floors asked for
        start = median([r["start_s"] for r in runs])
        extra = median([r["overhead_s"] for r in runs])
        print(
            f"{name:<20}{msgs:>10}{o['ticks_per_s']:>10.0f}{o['p50_ms']:>9.2f}{o['p99_ms']:>9.2f}"
            f"{versus(rates, floors['floor'])}"
            f"{per_msg:>9.0f}{start:>9.2f}{extra:>7.2f}{more}",
            flush=True,
        )
        time.sleep(0.5)


if __name__ == "__main__":
    main()
