"""How long reading a trace takes, and the memory it needs, as robots and ticks grow: a trace of
N robots and K ticks (five states, two commands and two telemetry values a robot, as law 3.A
writes) is written with the plant's ``TraceWriter``, then ``Trace.load`` reads it in a process
of its own, whose peak resident memory is taken from the kernel.

    python benchmarks/bench_trace.py [--sizes 6x6000 100x1000 1000x1000 1000x6000 10000x50]

Prints, for each size, the file's size, the load's seconds and the reader's peak memory: all
of it, and its own (anonymous, sampled every 20 ms) without the pages of files, since the
trace is mapped, not read, and the kernel drops those pages when memory is short; beside the
arrays' own size (what the loaded trace holds).
"""

from __future__ import annotations

import argparse
import platform
import random
import subprocess
import sys
import tempfile
from pathlib import Path

LOAD = """
import resource, sys, threading, time
from plant import Trace

peak_anon = [0.0]  # (the process's own memory, its files' pages aside: sampled; 0: unknown)

def sample():
    while True:
        try:
            status = open("/proc/self/status").read().split("RssAnon:")[1]
        except (OSError, IndexError):
            return
        anon = float(status.split()[0]) / 1024
        peak_anon[0] = max(peak_anon[0], anon)
        time.sleep(0.02)

threading.Thread(target=sample, daemon=True).start()
t0 = time.perf_counter()
tr = Trace.load(sys.argv[1])
dt = time.perf_counter() - t0
time.sleep(0.05)
size = tr.state.nbytes + tr.command.nbytes + sum(a.nbytes for a in tr.telemetry.values())
own = peak_anon[0] or float("nan")
print(dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, own, size / 2**20)
"""


def write(path: Path, n: int, ticks: int) -> None:
    from plant.trace import TraceWriter

    rng = random.Random(1)
    robots = [f"r{j + 1}" for j in range(n)]
    w = TraceWriter(path, {"robots": robots, "ticks": ticks - 1, "scenario": {}})
    for k in range(ticks):
        states = [[rng.random() for _ in range(5)] for _ in range(n)]
        commands = [[rng.random(), rng.random()] for _ in range(n)]
        telemetry = [{"s_x": rng.random(), "s_y": rng.random()} for _ in range(n)]
        w.tick(k, k * 0.01, states, commands, telemetry, [0.0] * 7)
    w.end(ticks - 1, "ok")
    w.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sizes = ["6x6000", "100x1000", "1000x1000", "1000x6000", "10000x50"]
    ap.add_argument("--sizes", nargs="+", default=sizes)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_version()}")
    print("robots x ticks   file MB   load s   peak MB   its own   arrays MB")
    with tempfile.TemporaryDirectory() as tmp:
        for size in args.sizes:
            n, ticks = (int(x) for x in size.split("x"))
            path = Path(tmp) / f"{size}.msgpack"
            write(path, n, ticks)
            root = Path(__file__).resolve().parents[1]
            out = subprocess.run(
                [sys.executable, "-c", LOAD, str(path)],
                capture_output=True,
                text=True,
                check=True,
                cwd=root,
            ).stdout.split()
            load_s, peak_mb, own_mb, arrays_mb = (float(x) for x in out)
            file_mb = path.stat().st_size / 2**20
            print(
                f"{n:>6} x {ticks:<6} {file_mb:>9.1f} {load_s:>8.2f} {peak_mb:>9.0f} "
                f"{own_mb:>9.0f} {arrays_mb:>11.1f}"
            )
            path.unlink()


if __name__ == "__main__":
    main()
