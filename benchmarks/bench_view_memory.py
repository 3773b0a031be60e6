"""What the viewer's process holds once it has read a long run: its resident memory after every
tick of a chapter-3 run has been asked for through the page's API.

    python benchmarks/bench_view_memory.py [--ticks 60000]

Writes the run (in-process, no report) into a temporary directory, starts ``formation view`` on
it, reads /api/ticks until the run is done, and prints the ticks read and the viewer's RSS
(VmRSS of /proc, Linux), and the RSS of a viewer that has read nothing yet, for scale.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path


def rss_mb(pid: int) -> float:
    status = Path(f"/proc/{pid}/status").read_text()
    return int(status.split("VmRSS:")[1].split()[0]) / 1024


def viewer(run_dir: Path) -> tuple[subprocess.Popen[str], str]:
    cmd = [sys.executable, "-m", "formation", "view", str(run_dir), "--no-browser"]
    p = subprocess.Popen(
        [*cmd, "--view-port", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    assert p.stdout is not None
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        m = re.search(r"http://127\.0\.0\.1:\d+/", p.stdout.readline())
        if m:
            return p, m.group(0)
    p.kill()
    raise RuntimeError("the viewer did not say its address")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=60_000)
    args = ap.parse_args()
    print(f"machine: {platform.machine()}, Python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        duration = args.ticks * 0.01
        subprocess.run(
            [sys.executable, "-m", "formation", "run", "ch3_consensus", "--layout", "inprocess"]
            + ["--set", f"time.duration_s={duration:g}", "--out", str(run_dir)]
            + ["--no-report", "--quiet"],
            check=True,
            capture_output=True,
        )
        p, url = viewer(run_dir)
        try:
            time.sleep(1.0)
            idle = rss_mb(p.pid)
            n = 0
            while True:
                with urllib.request.urlopen(f"{url}api/ticks?from={n}") as reply:
                    got = json.loads(reply.read())
                n += len(got["ticks"])
                if not got["ticks"] and got["done"]:
                    break
            print(f"viewer before reading: {idle:.1f} MB; after {n} ticks: {rss_mb(p.pid):.1f} MB")
        finally:
            p.terminate()
            p.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
