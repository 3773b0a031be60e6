"""In-process layout against a vectorised numpy floor, chapter-3 scenario (60 s, dt = 0.01 s).

The floor integrates the same law 3.A, reference and RK4 with the command held, as one
numpy array program with no messages, codec or trace. Prints ticks/s of both and the ratio.

    python benchmarks/bench_inprocess.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import run_inprocess
from scenarios import graph as graphs
from scenarios import load_scenario


def floor(scenario_name: str = "ch3_consensus") -> tuple[float, float]:
    """Ticks/s of the vectorised floor, and its final pattern error (a sanity check)."""
    s = load_scenario(scenario_name)
    ids = list(s.ids)
    lap = graphs.laplacian(graphs.adjacency(ids, s.graph.edges))
    b = np.array([1.0 if s.is_pinned(i) else 0.0 for i in ids])
    p = np.array([r.offset for r in s.robots])
    x = np.array([r.initial for r in s.robots], dtype=float)
    d = s.robots[0].params["d_m"]
    alpha = s.robots[0].controller.params["alpha"]
    ref = s.reference
    assert ref is not None
    dt = s.time.dt_s
    ticks = s.time.ticks

    def f(xx: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        th = xx[:, 2]
        c, sn = np.cos(th), np.sin(th)
        return np.stack([v * c - d * w * sn, v * sn + d * w * c, w], axis=1)

    def fr(t: float, r: np.ndarray) -> np.ndarray:
        v, w = ref.v.value(t), ref.w.value(t)
        return np.array(
            [
                v * math.cos(r[2]) - d * w * math.sin(r[2]),
                v * math.sin(r[2]) + d * w * math.cos(r[2]),
                w,
            ]
        )

    r0 = np.array(ref.initial, dtype=float)
    t0 = time.perf_counter()
    for k in range(ticks + 1):
        t = k * dt
        v0, w0 = ref.v.value(t), ref.w.value(t)
        rd = np.array(
            [
                v0 * math.cos(r0[2]) - d * w0 * math.sin(r0[2]),
                v0 * math.sin(r0[2]) + d * w0 * math.cos(r0[2]),
            ]
        )
        xi = x[:, :2] - p
        sc = lap @ xi + b[:, None] * (xi - r0[:2])
        u = rd - alpha * sc
        th = x[:, 2]
        c, sn = np.cos(th), np.sin(th)
        v = c * u[:, 0] + sn * u[:, 1]
        w = (-sn * u[:, 0] + c * u[:, 1]) / d
        if k == ticks:
            break
        k1 = f(x, v, w)
        k2 = f(x + dt / 2 * k1, v, w)
        k3 = f(x + dt / 2 * k2, v, w)
        k4 = f(x + dt * k3, v, w)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        q1 = fr(t, r0)
        q2 = fr(t + dt / 2, r0 + dt / 2 * q1)
        q3 = fr(t + dt / 2, r0 + dt / 2 * q2)
        q4 = fr(t + dt, r0 + dt * q3)
        r0 = r0 + dt / 6 * (q1 + 2 * q2 + 2 * q3 + q4)
    wall = time.perf_counter() - t0
    err = float(np.max(np.linalg.norm(x[:, :2] - p - r0[:2], axis=1)))
    return (ticks + 1) / wall, err


def inprocess(scenario_name: str = "ch3_consensus") -> tuple[float, float]:
    s = load_scenario(scenario_name)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = run_inprocess(s, Path(tmp) / "run")
        wall = time.perf_counter() - t0
    assert result.ok, result.error
    return (s.time.ticks + 1) / wall, result.manifest["timings"]["ticks_per_s"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {platform.processor() or '?'}; python "
        f"{platform.python_version()}; message path {MESSAGE_PATH}; numpy {np.__version__}"
    )
    fl = max(floor()[0] for _ in range(args.repeat))
    ip = [inprocess() for _ in range(args.repeat)]
    best_total = max(x[0] for x in ip)
    best_loop = max(x[1] for x in ip)
    print(f"numpy floor (vectorised 3.A + RK4, no messages): {fl:10.0f} ticks/s")
    print(f"in-process layout, whole run (setup + trace):    {best_total:10.0f} ticks/s")
    print(f"in-process layout, tick loop (manifest timing):  {best_loop:10.0f} ticks/s")
    print(f"ratio floor / in-process (whole run): {fl / best_total:.2f}x  (target: at most 5x)")


if __name__ == "__main__":
    main()
