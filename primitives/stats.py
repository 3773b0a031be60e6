"""Percentiles of latency and barrier figures in constant memory, without numpy: the
processes that report them do not import it for this."""

from __future__ import annotations

from collections.abc import Iterable


class Histogram:
    """Counts of non-negative integers (nanoseconds, say) in log-spaced bins, 16 to each power
    of two (a bin is within 6.25 % of its values; below 32 every value has its own), with the
    exact count and maximum: percentiles in memory that does not grow with the number of
    values, however long a run is."""

    def __init__(self) -> None:
        self.bins: dict[int, int] = {}
        self.n = 0
        self.max = 0

    def add(self, x: int) -> None:
        x = max(x, 0)
        self.n += 1
        self.max = max(self.max, x)
        e = x.bit_length()
        b = x if e <= 5 else (e << 4) | ((x >> (e - 5)) & 15)
        self.bins[b] = self.bins.get(b, 0) + 1

    @staticmethod
    def _middle(b: int) -> float:
        """The middle of bin ``b``'s values."""
        if b < 32:
            return float(b)
        e, m = b >> 4, b & 15
        low = (16 + m) << (e - 5)
        return low + ((1 << (e - 5)) - 1) / 2

    def percentile(self, p: float) -> float:
        """The p-th percentile (0..100), as the middle of the bin it falls in (the maximum
        itself at 100)."""
        if self.n == 0:
            return 0.0
        rank = p / 100.0 * (self.n - 1)
        seen = 0
        for b in sorted(self.bins):
            seen += self.bins[b]
            if seen > rank:
                return min(self._middle(b), float(self.max))
        return float(self.max)

    def summary(self, unit: float = 1.0, ps: Iterable[float] = (50, 99)) -> dict[str, float]:
        """``{"n", "p50", "p99", "max"}``, each value divided by ``unit`` (1e6: ns to ms)."""
        return {
            "n": self.n,
            **{f"p{p:g}": self.percentile(p) / unit for p in ps},
            "max": self.max / unit,
        }
