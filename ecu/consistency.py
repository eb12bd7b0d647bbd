"""Per-channel consistency of the estimator's innovations: NIS bookkeeping and its verdict in words.

:class:`ChannelNis` keeps ``q_i = y_i^2 / S_ii`` of every update cheaply (a preallocated block folded
into running sums and a decimating reservoir); :meth:`ChannelNis.consistency` judges each channel
by its mean NIS (chi-square, 1 dof) or, where the innovations are heavy-tailed, by their median;
:func:`verdict` words the ratio. scipy.stats is imported only where bounds are computed, so
importing the ECU stays cheap.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import numpy as np

#: the accelerometer channels of the measurement vector, in order
CHANNELS = ("body_f", "body_r", "wheel_f", "wheel_r")
#: the median of chi-square with 1 dof, ``scipy.stats.chi2.ppf(0.5, 1)`` (a test checks it): the median
#: of ``y_i^2 / S_ii`` for a consistent Gaussian filter
CHI2_1_MEDIAN = 0.454936423119572
#: excess kurtosis of the normalised innovations above which they count as heavy-tailed (a Gaussian
#: has 0, Laplace 3, Student-t with 6 dof 3); the limit grows for short runs (5 standard errors)
KURTOSIS_LIMIT = 1.0
_Q_BLOCK = 1024  # updates per fold of the per-channel NIS block
_PACK4 = struct.Struct("4d").pack_into  # four float64 into the block, native as numpy holds them
_RESERVOIR = 8192  # per-channel NIS values kept for the median


def verdict(ratio: float, lo: float, hi: float, what: str) -> tuple[str, float, str]:
    """``(word, percent, sentence)`` for ``ratio`` = the measured variance of ``what`` (``"innovation"``,
    ``"estimate error"``) over the variance the filter assumes for it (1 for a consistent filter),
    against its 95 % bounds ``lo..hi``; ``word`` is ``"matches"``, ``"overstates"`` or ``"understates"``.

    The percentage is ``100 |1 - ratio|``: how much smaller (overstates) or larger (understates) the
    measured variance is than the filter's, relative to the filter's.  Innovations scaled by 0.8 give a
    ratio 0.64: "overstates its uncertainty by 36 %".
    """
    pct = 100.0 * abs(1.0 - ratio)
    if lo <= ratio <= hi:
        return "matches", pct, "the filter's uncertainty matches its errors"
    word = "overstates" if ratio < lo else "understates"
    return word, pct, f"the filter {word} its uncertainty by {pct:.0f} % ({what} variance {ratio:.2f} of what it assumes)"


def kurtosis_limit(n: int) -> float:
    """Excess kurtosis above which ``n`` normalised innovations count as heavy-tailed:
    :data:`KURTOSIS_LIMIT`, or 5 standard errors of a Gaussian's sample kurtosis (``sqrt(24/n)``)."""
    return max(KURTOSIS_LIMIT, 5.0 * math.sqrt(24.0 / max(n, 1)))


