"""Where a tick's CPU goes, in the processes layout and in its floor: per process role and per
component (the Python interpreter, zenoh, the kernel, msgspec, the C library, ...).

Runs the scenario as ``formation run`` does and the bare-zenoh floor of bench_processes.py
(the same processes, links and messages per tick), interleaved, ``--repeat`` times. In each
run, after ``--warmup`` seconds, it reads every process's CPU time from /proc over
``--window`` seconds: CPU per tick is that over the ticks the run makes in the window (its
mean rate). Then the same run again, sampled over the window by Linux perf (``perf record -a
-e cpu-clock``: the software clock, no hardware counters needed), for each component's share
of the samples of the run's processes; its µs per tick is that share of the first run's CPU
per tick. (The sampling interrupts cost the sampled processes time of their own, 15-25 % on
this virtual machine, which is why the CPU figures come from a run without them.) Without
perf (not installed, or not allowed to sample) only the per-role tables are shown.

    python benchmarks/profile_processes.py [--size N] [--ticks T] [--warmup S] [--window S]
                                           [--repeat R] [--codec-floor]

``--size 0`` (the default) is the chapter-3 scenario; N > 0 a generated ring of N robots.
The run must last past the window: ``--ticks`` is the run's length (by default 72000 / N
ticks, 12000 for six robots: 10-30 s on this machine); a run that ends inside the window is an
error saying so.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench_processes import MESSAGE_PATH, floor, ours  # (first: it chooses the message path)

from formation import ring_scenario
from scenarios import Scenario, build_scenario, load_scenario

HZ = os.sysconf("SC_CLK_TCK")
PERIOD_NS = 1_000_003  # a sample every this much time on each CPU (a fixed period, so samples
# count time; odd, so it does not beat with the ticks)

# shared object (as perf names it) -> component; the first pattern found in the name wins
COMPONENTS = (
    ("__mypyc", "our compiled code (mypyc)"),
    ("libpython", "python interpreter"),
    ("/bin/python", "python interpreter"),
    ("zenoh", "zenoh"),
    ("[kernel", "kernel"),
    ("msgspec", "msgspec"),
    ("msgpack", "msgpack"),
    ("numpy", "numpy"),
    ("fmpy", "fmu"),
    (".fmu", "fmu"),
    ("libc.so", "C library"),
    ("libm.so", "C library"),
    ("ld-linux", "C library"),
    ("[vdso]", "C library"),
)


def component(dso: str) -> str:
    for pattern, name in COMPONENTS:
        if pattern in dso:
            return name
    return "other"


def role_of(cmdline: list[str]) -> str | None:
    """The role of one of the run's processes (ours: ``-m formation ROLE``; the floor:
    ``zenoh_floor.py ROLE``), None for anything else."""
    for i, arg in enumerate(cmdline):
        if arg == "formation" and i + 1 < len(cmdline):
            return cmdline[i + 1]
        if arg.endswith("zenoh_floor.py") and i + 1 < len(cmdline):
            return "agent" if cmdline[i + 1] == "robot" else cmdline[i + 1]
    return None


def stat(pid: int | str) -> list[str]:
    """The fields of /proc/PID/stat after the command name (state, ppid, ...; utime is [11]).
    Raises OSError for a process that has ended."""
    return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()


def children() -> dict[int, str]:
    """This process's children that are processes of a run: pid -> role."""
    me = os.getpid()
    out = {}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            ppid = int(stat(name)[1])
            cmdline = (
                Path(f"/proc/{name}/cmdline").read_bytes().decode(errors="replace").split("\0")
            )
        except OSError:
            continue
        role = role_of(cmdline)
        if ppid == me and role is not None:
            out[int(name)] = role
    return out


def cpu_s(pids: dict[int, str]) -> dict[int, float]:
    """Each live process's CPU time so far (user + system), seconds."""
    out = {}
    for pid in pids:
        try:
            fields = stat(pid)
        except OSError:
            continue
        out[pid] = (int(fields[11]) + int(fields[12])) / HZ
    return out


def perf_usable() -> str | None:
    """None if perf can sample here, else why not."""
    if shutil.which("perf") is None:
        return "perf is not installed (apt install linux-perf, or linux-tools for this kernel)"
    probe = subprocess.run(
        ["perf", "record", "-e", "cpu-clock", "-o", "/dev/null", "-q", "--", "true"],
        capture_output=True,
        text=True,
    )
    if probe.returncode != 0:
        said = probe.stderr.strip()
        return f"perf cannot sample here: {said.splitlines()[-1] if said else probe.returncode}"
    return None


