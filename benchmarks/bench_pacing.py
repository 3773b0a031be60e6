"""How closely a paced run keeps to the wall clock: ``formation run --realtime FACTOR`` of the
chapter-3 scenario, in both layouts, its wall time from tick 0 to the last tick against the
ideal duration / FACTOR, and the late ticks the manifest reports.

    python benchmarks/bench_pacing.py [--duration 10] [--factors 1 5] [--layouts L ...]

Run it on an otherwise idle machine: a paced tick starts no earlier than its time, and later by
whatever the machine is doing besides.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path


def paced(out: Path, layout: str, duration: float, factor: float) -> dict[str, float]:
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", layout]
    cmd += ["--set", f"time.duration_s={duration}", "--realtime", str(factor)]
    cmd += ["--out", str(out), "--quiet", "--no-report"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    timings = json.loads((out / "manifest.json").read_text())["timings"]
    pacing = timings["pacing"]
    ideal = duration / factor
    return {
        "ideal_s": ideal,
        "wall_s": timings["wall_s"],
        "off_pct": 100 * (timings["wall_s"] - ideal) / ideal,
        "late_ticks": pacing["late_ticks"],
        "lag_p50_ms": pacing["start_lag_ms"]["p50"],
        "lag_p99_ms": pacing["start_lag_ms"]["p99"],
        "lag_max_ms": pacing["start_lag_ms"]["max"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    ap.add_argument("--factors", type=float, nargs="+", default=[1.0, 5.0])
    ap.add_argument("--layouts", nargs="+", default=["inprocess", "processes"])
    args = ap.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"{'layout':<10} {'factor':>6} {'ideal s':>8} {'wall s':>8} {'off %':>7} {'late':>5} "
        f"{'lag p50':>8} {'p99':>7} {'max ms':>7}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for layout in args.layouts:
            for factor in args.factors:
                r = paced(Path(tmp) / f"{layout}-{factor:g}", layout, args.duration, factor)
                print(
                    f"{layout:<10} {factor:>6g} {r['ideal_s']:>8.3f} {r['wall_s']:>8.3f} "
                    f"{r['off_pct']:>+7.2f} {r['late_ticks']:>5d} {r['lag_p50_ms']:>8.3f} "
                    f"{r['lag_p99_ms']:>7.3f} {r['lag_max_ms']:>7.2f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
