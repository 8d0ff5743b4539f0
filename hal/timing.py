"""Always-on timing statistics of the loop (preallocated, no per-tick allocation)."""

from __future__ import annotations

import numpy as np


class TimingStats:
    """Per-tick durations [s] in a ring buffer; percentiles over the buffer."""

    def __init__(self, capacity: int = 1 << 20) -> None:
        self._buf = np.zeros(capacity)
        self._n = 0

    def add(self, seconds: float) -> None:
        self._buf[self._n % len(self._buf)] = seconds
        self._n += 1

    @property
    def count(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        return self._buf[: min(self._n, len(self._buf))]

    def summary_us(self) -> dict[str, float]:
        """p50, p99, max and mean in microseconds (zeros before the first sample)."""
        v = self.values()
        if v.size == 0:
            return {"p50_us": 0.0, "p99_us": 0.0, "max_us": 0.0, "mean_us": 0.0}
        p50, p99 = np.percentile(v, [50, 99])
        return {
            "p50_us": float(p50 * 1e6),
            "p99_us": float(p99 * 1e6),
            "max_us": float(v.max() * 1e6),
            "mean_us": float(v.mean() * 1e6),
        }