def perf_samples(pids: dict[int, str], window_s: float) -> Counter[str]:
    """perf's samples of these processes per component over the window (system-wide sampling,
    kept for these pids: per-process sampling costs them a hook at every context switch)."""
    samples: Counter[str] = Counter()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        subprocess.run(
            [
                "perf",
                "record",
                "-e",
                "cpu-clock",
                "-c",
                str(PERIOD_NS),
                "-q",
                "-o",
                str(data),
                "-a",
                "--",
                "sleep",
                str(window_s),
            ],
            check=True,
            capture_output=True,
        )
        script = subprocess.run(
            ["perf", "script", "-i", str(data), "-F", "pid,ip,dso"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
    for line in script.splitlines():
        parts = line.split(None, 2)  # pid, address, (shared object)
        if len(parts) == 3 and parts[0].isdigit() and int(parts[0]) in pids:
            samples[component(parts[2])] += 1
    return samples


def cpu_per_role(pids: dict[int, str], window_s: float) -> dict[str, float]:
    """CPU seconds of each role's processes over the window (from /proc)."""
    before = cpu_s(pids)
    time.sleep(window_s)
    after = cpu_s(pids)
    per_role: dict[str, float] = {}
    for pid, c in after.items():
        if pid in before:
            per_role[pids[pid]] = per_role.get(pids[pid], 0.0) + c - before[pid]
    return per_role


def during(
    run: Callable[[], float],
    warmup_s: float,
    window_s: float,
    measure: Callable[[dict[int, str], float], Any],
) -> tuple[float, dict[int, str], Any]:
    """Start ``run`` (which returns its ticks/s) in a thread, and ``measure`` its processes for
    the window after the warm-up; the run's rate, its processes and what was measured."""
    result: dict[str, float] = {}
    failure: list[BaseException] = []

    def target() -> None:
        try:
            result["rate"] = run()
        except BaseException as exc:  # noqa: BLE001 - reported by the caller
            failure.append(exc)

    th = threading.Thread(target=target)
    th.start()
    time.sleep(warmup_s)
    pids = children()
    if not pids or not th.is_alive():
        th.join()
        raise SystemExit(
            f"the run ended (or never started) within the {warmup_s:g} s warm-up: raise --ticks"
            + (f" ({failure[0]})" if failure else "")
        )
    got = measure(pids, window_s)
    ended_early = not th.is_alive()
    th.join()
    if failure:
        raise SystemExit(f"the run failed: {failure[0]}")
    if ended_early:
        raise SystemExit(f"the run ended inside the {window_s:g} s window: raise --ticks")
    return result["rate"], pids, got


class Profile:
    """A run without perf (its rate; CPU per tick per role, µs) and, when perf can sample, one
    with it (the shares of components, applied to the first run's CPU per tick)."""

    def __init__(
        self,
        rate: float,
        window_s: float,
        per_role: dict[str, float],
        counts: dict[str, int],
        samples: Counter[str] | None,
    ) -> None:
        ticks = rate * window_s
        self.rate = rate
        self.role_us = {
            r: c / ticks * 1e6 for r, c in per_role.items()
        }  # all processes of the role
        self.role_each_us = {r: self.role_us[r] / counts[r] for r in self.role_us}
        total = sum(self.role_us.values())
        n = sum(samples.values()) if samples else 0
        self.component_us = {c: k / n * total for c, k in samples.items()} if samples and n else {}


def profile(run: Callable[[], float], warmup_s: float, window_s: float, use_perf: bool) -> Profile:
    rate, pids, per_role = during(run, warmup_s, window_s, cpu_per_role)
    samples = during(run, warmup_s, window_s, perf_samples)[2] if use_perf else None
    return Profile(rate, window_s, per_role, dict(Counter(pids.values())), samples)


def median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else 0.0


def arguments() -> argparse.Namespace:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--size", type=int, default=0, help="robots of a generated ring; 0: the chapter-3 scenario"
    )
    ap.add_argument(
        "--ticks",
        type=int,
        default=None,
        help="length of each run (default 72000 / N ticks: 12000 for six robots)",
    )
    ap.add_argument(
        "--warmup",
        type=float,
        default=3.0,
        help="seconds from the launch to the window (past the start barrier)",
    )
    ap.add_argument("--window", type=float, default=5.0, help="seconds sampled")
    ap.add_argument(
        "--repeat", type=int, default=3, help="runs of each, interleaved; medians shown"
    )
    ap.add_argument(
        "--codec-floor",
        action="store_true",
        help="also profile the floor with our codec (FLOOR_CODEC=1)",
    )
    args = ap.parse_args()
    if args.ticks is None:
        args.ticks = 72000 // max(args.size, 6)
    problems = [
        f"--{k} must be > 0"
        for k in ("ticks", "warmup", "window", "repeat")
        if getattr(args, k) <= 0
    ]
    if args.size < 0 or args.size == 1:
        problems.append("--size must be 0 (the chapter-3 scenario) or at least 2")
    if problems:
        ap.error("; ".join(problems))
    return args


def main() -> None:
    args = arguments()
    why_not = perf_usable()
    if why_not:
        print(f"{why_not}: per-role CPU from /proc only", file=sys.stderr)
    duration_s = args.ticks * 0.01  # both scenarios tick every 10 ms
    sc: Scenario = (
        build_scenario(ring_scenario(args.size, duration_s=duration_s), f"ring_{args.size}")
        if args.size
        else load_scenario("ch3_consensus", [f"time.duration_s={duration_s:g}"])
    )
    kinds: dict[str, Callable[[], float]] = {
        "ours": lambda: ours(sc)["ticks_per_s"],
        "floor": lambda: floor(sc, sc.time.ticks),
    }
    if args.codec_floor:
        kinds["codec floor"] = lambda: floor(sc, sc.time.ticks, codec=True)
    runs: dict[str, list[Profile]] = {k: [] for k in kinds}
    for _ in range(args.repeat):
        for name, run in kinds.items():
            runs[name].append(profile(run, args.warmup, args.window, why_not is None))
    name = f"ring of {args.size}" if args.size else "ch3_consensus (6 robots)"
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores; python "
        f"{platform.python_version()}; message path {MESSAGE_PATH}; {name}; "
        f"medians of {args.repeat}, {args.window:g} s windows"
    )
    report(runs, list(kinds), by_component=why_not is None)


