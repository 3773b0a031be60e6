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
        self.n = 0
        self.max = 0
        # the counts of bins ``first`` ... ``first + len(low) - 1``, each as ``low + 256 * high``:
        # ``low`` stays below 256, numbers Python keeps one object of each, so that counting
        # makes and frees no object (a freed count is read again, out of the cache at scale)
        self._first = 0
        self._low: list[int] = []
        self._high: list[int] = []

    def add(self, x: int) -> None:
        x = max(x, 0)
        self.n += 1
        self.max = max(self.max, x)
        e = x.bit_length()
        b = x if e <= 5 else (e << 4) | ((x >> (e - 5)) & 15)
        i = b - self._first
        if i < 0 or i >= len(self._low):
            i = self._widen(b)
        low = self._low
        c = low[i] + 1
        if c == 256:
            self._high[i] += 1
            c = 0
        low[i] = c

    def _widen(self, b: int) -> int:
        """Make room for bin ``b``; its index."""
        if not self._low:
            self._first, self._low, self._high = b, [0], [0]
        elif b < self._first:
            more = [0] * (self._first - b)
            self._low, self._high = more + self._low, more + self._high
            self._first = b
        else:
            more = [0] * (b - self._first - len(self._low) + 1)
            self._low.extend(more)
            self._high.extend(more)
        return b - self._first

    @property
    def bins(self) -> dict[int, int]:
        """The count of each bin that has values."""
        return {
            self._first + i: low + 256 * high
            for i, (low, high) in enumerate(zip(self._low, self._high))
            if low or high
        }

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
        for b, count in self.bins.items():  # (in bin order)
            seen += count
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
