"""A large formation's finished run in the page: how soon it draws, what it holds, how fast it
seeks. A ring of N robots (law 3.A, robots 1 and n/2+1 pinned) is run in one process, or an
existing run directory is taken; ``formation view`` serves it to headless Chromium.

    python benchmarks/bench_view_page.py [--robots 1000] [--ticks 6000] [--run-dir DIR]
                                         [--seeks 10]

Prints the time to the first drawing, to the page having every tick (the slider's whole
length), the page's JavaScript heap after a collection (the DevTools protocol's
Runtime.getHeapUsage) and the viewer's RSS then; then, paused, the time from moving the slider
to a tick far from the last one drawn until that tick is drawn, over ``--seeks`` ticks spread
through the run, and the heap after them.
"""

from __future__ import annotations

import argparse
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def ring_run(robots: int, ticks: int, out: Path) -> Path:
    from formation import run_inprocess
    from formation.experiments.generate import ring_scenario
    from scenarios import scenario_from_dict

    s = ring_scenario(robots, duration_s=ticks * 0.01, chords=False, pinned=[0, robots // 2])
    return Path(run_inprocess(scenario_from_dict(s), out).run_dir)


def rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(status.split("VmRSS:")[1].split()[0]) / 1024


def heap_mb(page: object) -> float:
    """The page's JavaScript heap after a collection, with the array buffers' stores (held
    outside it)."""
    cdp = page.context.new_cdp_session(page)  # type: ignore[attr-defined]
    cdp.send("HeapProfiler.collectGarbage")
    use = cdp.send("Runtime.getHeapUsage")
    return float(use["usedSize"] + use.get("backingStorageSize", 0)) / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=1000)
    ap.add_argument("--ticks", type=int, default=6000)
    ap.add_argument("--run-dir", type=Path, help="a finished run to view instead")
    ap.add_argument("--seeks", type=int, default=10)
    a = ap.parse_args()
    from playwright.sync_api import sync_playwright

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    print(f"machine: {platform.machine()}, Python {platform.python_version()}, {chromium}")
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = a.run_dir or ring_run(a.robots, a.ticks, Path(tmp) / "ring")
        size = (run_dir / "trace.msgpack").stat().st_size
        cmd = [sys.executable, "-m", "formation", "view", str(run_dir), "--no-browser"]
        viewer = subprocess.Popen(
            [*cmd, "--view-port", "0"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
        )
        assert viewer.stderr is not None
        url = None
        while url is None:
            m = re.search(r"http://\S+", viewer.stderr.readline())
            url = m.group(0) if m else None
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=chromium, args=["--no-sandbox"])
                page = browser.new_page(viewport={"width": 1280, "height": 900})
                t0 = time.perf_counter()
                page.goto(url)
                page.wait_for_function("window.formationView.ready", timeout=600_000)
                first = time.perf_counter() - t0
                page.wait_for_function("window.formationView.done", timeout=3_600_000, polling=250)
                every = time.perf_counter() - t0
                count = page.evaluate("window.formationView.count")
                robots = len(page.evaluate("window.formationView.robots"))
                print(f"{robots} robots, {count} ticks, a trace of {size / 2**20:.0f} MB")
                print(f"first drawing after {first:.1f} s; every tick after {every:.1f} s")
                print(f"page heap {heap_mb(page):.0f} MB, viewer RSS {rss_mb(viewer.pid):.0f} MB")
                times = []
                for j in range(a.seeks):
                    k = (count - 1) * ((j * 7) % a.seeks) // max(a.seeks - 1, 1)
                    if k == page.evaluate("window.formationView.index"):
                        continue
                    t1 = time.perf_counter()
                    page.eval_on_selector(
                        "#slider",
                        f"(el) => {{ el.value = {k}; el.dispatchEvent(new Event('input')); }}",
                    )
                    page.wait_for_function(f"window.formationView.index === {k}", polling=10)
                    times.append(time.perf_counter() - t1)
                if times:
                    print(
                        f"a seek drawn after {statistics.median(times) * 1000:.0f} ms (median of "
                        f"{len(times)}; {min(times) * 1000:.0f}-{max(times) * 1000:.0f})"
                    )
                print(f"after them: page heap {heap_mb(page):.0f} MB")
                browser.close()
        finally:
            viewer.terminate()
            viewer.wait(timeout=60)


if __name__ == "__main__":
    main()
