"""What ROS 2 costs a run: the chapter-3 scenario as processes, alternating runs without and with
``--ros2`` (its ticks/s and barrier), and with robot r3 driven by examples/ros2_consensus.py
(``law = "ros2"``: the tick's round trip through ROS).

    python benchmarks/bench_ros2.py [--rounds 5] [--duration 60] [--no-bridge]

Each run sets its own ROS_DOMAIN_ID and keeps discovery on loopback.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BRIDGE = [
    "--set",
    'robots.r3.controller.law="ros2"',
    "--set",
    'robots.r3.controller.telemetry="s_x,s_y"',
]


def run(out: Path, duration: float, extra: list[str], env: dict[str, str]) -> dict[str, float]:
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--out", str(out)]
    cmd += ["--set", f"time.duration_s={duration}", "--quiet", "--no-report", *extra]
    subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
    t = json.loads((out / "manifest.json").read_text())["timings"]
    return {"ticks_per_s": t["ticks_per_s"], "barrier_p50_ms": t["barrier_ms"]["p50"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--no-bridge", action="store_true", help="only plain and --ros2")
    args = ap.parse_args()
    env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": "97"}
    py = platform.python_version()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {py}")
    got: dict[str, list[dict[str, float]]] = {"plain": [], "--ros2": []}
    if not args.no_bridge:
        got["r3 by a ROS node"] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            order = list(got) if i % 2 == 0 else list(reversed(got))
            for name in order:
                out = Path(tmp) / f"{i}-{len(got[name])}-{name.replace(' ', '_')}"
                if name == "r3 by a ROS node":
                    node = subprocess.Popen(
                        [sys.executable, str(ROOT / "examples" / "ros2_consensus.py")]
                        + ["ch3_consensus", "--robots", "r3"],
                        env=env,
                    )
                    try:
                        got[name].append(run(out, args.duration, BRIDGE, env))
                    finally:
                        node.terminate()
                        node.wait(20)
                else:
                    extra = ["--ros2"] if name == "--ros2" else []
                    got[name].append(run(out, args.duration, extra, env))
    base = statistics.median(r["ticks_per_s"] for r in got["plain"])
    print(f"{'run':<20} {'ticks/s':>8} {'of plain':>9} {'barrier p50 ms':>15}")
    for name, rs in got.items():
        tps = statistics.median(r["ticks_per_s"] for r in rs)
        bar = statistics.median(r["barrier_p50_ms"] for r in rs)
        print(f"{name:<20} {tps:>8.0f} {tps / base:>9.2f} {bar:>15.3f}")


if __name__ == "__main__":
    main()
