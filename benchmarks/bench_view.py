"""Does an open viewer slow a run? Ticks/s of the processes layout with and without
``formation run --view`` and a page open in headless Chromium, in alternating rounds.

    python benchmarks/bench_view.py [--rounds 4] [--duration 30]

The viewer is a process of its own that reads the trace the plant writes; the page polls it
every 100 ms. Prints each round's ticks/s (the plant's own figure, in the manifest) and the
median ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path


def run(
    out: Path, duration: float, view: bool, browser: object | None, page_url: str = ""
) -> float:
    cmd = [sys.executable, "-m", "formation", "run", "ch3_consensus", "--out", str(out)]
    cmd += ["--set", f"time.duration_s={duration}", "--quiet", "--no-report"]
    if not view:
        subprocess.run(cmd, check=True, capture_output=True)
    else:
        proc = subprocess.Popen(
            [*cmd, "--view", "--view-port", "0"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert proc.stderr is not None
        page = None
        done = threading.Event()
        for line in proc.stderr:
            if line.startswith("view:") and browser is not None:
                page = browser.new_page()  # type: ignore[attr-defined]
                page.goto(page_url or line.split()[1])
            if line.startswith("the view stays open"):
                done.set()
                break
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        proc.stderr.close()
        if page is not None:
            page.close()
    return float(json.loads((out / "manifest.json").read_text())["timings"]["ticks_per_s"])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument(
        "--page",
        choices=["view", "blank", "none"],
        default="view",
        help="what the browser shows during the viewed run: the page, a blank page (the "
        "browser's own cost), or no browser (the viewer's server alone)",
    )
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
    )
    print(
        f"ch3_consensus, processes layout, {a.duration / 0.01:.0f} ticks a run; browser {chromium}"
    )
    ratios = []
    with sync_playwright() as p, tempfile.TemporaryDirectory() as tmp:
        browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
        for i in range(a.rounds):
            order = [False, True] if i % 2 == 0 else [True, False]
            rate = {
                v: run(
                    Path(tmp) / f"{i}-{v}",
                    a.duration,
                    v,
                    None if a.page == "none" else browser,
                    "about:blank" if a.page == "blank" else "",
                )
                for v in order
            }
            ratios.append(rate[True] / rate[False])
            print(f"round {i + 1}: without {rate[False]:7.0f} ticks/s, with {rate[True]:7.0f}")
        browser.close()
    lo, hi = min(ratios), max(ratios)
    print(f"with/without: median {statistics.median(ratios):.3f} (range {lo:.3f}-{hi:.3f})")


if __name__ == "__main__":
    main()
