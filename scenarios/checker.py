"""Reading raw scenario data (as TOML gives it) while collecting every problem.

Each reader returns a usable value whatever it was given (a placeholder where the data is
wrong) and records what is wrong under its dotted key, so that one pass over a file reports
all of its problems at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

NAMED = 8  # robots a message names of a longer list; the rest are counted
# past this many robots, what shows a formation shows a large one: the figures a bundle of lines,
# the page, Foxglove and ROS 2 the pinned robots' names only, `formation check` its spectra's ends
MANY_ROBOTS = 20


def names_each(ids: Sequence[str]) -> bool:
    """Whether a message names each of these robots (a few), rather than ``robot_names``'s
    first ``NAMED``, last and count."""
    return len(ids) <= NAMED + 1


def robot_names(ids: Sequence[str]) -> str:
    """Robots as a message names them: all of a few; of many the first ``NAMED``, the last and
    how many (a formation of a thousand's message stays a line)."""
    if names_each(ids):
        return ", ".join(ids)
    return f"{', '.join(ids[:NAMED])}, ..., {ids[-1]} ({len(ids)} robots)"


def join(path: str, key: str) -> str:
    """``path.key`` (``key`` alone at the top)."""
    return f"{path}.{key}" if path else key


class Checker:
    """Collects problems while reading raw data."""

    def __init__(self, recorded: bool = False) -> None:
        # a run's record (a trace header): what needs the user's code (a law's module) is taken
        # as recorded, so a run reads on a machine without it
        self.recorded = recorded
        self.problems: list[str] = []
        self.notes: list[str] = []  # what is allowed but worth saying (``formation check``)
        self._seen: set[str] = set()

    def note(self, path: str, message: str) -> None:
        self.notes.append(f"{path}: {message}" if path else message)

    def add(self, path: str, message: str) -> None:
        """Record a problem (once: the same problem found again, for another robot that
        inherits the same key, is not repeated)."""
        problem = f"{path}: {message}" if path else message
        if problem not in self._seen:
            self._seen.add(problem)
            self.problems.append(problem)

    def table(self, raw: Any, path: str, allowed: set[str] | None) -> dict[str, Any]:
        """A table; with ``allowed``, every other key is a problem."""
        if not isinstance(raw, dict):
            self.add(path, f"must be a table (got {type(raw).__name__})")
            return {}
        if allowed is not None:
            for k in raw:
                if k not in allowed:
                    self.add(join(path, k), f"unknown key (allowed: {', '.join(sorted(allowed))})")
        return raw

    def tables(self, raw: Any, path: str) -> list[Any]:
        """A list of tables (``[[path]]``); anything else is a problem and an empty list."""
        if raw is None:
            return []
        if not isinstance(raw, list):
            self.add(path, f"must be a list of [[{path}]] tables")
            return []
        return raw

    def number(
        self,
        raw: Any,
        path: str,
        *,
        positive: bool = False,
        nonneg: bool = False,
        default: float | None = None,
    ) -> float:
        if raw is None:
            if default is None:
                self.add(path, "is required")
                return math.nan
            return default
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            self.add(path, f"must be a number (got {type(raw).__name__} {raw!r})")
            return math.nan
        x = float(raw)
        if not math.isfinite(x):
            self.add(path, f"must be finite (got {raw!r})")
        elif positive and x <= 0:
            self.add(path, f"must be > 0 (got {raw!r})")
        elif nonneg and x < 0:
            self.add(path, f"must be >= 0 (got {raw!r})")
        return x

    def integer(
        self, raw: Any, path: str, *, minimum: int | None = None, default: int | None = None
    ) -> int:
        if raw is None:
            if default is None:
                self.add(path, "is required")
                return 0
            return default
        if isinstance(raw, bool) or not isinstance(raw, int):
            self.add(path, f"must be an integer (got {type(raw).__name__} {raw!r})")
            return 0
        if minimum is not None and raw < minimum:
            self.add(path, f"must be >= {minimum} (got {raw})")
        return raw

    def string(
        self,
        raw: Any,
        path: str,
        *,
        default: str | None = None,
        choices: Sequence[str] | None = None,
    ) -> str:
        if raw is None:
            if default is None:
                self.add(path, "is required")
                return ""
            return default
        if not isinstance(raw, str):
            self.add(path, f"must be a string (got {type(raw).__name__} {raw!r})")
            return ""
        if choices is not None and raw not in choices:
            self.add(path, f"must be one of {', '.join(choices)} (got {raw!r})")
        return raw

    def boolean(self, raw: Any, path: str, *, default: bool) -> bool:
        if raw is None:
            return default
        if not isinstance(raw, bool):
            self.add(path, f"must be true or false (got {raw!r})")
            return default
        return raw

    def vector(
        self, raw: Any, path: str, n: int, *, default: tuple[float, ...] | None = None
    ) -> tuple[float, ...]:
        if raw is None:
            if default is None:
                self.add(path, f"is required (a list of {n} numbers)")
                return (math.nan,) * n
            return default
        if not isinstance(raw, list) or len(raw) != n:
            self.add(path, f"must be a list of {n} numbers (got {raw!r})")
            return (math.nan,) * n
        return tuple(self.number(x, f"{path}[{i}]") for i, x in enumerate(raw))

    def on_tick(self, seconds: float, dt: float, path: str) -> None:
        """``seconds`` must be a whole number of ticks of ``dt``."""
        if not (math.isfinite(seconds) and math.isfinite(dt) and dt > 0):
            return
        n = seconds / dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n):
            self.add(
                path, f"must fall on a tick of dt_s = {dt:g} s (got {seconds:g} s: {n:.6g} ticks)"
            )
