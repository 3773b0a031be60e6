"""The wall-clock account of a run, for the progress line and the manifest: when it started and
ended, how long each tick's barrier took, how many ticks were done (and, free-running, how many
began late). It never enters the trace."""

from __future__ import annotations

from typing import Any

from primitives.stats import Histogram


class RunTimes:
    """Timings of one run, on the monotonic clock (seconds)."""

    def __init__(self, created_s: float) -> None:
        self.created_s = created_s
        self.start_s: float | None = None  # tick 0 began
        self.end_s: float | None = None
        self.tick_started_s = 0.0
        # per tick: measurements out -> every command in (ns; memory independent of the length)
        self.barrier_ns = Histogram()
        self.ticks_done = 0
        self.late_ticks = 0  # free-running: ticks that began late (the plant fell behind real time)
        self.last_progress_s = 0.0

    def rate(self, now_s: float) -> float:
        """Ticks per second so far."""
        if self.start_s is None or self.ticks_done == 0:
            return 0.0
        return self.ticks_done / max(now_s - self.start_s, 1e-9)

    def to_dict(self, now_s: float) -> dict[str, Any]:
        """The manifest's ``timings``."""
        wall = (self.end_s or now_s) - (self.start_s or self.created_s)
        return {
            "ticks": self.ticks_done,
            "wall_s": wall,
            "start_wait_s": (self.start_s or now_s) - self.created_s,
            "ticks_per_s": self.ticks_done / wall if wall > 0 else 0.0,
            "barrier_ms": {
                k: v for k, v in self.barrier_ns.summary(1e6, (50, 90, 99)).items() if k != "n"
            },
        }
