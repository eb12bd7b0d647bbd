"""Timing records: integer-nanosecond samples in a preallocated array, summarised once at the end.

The hot path, :meth:`TimingRecorder.record`, stores one Python int into a preallocated
``int64`` numpy array and bumps a counter (a few hundred ns in CPython; no allocation).
When the array is full, later samples are **not stored but counted** in
:attr:`TimingRecorder.dropped` (not a ring buffer): the stored samples are then the
first ``capacity`` ones, a contiguous window from the start of the run, and the summary
says how many were left out, so a too-small capacity is visible rather than silent.

Percentiles are numpy's default (linear interpolation, ``np.percentile(..., method='linear')``).

>>> rec = TimingRecorder("lateness", capacity=4)
>>> for ns in (1_000, 2_000, 3_000, 4_000, 5_000):
...     rec.record(ns)
>>> s = rec.summary()
>>> s["count"], s["dropped"], s["p50_us"], s["max_us"]
(4, 1, 2.5, 4.0)
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import RuntimeConfigError

__all__ = ["TimingRecorder", "format_summary", "HISTOGRAM_EDGES_NS"]

#: Fixed histogram bin edges in ns: 1 us .. 1 s, 4 log-spaced bins per decade (25 edges).
#: Bin 0 holds samples below 1 us (including zero and negative ones), bin ``i`` (1..24)
#: holds ``edges[i-1] <= x < edges[i]``, the last bin (25) holds samples of 1 s or more.
HISTOGRAM_EDGES_NS: np.ndarray = np.round(np.logspace(3, 9, 25)).astype(np.int64)


class TimingRecorder:
    """Collect integer-nanosecond durations (latency, lateness, work time) for one named figure.

    Parameters
    ----------
    name
        What is measured, e.g. ``'plant.lateness'``; carried into the summary.
    capacity
        Number of samples stored (8 bytes each); samples beyond it are counted as dropped.
    """

    __slots__ = ("name", "capacity", "_buf", "_n", "dropped")

    def __init__(self, name: str, capacity: int = 1_000_000) -> None:
        if capacity <= 0:
            raise RuntimeConfigError(f"capacity must be > 0 samples; got {capacity}")
        self.name = str(name)
        self.capacity = int(capacity)
        self._buf = np.zeros(self.capacity, dtype=np.int64)
        self._n = 0
        self.dropped = 0

    def record(self, ns: int) -> None:
        """Store one sample in ns (hot path: one array store, one counter)."""
        n = self._n
        if n < self.capacity:
            self._buf[n] = ns
            self._n = n + 1
        else:
            self.dropped += 1

    def __len__(self) -> int:
        return self._n

    @property
    def count(self) -> int:
        """Number of stored samples (excluding dropped ones)."""
        return self._n

    def samples(self) -> np.ndarray:
        """A copy of the stored samples, in ns, in recording order."""
        return self._buf[: self._n].copy()

    def clear(self) -> None:
        """Forget all samples and the dropped count (the array is kept)."""
        self._n = 0
        self.dropped = 0

    def summary(self) -> dict[str, Any]:
        """Statistics of the stored samples, in microseconds, as JSON-ready Python types.

        Returns
        -------
        dict
            ``name``, ``count``, ``dropped``, ``min_us``, ``mean_us``, ``p50_us``, ``p99_us``,
            ``p99_9_us``, ``max_us`` (``None`` when there are no samples),
            ``hist_edges_us`` (the 25 fixed edges of :data:`HISTOGRAM_EDGES_NS`) and
            ``hist_counts`` (26 counts: below the first edge, 24 bins, at or above the last).
        """
        x = self._buf[: self._n]
        out: dict[str, Any] = {"name": self.name, "count": int(self._n), "dropped": int(self.dropped)}
        if self._n:
            p50, p99, p999 = np.percentile(x, [50.0, 99.0, 99.9])
            out.update(
                min_us=float(x.min()) / 1e3,
                mean_us=float(x.mean()) / 1e3,
                p50_us=float(p50) / 1e3,
                p99_us=float(p99) / 1e3,
                p99_9_us=float(p999) / 1e3,
                max_us=float(x.max()) / 1e3,
            )
        else:
            out.update(min_us=None, mean_us=None, p50_us=None, p99_us=None, p99_9_us=None, max_us=None)
        bins = np.searchsorted(HISTOGRAM_EDGES_NS, x, side="right")
        counts = np.bincount(bins, minlength=len(HISTOGRAM_EDGES_NS) + 1)
        out["hist_edges_us"] = [float(e) / 1e3 for e in HISTOGRAM_EDGES_NS]
        out["hist_counts"] = [int(c) for c in counts]
        return out

    def __repr__(self) -> str:
        return f"TimingRecorder({self.name!r}, count={self._n}, dropped={self.dropped}, capacity={self.capacity})"


def _fmt(value: float | None) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.1f}"


def format_summary(summary: dict[str, Any]) -> str:
    """One line for a log or a report, e.g.

    ``plant.lateness: n=1000 p50=55.0 p99=120.3 p99.9=400.1 max=812.0 mean=60.2 us``
    (`` (dropped 12)`` is appended after ``n`` when samples were dropped).

    >>> format_summary(TimingRecorder("x", 2).summary())
    'x: n=0 p50=- p99=- p99.9=- max=- mean=- us'
    """
    n = f"n={summary['count']}"
    if summary.get("dropped"):
        n += f" (dropped {summary['dropped']})"
    return (
        f"{summary.get('name', 'timing')}: {n}"
        f" p50={_fmt(summary['p50_us'])} p99={_fmt(summary['p99_us'])}"
        f" p99.9={_fmt(summary['p99_9_us'])} max={_fmt(summary['max_us'])}"
        f" mean={_fmt(summary['mean_us'])} us"
    )
