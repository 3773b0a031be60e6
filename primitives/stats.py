"""Order statistics of plain lists (latency and barrier figures), without numpy: the
processes that report them do not import it for this."""

from __future__ import annotations

from collections.abc import Iterable


def percentile(ordered: list[float], p: float) -> float:
    """The p-th percentile (0..100) of sorted values, interpolated linearly (numpy's default)."""
    x = p / 100.0 * (len(ordered) - 1)
    i = int(x)
    if i + 1 >= len(ordered):
        return ordered[-1]
    return ordered[i] + (ordered[i + 1] - ordered[i]) * (x - i)


def summary(values: Iterable[float], ps: Iterable[float] = (50, 99)) -> dict[str, float]:
    """``{"p50": ..., "p99": ..., "max": ...}`` of ``values`` (all 0 for none)."""
    a = sorted(values) or [0.0]
    return {**{f"p{p:g}": percentile(a, p) for p in ps}, "max": a[-1]}