def report(runs: dict[str, list[Profile]], cols: list[str], by_component: bool) -> None:
    """The rates, then CPU per tick per process, per role and (with perf) per component."""
    rates = {k: median([p.rate for p in runs[k]]) for k in cols}
    print(
        "ticks/s: "
        + ", ".join(f"{k} {rates[k]:.0f}" for k in cols)
        + f"; ours/floor {rates['ours'] / rates['floor']:.0%}"
    )

    def table(
        title: str, rows: list[str], cell: Callable[[Profile, str], float], total: bool = True
    ) -> None:
        print(f"\n{title:<28}" + "".join(f"{k:>13}" for k in cols) + f"{'ours - floor':>14}")
        totals = dict.fromkeys(cols, 0.0)
        for row in rows:
            vals = {k: median([cell(p, row) for p in runs[k]]) for k in cols}
            for k in cols:
                totals[k] += vals[k]
            print(
                f"  {row:<26}"
                + "".join(f"{vals[k]:>13.0f}" for k in cols)
                + f"{vals['ours'] - vals['floor']:>+14.0f}"
            )
        if total and len(rows) > 1:
            print(
                f"  {'all':<26}"
                + "".join(f"{totals[k]:>13.0f}" for k in cols)
                + f"{totals['ours'] - totals['floor']:>+14.0f}"
            )

    roles = sorted({r for k in cols for p in runs[k] for r in p.role_us})
    table(
        "CPU µs per tick, per process", roles, lambda p, r: p.role_each_us.get(r, 0.0), total=False
    )
    table("CPU µs per tick, all of role", roles, lambda p, r: p.role_us.get(r, 0.0))
    if by_component:
        comps = sorted(
            {c for k in cols for p in runs[k] for c in p.component_us},
            key=lambda c: -median([p.component_us.get(c, 0.0) for p in runs["ours"]]),
        )
        table("CPU µs per tick, by component", comps, lambda p, c: p.component_us.get(c, 0.0))


if __name__ == "__main__":
    main()
