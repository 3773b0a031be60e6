"""Alternating A/B runs of the processes layout: two installs of formation-cosim, one machine.

A change may not make the processes layout slower; one-second runs on a shared machine differ
by 20 % or more, so each round runs both builds one after the other (in alternating order) and
the verdict is the median of the rounds' ratios, with their range.

    python benchmarks/ab_processes.py OLD/.venv/bin/formation NEW/.venv/bin/formation \\
        [--rounds 8] [--sizes 6 12 24 48] [--ticks 1000]

Each build runs its own ``formation run`` (so its own compiled modules) on the chapter-3
scenario and on generated rings of N robots (written once as resolved scenarios, the same file
for both).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import tempfile
from pathlib import Path

from formation.message_path import choose

MESSAGE_PATH = choose()  # an entry point: before the packages are imported

from formation import ring_scenario


def ticks_per_s(formation: str, scenario: str, sets: list[str]) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [formation, "run", scenario, *sets, "--out", str(out), "--no-report", "--quiet"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        if p.returncode != 0:
            raise RuntimeError(f"{formation}: {p.stderr[-2000:]}")
        return float(json.loads((out / "manifest.json").read_text())["timings"]["ticks_per_s"])


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("old", help="the formation command of the build to compare against")
    ap.add_argument("new", help="the formation command of the build under test")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--sizes", type=int, nargs="*", default=[12, 24, 48])
    ap.add_argument("--ticks", type=int, default=1000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cases = [
            (
                "ch3_consensus (6)",
                "ch3_consensus",
                ["--set", f"time.duration_s={args.ticks * 0.01:g}"],
            )
        ]
        for n in args.sizes:
            path = Path(tmp) / f"ring_{n}.json"
            path.write_text(json.dumps(ring_scenario(n, duration_s=args.ticks * 0.01)))
            cases.append((f"ring_{n}", str(path), []))
        print(
            f"{'scenario':<20}{'old t/s':>9}{'new t/s':>9}{'new/old (range)':>20}{'new faster':>12}"
        )
        for name, scenario, sets in cases:
            runs: dict[str, list[float]] = {"old": [], "new": []}
            for i in range(args.rounds):
                for build in ("old", "new") if i % 2 == 0 else ("new", "old"):
                    runs[build].append(ticks_per_s(getattr(args, build), scenario, sets))
            ratios = sorted(n / o for o, n in zip(runs["old"], runs["new"]))
            verdict = f"{statistics.median(ratios):.3f} ({ratios[0]:.2f}-{ratios[-1]:.2f})"
            faster = f"{sum(r > 1 for r in ratios)} of {len(ratios)}"
            print(
                f"{name:<20}{statistics.median(runs['old']):>9.0f}{statistics.median(runs['new']):>9.0f}"
                f"{verdict:>20}{faster:>12}",
                flush=True,
            )


if __name__ == "__main__":
    main()
