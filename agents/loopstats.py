"""The agent's loop statistics: rolling sample windows for its status (median, p99 of the newest
n), and cumulative counts of period-start lateness by bucket, so that a benchmark can take the
exact p99 of any window by differencing two statuses (protocols.messages.LATE_EDGES_US)."""

from __future__ import annotations

import bisect
from collections.abc import Sequence

import numpy as np

from protocols.messages import LATE_EDGES_US


class Window:
    """The newest n samples in a ring, and their median and p99 (a status at 4 Hz asks for
    four of these: sorting four deques of 2000 floats took ~0.35 ms, np.partition ~0.03 ms)."""

    def __init__(self, n: int = 2000) -> None:
        self._a = np.zeros(n)
        self._i = 0
        self._full = False

    def add(self, x: float) -> None:
        self._a[self._i] = x
        self._i += 1
        if self._i == self._a.size:
            self._i, self._full = 0, True

    def __len__(self) -> int:
        return self._a.size if self._full else self._i

    def pct(self) -> tuple[float | None, float | None]:
        """(median, p99) of the samples, clamped at 0; (None, None) without any. The median of
        an even count is the mean of the middle two; p99 is the sample at rank int(0.99 n)."""
        n = len(self)
        if n == 0:
            return None, None
        a = self._a[:n]
        k99 = min(n - 1, int(0.99 * n))
        lo, hi = (n - 1) // 2, n // 2
        s = np.partition(a, sorted({lo, hi, k99}))
        return max(0.0, 0.5 * (float(s[lo]) + float(s[hi]))), max(0.0, float(s[k99]))


class LateCounts:
    """Periods counted by how late they started: bucket i holds lateness in
    (LATE_EDGES_US[i-1], LATE_EDGES_US[i]] (bucket 0 from 0), the last one above every edge."""

    def __init__(self) -> None:
        self.counts = [0] * (len(LATE_EDGES_US) + 1)

    def add(self, late_us: float) -> None:
        self.counts[bisect.bisect_left(LATE_EDGES_US, late_us)] += 1


def p99_bound_us(before: Sequence[int], after: Sequence[int]) -> float | None:
    """The p99 of the lateness counted between two LateCounts readings, as the upper edge of the
    bucket it falls in (exact to the bucket: at most one step high); inf when it falls above
    every edge, None without periods or with readings that do not fit together."""
    if len(after) != len(LATE_EDGES_US) + 1 or (before and len(before) != len(after)):
        return None
    d = [a - b for a, b in zip(after, before or [0] * len(after), strict=True)]
    n = sum(d)
    if n <= 0 or min(d) < 0:
        return None
    need = min(n, int(0.99 * n) + 1)  # the sorted sample at rank int(0.99 n), as Window.pct takes it
    cum = 0
    for edge, c in zip((*LATE_EDGES_US, float("inf")), d, strict=True):
        cum += c
        if cum >= need:
            return edge
    return float("inf")
