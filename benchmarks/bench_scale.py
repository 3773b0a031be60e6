"""How a run's cost grows with its number of robots: law 3.A on rings (robots 1 and n/2+1
pinned) and on random geometric graphs of mean degree 6, in the in-process layout at
N = 10 ... 10,000 and as processes at N = 12 ... 100.

    python benchmarks/bench_scale.py [--inprocess 10 100 1000 10000] [--processes 12 48 100]
                                     [--ticks 500] [--graphs ring geometric] [--flat ROUNDS]

Each run is ``formation run`` in a process of its own. Per run: ticks/s and the cost per robot
and tick (the ticks' wall time from the manifest), start-up (the command's wall time less the
ticks'), peak memory (the largest sum of the RSS of the run's processes seen during the run,
sampled every 0.2 s), and, in-process, the vectorised numpy floor of the same law
on the same graph (no messages, codec or trace) and the ratio to it. 10,000 robots run 50 ticks.

``--flat ROUNDS``: only the in-process ring of 100 and of 1,000 robots, one after the other,
ROUNDS times (a shared machine's speed drifts within minutes, so sizes are compared round by
round): the cost per robot and tick of each, its median and best, and the ratio of 1,000's to
100's (the issue's bound: 1.2); beside each round and at the end, what this machine charges for
memory then (the time to visit an object among others filling 8 MB, and 1 ... 16 MB): the
instructions a robot-tick are the same at both sizes, and the rest of the difference is there.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy import sparse

from formation.experiments.generate import geometric_scenario, ring_scenario
from scenarios import load_scenario


def scenario_data(graph: str, n: int, ticks: int) -> dict[str, Any]:
    duration = ticks * 0.01
    if graph == "ring":
        return ring_scenario(n, duration_s=duration, chords=False, pinned=[0, n // 2])
    return geometric_scenario(n, duration_s=duration)


def floor(path: Path, ticks: int) -> float:
    """Ticks/s of law 3.A on the scenario's graph as one sparse numpy program (Euler steps of
    the front-point unicycle: a floor, not the same numbers)."""
    s = load_scenario(path)
    ids = list(s.ids)
    index = {r: i for i, r in enumerate(ids)}
    n = len(ids)
    rows = [index[a] for a, b in s.graph.edges] + [index[b] for a, b in s.graph.edges]
    cols = [index[b] for a, b in s.graph.edges] + [index[a] for a, b in s.graph.edges]
    adj = sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    pinned = np.array([1.0 if s.is_pinned(i) else 0.0 for i in ids])
    lb = sparse.diags(np.asarray(adj.sum(axis=1)).ravel() + pinned) - adj
    p = np.array([r.offset for r in s.robots])
    x = np.array([r.initial for r in s.robots], dtype=float)
    d, alpha, dt = 0.2, 1.0, s.time.dt_s
    r0 = np.zeros(2)
    t0 = time.perf_counter()
    for k in range(ticks):
        e = x[:, :2] - p
        sx = lb @ e - pinned[:, None] * r0
        c, sn = np.cos(x[:, 2]), np.sin(x[:, 2])
        u = np.array([1.0, 0.0]) - alpha * sx
        v = c * u[:, 0] + sn * u[:, 1]
        w = (-sn * u[:, 0] + c * u[:, 1]) / d
        x = x + dt * np.stack([v * c - d * w * sn, v * sn + d * w * c, w], axis=1)
        r0 = r0 + dt * np.array([1.0, 0.0])
    return ticks / (time.perf_counter() - t0)


class RssWatch:
    """The largest sum of the RSS of the processes whose command line names ``tag``."""

    def __init__(self, tag: str) -> None:
        self.tag, self.peak_mb = tag, 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._stop.wait(0.2):
            total = 0
            for p in Path("/proc").iterdir():
                if not p.name.isdigit():
                    continue
                try:
                    if self.tag.encode() not in (p / "cmdline").read_bytes():
                        continue
                    for line in (p / "status").read_text().splitlines():
                        if line.startswith("VmRSS:"):
                            total += int(line.split()[1])
                except OSError:
                    continue
            self.peak_mb = max(self.peak_mb, total / 1024)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join()
        return self.peak_mb


def run(path: Path, out: Path, layout: str) -> dict[str, float]:
    cmd = [sys.executable, "-m", "formation", "run", str(path), "--layout", layout]
    cmd += ["--out", str(out), "--quiet", "--no-report", "--force"]
    watch = RssWatch(str(out))
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    total = time.perf_counter() - t0
    peak = watch.stop()
    if r.returncode != 0:
        raise SystemExit(f"{path.name} ({layout}) failed:\n{r.stderr[-2000:]}")
    t = json.loads((out / "manifest.json").read_text())["timings"]
    return {
        "ticks_per_s": t["ticks_per_s"],
        "wall_s": t["wall_s"],
        "start_s": total - t["wall_s"],
        "start_barrier_s": t["start_wait_s"],
        "peak_mb": peak,
    }


def flatness(rounds: int, ticks: int) -> None:
    """Alternating rings of 100 and 1,000 robots: per robot and tick, round by round."""
    import statistics

    sizes = {100: ticks, 1000: ticks}  # (the same ticks: the first ones cost the most)
    per: dict[int, list[float]] = {n: [] for n in sizes}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for n, t in sizes.items():
                path = Path(tmp) / f"ring_{n}.json"
                path.write_text(json.dumps(scenario_data("ring", n, t)))
                got = run(path, Path(tmp) / f"run-{n}-{r}", "inprocess")
                per[n].append(1e6 / (got["ticks_per_s"] * n))
            sizes_us = "  ".join(f"N={n} {per[n][-1]:.1f} us" for n in sizes)
            print(f"round {r + 1}: {sizes_us}  (an object among 8 MB: {visit_ns(8):.0f} ns)")
    med = {n: statistics.median(v) for n, v in per.items()}
    best = {n: min(v) for n, v in per.items()}
    ratios = [b / a for a, b in zip(per[100], per[1000])]
    for label, v in (("median", med), ("best", best)):
        print(
            f"{label}: N=100 {v[100]:.1f} us, N=1000 {v[1000]:.1f} us, ratio {v[1000] / v[100]:.2f}"
        )
    print(
        f"ratio round by round: median {statistics.median(ratios):.2f}, "
        f"range {min(ratios):.2f} .. {max(ratios):.2f}"
    )
    memory_curve()


class _Probe:
    __slots__ = ("a", "b", "c")

    def __init__(self, i: int) -> None:
        self.a, self.b, self.c = i, [float(i)], 0.0


def visit_ns(mb: float) -> float:
    """What this machine charges for memory, the reason a large formation costs more a robot
    than a small one for the same instructions: the time to visit one object (and the two it
    holds) in random order among objects filling ``mb`` MB, best of three passes."""
    import random

    probes = [_Probe(i) for i in range(int(mb * 1e6 / 200))]  # (about 200 bytes each)
    random.Random(1).shuffle(probes)
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for p in probes:
            p.c = p.a + p.b[0]
        best = min(best, (time.perf_counter() - t0) / len(probes))
    return best * 1e9


def memory_curve(sizes_mb: tuple[float, ...] = (1, 2, 4, 8, 16)) -> None:
    costs = ", ".join(f"{mb:g} MB {visit_ns(mb):.0f} ns" for mb in sizes_mb)
    print(f"this machine, visiting an object among others filling: {costs}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--inprocess", type=int, nargs="*", default=[10, 100, 1000, 10000])
    ap.add_argument("--processes", type=int, nargs="*", default=[12, 48, 100])
    ap.add_argument("--ticks", type=int, default=500)
    ap.add_argument("--graphs", nargs="+", default=["ring", "geometric"])
    ap.add_argument("--flat", type=int, metavar="ROUNDS", help="alternate rings of 100 and 1,000")
    args = ap.parse_args()
    py = platform.python_version()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {py}")
    if args.flat:
        flatness(args.flat, args.ticks)
        return
    head = (
        f"{'layout':<10} {'graph':<10} {'N':>6} {'ticks':>5} {'ticks/s':>9} {'us/robot-tick':>13}"
    )
    print(f"{head} {'start s':>8} {'barrier s':>9} {'peak MB':>8} {'floor t/s':>10} {'ratio':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for layout, sizes in (("inprocess", args.inprocess), ("processes", args.processes)):
            for graph in args.graphs:
                for n in sizes:
                    ticks = 50 if n >= 10000 else args.ticks
                    path = Path(tmp) / f"{graph}_{n}.json"
                    path.write_text(json.dumps(scenario_data(graph, n, ticks)))
                    r = run(path, Path(tmp) / f"run-{layout}-{graph}-{n}", layout)
                    per = 1e6 / (r["ticks_per_s"] * n)
                    fl = floor(path, min(ticks, 200)) if layout == "inprocess" else float("nan")
                    ratio = fl / r["ticks_per_s"] if layout == "inprocess" else float("nan")
                    print(
                        f"{layout:<10} {graph:<10} {n:>6} {ticks:>5} {r['ticks_per_s']:>9.1f} "
                        f"{per:>13.1f} {r['start_s']:>8.2f} {r['start_barrier_s']:>9.2f} "
                        f"{r['peak_mb']:>8.0f} {fl:>10.0f} {ratio:>6.1f}",
                        flush=True,
                    )


if __name__ == "__main__":
    main()
