"""The wall-clock account of a run, for the progress line and the manifest: when it started and
ended, how long each tick's barrier took, how many ticks were done (and, free-running, how many
began late; paced, how late each tick started). It never enters the trace."""

from __future__ import annotations

from typing import Any, Final

from primitives.stats import Histogram

PACE_LATE_S: Final = 0.001  # a paced tick that starts more than this after its time is late


class RunTimes:
    """Timings of one run, on the monotonic clock (seconds)."""

    def __init__(self, created_s: float, pace: float | None = None) -> None:
        self.created_s = created_s  # the plant was made, then joined the bus (its start)
        self.start_s: float | None = None  # tick 0 began
        self.end_s: float | None = None
        self.tick_started_s = 0.0
        # per tick: measurements out -> every command in (ns; memory independent of the length)
        self.barrier_ns = Histogram()
        self.ticks_done = 0
        self.late_ticks = 0  # free-running: ticks that began late (the plant fell behind real time)
        self.pace = pace  # paced: simulated seconds per wall second
        self.pace_lag_ns = Histogram()  # paced: how long after its time each tick started
        self.pace_late = 0  # paced: ticks that started more than PACE_LATE_S after their time
        self.last_progress_s = 0.0

    def paced(self, lag_s: float) -> None:
        """A tick of a paced run started ``lag_s`` after its time."""
        self.pace_lag_ns.add(int(lag_s * 1e9))
        if lag_s > PACE_LATE_S:
            self.pace_late += 1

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
            **({"pacing": self.pacing()} if self.pace is not None else {}),
        }

    def pacing(self) -> dict[str, Any]:
        """A paced run's account: its factor, the ticks that started late, and how late every
        tick started (ms after its time: p50, p99, max)."""
        lag = self.pace_lag_ns.summary(1e6, (50, 99))
        return {
            "realtime_factor": self.pace,
            "late_ticks": self.pace_late,
            "late_after_ms": PACE_LATE_S * 1e3,
            "start_lag_ms": {k: v for k, v in lag.items() if k != "n"},
        }
