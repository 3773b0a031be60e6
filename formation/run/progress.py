"""A progress line for runs: sim time and ticks/s, on stderr."""

from __future__ import annotations

import contextlib
import sys
import time
from typing import TextIO


class Progress:
    """Redraws one line on a terminal; prints a line every few seconds elsewhere."""

    def __init__(
        self, dt_s: float, label: str = "", stream: TextIO | None = None, enabled: bool = True
    ) -> None:
        self.dt_s = dt_s
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_line = 0.0

    def __call__(self, k: int, last: int, rate: float) -> None:
        if not self.enabled:
            return
        pct = 100.0 * k / max(last, 1)
        t = k * self.dt_s
        text = f"{self.label}tick {k}/{last} ({pct:5.1f} %)  t = {t:8.2f} s  {rate:8.0f} ticks/s"
        self._show(text, k >= last)

    def starting(self, present: int, ready: int, total: int, waited_s: float) -> None:
        """A start that takes a while (hundreds of processes): who is there so far."""
        if self.enabled:
            self._show(
                f"{self.label}start: {present}/{total} present, {ready}/{total} ready "
                f"({waited_s:.0f} s)",
                False,
            )

    def _show(self, text: str, final: bool) -> None:
        if self.tty:  # (the line redrawn, what a longer one left cleared)
            self.stream.write("\r" + text + "\x1b[K" + ("\n" if final else ""))
            self.stream.flush()
        else:
            now = time.monotonic()
            if now - self._last_line >= 5.0 or final:
                self._last_line = now
                self.stream.write(text + "\n")
                self.stream.flush()


def say(text: str, err: bool = False) -> None:
    """Print, where there is still somewhere to print to (a terminal may have hung up)."""
    with contextlib.suppress(OSError, ValueError):
        print(text, file=sys.stderr if err else sys.stdout, flush=True)
