"""FMU robots against native ones: ticks/s of the six-robot chapter-3 scenario (in-process
layout, 60 s at dt = 0.01 s), and the cost of one FMU robot's step (set/doStep/get): in one call
through plant._fmi_step where it is built, and through fmpy's three calls.

    python benchmarks/bench_fmu.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time
from pathlib import Path

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import run_inprocess
from plant.fmu import FmuRobot
from scenarios import load_scenario


def run(backend: str) -> float:
    s = load_scenario("ch3_consensus", [f'robot.backend="{backend}"'])
    with tempfile.TemporaryDirectory() as tmp:
        r = run_inprocess(s, Path(tmp) / "r")
    assert r.ok, r.error
    return float(r.manifest["timings"]["ticks_per_s"])


def step_cost(through_fmpy: bool, n: int = 20000) -> float | None:
    s = load_scenario("ch3_consensus", ['robot.backend="fmu"'])
    robot = FmuRobot(s.robots[0], 1)
    if not through_fmpy and robot._fast is None:
        robot.close()
        return None
    if through_fmpy:
        robot._fast = None  # (the fallback where plant._fmi_step is not built)
    t0 = time.perf_counter()
    for k in range(n):
        robot.step((1.0, 0.1), k * 0.01, 0.01)
        robot.measure()
    dt = (time.perf_counter() - t0) / n
    robot.close()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}; python {platform.python_version()}; message path "
        f"{MESSAGE_PATH}"
    )
    native = max(run("native") for _ in range(args.repeat))
    fmu = max(run("fmu") for _ in range(args.repeat))
    print(f"native robots: {native:8.0f} ticks/s ({1e6 / native:6.1f} us/tick)")
    print(f"FMU robots:    {fmu:8.0f} ticks/s ({1e6 / fmu:6.1f} us/tick)")
    print(f"FMU cost per tick: {100 * (native / fmu - 1):+.1f} % (target: at most +20 %)")
    fast = step_cost(through_fmpy=False)
    fmpy = step_cost(through_fmpy=True) or 0.0
    one_call = "not built" if fast is None else f"{fast * 1e6:.1f} us"
    print(
        f"one FMU step (set/doStep/get): in one call {one_call}, through fmpy {fmpy * 1e6:.1f} us"
    )


if __name__ == "__main__":
    main()
