"""FMU robots against native ones: ticks/s of the six-robot chapter-3 scenario (in-process
layout, 60 s at dt = 0.01 s) with native robots, with FMU robots in their host process (the
default) and with FMU robots in the plant's process (``FORMATION_FMU_ISOLATION=off``), in
alternating rounds; and the cost of one FMU robot's step (set/doStep/get): in one call through
plant.fmu._fmi_step where it is built, and through fmpy's three calls.

    python benchmarks/bench_fmu.py [--rounds 5] [--duration 60]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import run_inprocess
from plant.fmu.host import ISOLATION_ENV
from plant.fmu.instance import FmuInstance
from plant.fmu.mapping import resolve
from scenarios import load_scenario


def run(backend: str, isolation: str, duration: float) -> float:
    os.environ[ISOLATION_ENV] = isolation
    s = load_scenario(
        "ch3_consensus", [f'robot.backend="{backend}"', f"time.duration_s={duration}"]
    )
    with tempfile.TemporaryDirectory() as tmp:
        r = run_inprocess(s, Path(tmp) / "r")
    assert r.ok, r.error
    return float(r.manifest["timings"]["ticks_per_s"])


def step_cost(one_call: bool, n: int = 20000) -> float | None:
    s = load_scenario("ch3_consensus", ['robot.backend="fmu"'])
    m, problems = resolve(s.robots[0], 1)
    assert m is not None, problems
    instance = FmuInstance(m.plan(), one_call=one_call)
    if one_call and instance.stepper is None:
        instance.close()
        return None
    t0 = time.perf_counter()
    for k in range(n):
        instance.step(1.0, 0.1, k * 0.01, 0.01)
    dt = (time.perf_counter() - t0) / n
    instance.close()
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores; python "
        f"{platform.python_version()}; message path {MESSAGE_PATH}"
    )
    kinds = {
        "native": ("native", "on"),
        "FMU, isolated": ("fmu", "on"),
        "FMU, in the plant": ("fmu", "off"),
    }
    rates: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(args.rounds):  # alternating, so that the machine's drift falls on every kind
        for kind, (backend, isolation) in kinds.items():
            rates[kind].append(run(backend, isolation, args.duration))
    native = statistics.median(rates["native"])
    for kind, got in rates.items():
        med = statistics.median(got)
        extra = "" if kind == "native" else f"  cost per tick {100 * (native / med - 1):+.1f} %"
        print(
            f"{kind:18s} {med:8.0f} ticks/s median of {len(got)} ({1e6 / med:6.1f} us/tick; "
            f"best {max(got):.0f}){extra}"
        )
    print("target: FMU robots, isolated, at most +10 % per tick")
    fast = step_cost(one_call=True)
    fmpy = step_cost(one_call=False) or 0.0
    one_call = "not built" if fast is None else f"{fast * 1e6:.1f} us"
    print(
        f"one FMU step (set/doStep/get): in one call {one_call}, through fmpy {fmpy * 1e6:.1f} us"
    )


if __name__ == "__main__":
    main()
