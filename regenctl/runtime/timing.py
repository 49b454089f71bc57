"""Timing statistics for the control cycle: constant memory, never filtered.

Each measured quantity (wake-up lateness, read, compute and write durations) goes into a
:class:`DurationStats`: a log-spaced histogram (about 1.6 % bin width from 0.1 us to 10 s) for
whole-run percentiles in constant memory on a daemon that runs for days, the exact maximum, and
a short window of exact values for the 1 Hz stats line. Like LinuxCNC's HAL functions, the worst
time is reported as measured.
"""

from __future__ import annotations

import math

_LO_S = 1e-7
_BINS_PER_DECADE = 64
_DECADES = 8
_NBINS = _BINS_PER_DECADE * _DECADES + 2  # + underflow (<=0.1 us) and overflow bins
_SCALE = _BINS_PER_DECADE / math.log(10.0)
_LOG_LO = math.log(_LO_S)


class DurationStats:
    """Histogram + max + recent window of durations in seconds."""

    __slots__ = ("_recent", "count", "counts", "keep_recent", "max_s", "sum_s")

    def __init__(self, keep_recent: bool = True) -> None:
        self.keep_recent = keep_recent
        self.counts = [0] * _NBINS
        self.count = 0
        self.sum_s = 0.0
        self.max_s = 0.0
        self._recent: list[float] = []

    def add(self, d_s: float) -> None:
        """Record one duration (s). Negative values (clock quirks) count as zero."""
        if d_s <= _LO_S:
            idx = 0
            d_s = max(d_s, 0.0)
        else:
            idx = int((math.log(d_s) - _LOG_LO) * _SCALE) + 1
            if idx >= _NBINS:
                idx = _NBINS - 1
        self.counts[idx] += 1
        self.count += 1
        self.sum_s += d_s
        if d_s > self.max_s:
            self.max_s = d_s
        if self.keep_recent:
            self._recent.append(d_s)

    def percentile(self, q: float) -> float:
        """Whole-run q-th percentile (0-100), s, to the histogram's bin resolution (upper edge)."""
        if self.count == 0:
            return 0.0
        target = q / 100.0 * self.count
        acc = 0
        for idx, c in enumerate(self.counts):
            acc += c
            if acc >= target and c:
                if idx == 0:
                    return _LO_S
                if idx == _NBINS - 1:
                    return self.max_s
                return min(math.exp(_LOG_LO + idx / _SCALE), self.max_s)
        return self.max_s

    def take_recent(self) -> list[float]:
        """The values added since the previous call (and forget them)."""
        out, self._recent = self._recent, []
        return out

    def summary_us(self) -> dict[str, float]:
        """p50, p99, p99.9, max and mean, in microseconds."""
        mean = self.sum_s / self.count if self.count else 0.0
        return {
            "p50_us": round(self.percentile(50) * 1e6, 2),
            "p99_us": round(self.percentile(99) * 1e6, 2),
            "p999_us": round(self.percentile(99.9) * 1e6, 2),
            "max_us": round(self.max_s * 1e6, 2),
            "mean_us": round(mean * 1e6, 2),
        }


def window_summary_us(values: list[float]) -> dict[str, float]:
    """Exact p50 / p99 / max of a short list of durations (s), in us."""
    if not values:
        return {"p50_us": 0.0, "p99_us": 0.0, "max_us": 0.0}
    v = sorted(values)
    n = len(v)
    return {
        "p50_us": round(v[n // 2] * 1e6, 1),
        "p99_us": round(v[min(n - 1, math.ceil(0.99 * n) - 1)] * 1e6, 1),
        "max_us": round(v[-1] * 1e6, 1),
    }