class ChannelNis:
    """Per-channel NIS bookkeeping: ``q_i = y_i^2 / S_ii`` of every update, cheaply.

    :meth:`add` writes the values into a preallocated block; each full block is folded into running
    sums (count, ``q``, ``q^2``) and a decimating reservoir (every update until it is full, then every
    2nd, 4th, ... of the whole run, so it stays a uniform sample of the run with bounded memory).
    Non-finite values are left out of both. ``on_fold``, if set, is called with each folded block's
    finite counts and sums of ``q`` per channel (the estimator's road-model adaptation listens there,
    so it costs nothing per update).
    """

    def __init__(self, names: tuple[str, ...] = CHANNELS, block: int = _Q_BLOCK, reservoir: int = _RESERVOIR) -> None:
        m = len(names)
        self.names = names
        self._block = np.zeros((block, m))
        self._flat = memoryview(self._block.reshape(-1))  # the block's memory, for add4
        self._pos = 0
        self._block_len = block
        self._base = 0  # values folded so far
        self._sums = np.zeros((3, m))  # finite count, sum q, sum q^2
        self._cap = reservoir
        self._res = np.zeros((reservoir + block, m))
        self._res_n = 0
        self._stride = 1
        self.on_fold: Callable[[np.ndarray, np.ndarray], None] | None = None

    def add(self, y: np.ndarray, inv_s: np.ndarray) -> None:
        """One update's innovations ``y`` and ``1 / diag(S)``."""
        q = self._block[self._pos]
        np.multiply(y, y, out=q)
        q *= inv_s
        self._pos += 1
        if self._pos == len(self._block):
            self._fold()

    def __getstate__(self) -> dict:  # a copy's _flat is of its own block (a memoryview is not copied)
        return {k: v for k, v in self.__dict__.items() if k != "_flat"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._flat = memoryview(self._block.reshape(-1))

    def add4(self, q0: float, q1: float, q2: float, q3: float) -> None:
        """One update's ``q_i = y_i^2 / S_ii`` of four channels as floats (what :meth:`add` computes)."""
        pos = self._pos
        _PACK4(self._flat, 32 * pos, q0, q1, q2, q3)  # block[pos] = q (four channels), one C call
        self._pos = pos = pos + 1
        if pos == self._block_len:
            self._fold()

    def _fold(self) -> None:
        n = self._pos
        if n == 0:
            return
        block = self._block[:n]
        finite = np.isfinite(block)
        b = np.where(finite, block, 0.0)
        counts, sums = finite.sum(axis=0), b.sum(axis=0)
        self._sums += np.vstack([counts, sums, (b * b).sum(axis=0)])
        if self.on_fold is not None:
            self.on_fold(counts, sums)
        # the reservoir holds the values whose index is a multiple of the stride, from the first
        take = block[(-self._base) % self._stride::self._stride]
        r = self._res_n
        self._res[r:r + len(take)] = take
        r += len(take)
        while r > self._cap:  # full: keep every other one, and from now on every (2 stride)-th
            half = (r + 1) // 2
            self._res[:half] = self._res[0:r:2].copy()
            r, self._stride = half, 2 * self._stride
        self._res_n = r
        self._base += n
        self._pos = 0

    def sums(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[np.ndarray]]:
        """Per channel: finite values, sum of ``q``, sum of ``q^2``, and the reservoir's finite ``q``.

        Reading changes nothing: the current, partly filled block is added to copies, so the folds (and
        the adaptation that listens to them) happen at the same updates whether or not anyone reads.
        """
        block = self._block[:self._pos]
        finite = np.isfinite(block)
        b = np.where(finite, block, 0.0)
        n, s1, s2 = self._sums + np.vstack([finite.sum(axis=0), b.sum(axis=0), (b * b).sum(axis=0)])
        res = np.concatenate([self._res[:self._res_n], block[(-self._base) % self._stride::self._stride]])
        return n, s1, s2, [res[np.isfinite(res[:, i]), i] for i in range(len(self.names))]

    def consistency(self, alpha: float = 0.05) -> dict[str, dict[str, object]]:
        """Per channel, from the counts, sums of ``q = y_i^2 / S_ii`` and of ``q^2``, and a sample of ``q``:

        * ``nis_mean`` with its 95 % bounds ``chi2.ppf([a/2, 1-a/2], N) / N`` (chi-square, 1 dof);
        * ``excess_kurtosis`` of ``y_i / sqrt(S_ii)``, ``E[q^2] / E[q]^2 - 3`` (0 for a Gaussian);
          above :func:`kurtosis_limit` the innovations are heavy-tailed (``gaussian`` False), the mean is
          dominated by the tails, and the measure is the median instead: ``median_ratio``
          = median(q) / :data:`CHI2_1_MEDIAN`, with 95 % bounds from the binomial spread of the sample
          median (``chi2.ppf(0.5 -+ z/(2 sqrt(M)), 1) / 0.4549`` for ``M`` samples);
        * ``measure`` (``"mean"`` or ``"median"``), its ``ratio`` and ``bounds``, and ``verdict``,
          ``by_percent`` and ``text`` (:func:`verdict`).
        """
        from scipy.stats import chi2, norm

        out: dict[str, dict[str, object]] = {}
        z = float(norm.ppf(1 - alpha / 2))
        count, s1, s2, samples = self.sums()
        for i, name in enumerate(self.names):
            n = int(count[i])
            if n == 0:
                out[name] = {"updates": 0}
                continue
            mean = float(s1[i] / n)
            lo, hi = (float(b) for b in chi2.ppf([alpha / 2, 1 - alpha / 2], n) / n)
            kurt = float(s2[i] / n / mean ** 2 - 3.0) if mean > 0 else None  # None: all innovations 0
            limit = kurtosis_limit(n)
            gaussian = kurt is None or kurt <= limit
            c: dict[str, object] = {"updates": n, "nis_mean": mean, "nis_mean_bounds": [lo, hi],
                                    "excess_kurtosis": kurt, "kurtosis_limit": limit, "gaussian": gaussian}
            sample = samples[i]
            if sample.size:
                m = sample.size
                med = float(np.median(sample)) / CHI2_1_MEDIAN
                half = z * 0.5 / math.sqrt(m)
                mlo, mhi = (float(b) for b in chi2.ppf([max(0.5 - half, 1e-12), min(0.5 + half, 1 - 1e-12)], 1)
                            / CHI2_1_MEDIAN)
                c.update(median_ratio=med, median_ratio_bounds=[mlo, mhi], median_samples=m)
            if gaussian or not sample.size:
                ratio, bounds, measure = mean, [lo, hi], "mean"
            else:
                ratio, bounds, measure = c["median_ratio"], c["median_ratio_bounds"], "median"
            word, pct, text = verdict(ratio, bounds[0], bounds[1], "innovation" if gaussian else "typical innovation")
            c.update(measure=measure, ratio=ratio, bounds=bounds, verdict=word, by_percent=pct, text=text)
            out[name] = c
        return out


def nis_consistency(nis_values: list[float], channels: ChannelNis, alpha: float = 0.05,
                    steady_state_from_update: int | None = None, **extra: object) -> dict[str, object]:
    """A filter's whole-run consistency section: the mean of its NIS values (``m`` = 4 per update)
    against the two-sided chi-square bounds ``chi2.ppf([a/2, 1-a/2], N m) / N``, the fraction of
    single values inside ``chi2.ppf([a/2, 1-a/2], m)``, and per channel (:meth:`ChannelNis.consistency`);
    ``extra`` entries are appended. Non-finite values are left out and counted (``non_finite_nis``)."""
    from scipy.stats import chi2

    nis = np.asarray(nis_values)
    finite = np.isfinite(nis)
    if not finite.all():
        extra["non_finite_nis"] = int(nis.size - finite.sum())
        nis = nis[finite]
    n, m = len(nis), 4
    if n == 0:
        return {"updates": 0, "steady_state_from_update": steady_state_from_update, **extra}
    lo, hi = chi2.ppf([alpha / 2, 1 - alpha / 2], n * m) / n
    lo1, hi1 = chi2.ppf([alpha / 2, 1 - alpha / 2], m)
    inside = float(np.mean((nis >= lo1) & (nis <= hi1)))
    mean = float(nis.mean())
    return {
        "updates": n, "dof": m, "nis_mean": mean, "nis_mean_bounds": [float(lo), float(hi)],
        "nis_mean_consistent": bool(lo <= mean <= hi),
        "fraction_inside_single_bounds": inside, "single_bounds": [float(lo1), float(hi1)],
        "expected_fraction": 1 - alpha, "steady_state_from_update": steady_state_from_update,
        "channels": channels.consistency(alpha), **extra,
    }
