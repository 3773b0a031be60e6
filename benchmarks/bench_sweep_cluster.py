"""Sweep throughput: runs per second on the local pool and on a dask cluster, against workers.

A sweep of ``--runs`` chapter-3 runs (in-process layout, ``--duration`` s each), on the local
pool with 1..N workers and on ``--cluster local:N`` for 1..N; then the cluster's cost per task
(a task that does nothing, on a warm cluster) and the size of one run's files sent back by a
worker without shared storage: the figures docs/deployment.md extrapolates from.

    python benchmarks/bench_sweep_cluster.py [--runs 16] [--duration 10] [--max-workers 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import run_sweep
from formation.experiments.cluster import pack


def sweep_rate(runs: int, duration: float, workers: int, cluster: str | None) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sweep(
            "ch3_consensus",
            [f"controller.alpha={','.join(str(1 + i / 100) for i in range(runs))}"],
            None,
            Path(tmp) / "sweep",
            [f"time.duration_s={duration}"],
            where=cluster if cluster is not None else workers,
            progress=False,
        )
        return runs / (time.perf_counter() - t0)


def task_overhead(n: int = 2000) -> float:
    """Seconds per task of the scheduler and a worker, for a task that does nothing."""
    from distributed import Client, LocalCluster

    with (
        LocalCluster(n_workers=1, threads_per_worker=1, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        client.gather(client.map(abs, range(100), pure=False))  # warm
        t0 = time.perf_counter()
        client.gather(client.map(abs, range(n), pure=False))
        return (time.perf_counter() - t0) / n


def run_size(duration: float) -> int:
    from formation import run_inprocess
    from scenarios import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        r = run_inprocess(
            load_scenario("ch3_consensus", [f"time.duration_s={duration}"]), Path(tmp) / "r"
        )
        from formation.observe.report import report

        report([r.run_dir])
        return len(pack(r.run_dir))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--max-workers", type=int, default=os.cpu_count() or 1)
    a = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(f"message path: {MESSAGE_PATH}")
    print(f"{a.runs} runs of ch3_consensus, {a.duration:g} s each ({a.duration / 0.01:.0f} ticks)")
    print(f"{'workers':>8} {'pool runs/s':>12} {'cluster runs/s':>15}")
    for n in range(1, a.max_workers + 1):
        pool = sweep_rate(a.runs, a.duration, n, None)
        dask = sweep_rate(a.runs, a.duration, n, f"local:{n}")
        print(f"{n:>8} {pool:>12.2f} {dask:>15.2f}")
    print(f"cluster cost per task (no-op task, warm cluster): {task_overhead() * 1e3:.2f} ms")
    print(
        f"one run's files sent back without shared storage: {run_size(a.duration) / 1024:.0f} KiB"
    )


if __name__ == "__main__":
    main()
