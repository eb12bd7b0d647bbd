"""Online adaptation of the estimator's road-process model by covariance matching of its innovations.

A real ECU does not know the road class, so the intensity of the road process (and of the body's
model error) is learnt from the filter's own innovations. The method is covariance matching on the
innovation sequence (Mehra 1970, "On the identification of variances and adaptive Kalman
filtering", IEEE TAC 15(2); Myers & Tapley 1976, "Adaptive sequential estimation with unknown noise
statistics", IEEE TAC 21(4); in the scaling form of Mohamed & Schwarz 1999, "Adaptive Kalman
filtering for INS/GPS", J. Geodesy 73): for a filter whose model is right, the sample covariance of
the innovations equals the innovation covariance ``S`` the filter predicts, so the ratio
``mean(y_i^2) / S_ii`` (the per-channel NIS) is 1; a ratio off 1 scales the process noise that
drives that channel.

Two scales, one per channel group, because the groups see different parts of ``Q``:

* ``road``: the road-velocity intensity (the white noise of the Gauss-Markov road), driven by the
  wheel channels, whose innovations the road dominates (the tyre spring sees the road directly);
* ``body``: the model-error intensity on the body's heave and pitch, driven by the body channels.

The update is multiplicative in log space, ``log s <- log s + gain log(ratio)``, clipped to a factor
:data:`MAX_STEP` per adaptation and to ``[lo, hi]`` overall; it runs on a slow time scale (every
``every`` updates, from the blocks :class:`~ecu.consistency.ChannelNis` folds anyway) and only when a
group's ratio leaves ``1 +- band``, so on a stationary road the model settles and the steady gain is
recomputed (a DARE) only when the road changes. The class is pure bookkeeping: the estimator owns the
filter and recomputes its gain when :meth:`RoadAdapter.take` returns new scales.

What the wheel channels' NIS measures (issue 14's road-model study, :mod:`ecu.road_models`): with one
road state per wheel the model's road velocity is white, so its predicted one-step wheel innovation is
``(kt/m_t)^2 qc dt`` while the plant's ISO road is band-limited (nothing above ``n_max v``) and its
one-step change is nearly predictable: the matched model gives a wheel NIS of 0.12-0.17 on every ISO
class and speed, not 1. Steering that NIS to 1 lowers the road intensity about 8x and the body velocity
gets worse. Steering it to ``road_target`` (0.13) from ISO C's model at 20 m/s (15.2 mm, 0.46 s)
reaches the target (ISO A at 10 m/s, ISO C at 20 m/s with sky-hook: wheel NIS 0.13) but does not
help the body velocity (ISO A at 10 m/s: 24.6 % against 18.4 % with the matched fixed model and
24.5 % with the defaults; ISO D at 30 m/s: 89 % in its start-up transient): the correlation time must
follow the speed too, and the road scale alone cannot give it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil_suspension.dbc.values import check_int, check_number

#: largest factor a scale may change by in one adaptation (the innovations of a 1-2 s window are noisy)
MAX_STEP = 4.0
#: the defaults: updates per adaptation window, and the NIS band inside which nothing changes
ADAPT_EVERY = 1024
ADAPT_BAND = 0.05
#: the channel groups of the measurement vector ``[body_f, body_r, wheel_f, wheel_r]``
GROUPS = {"body": (0, 1), "road": (2, 3)}


@dataclass(frozen=True, slots=True)
class AdaptConfig:
    """How the estimator adapts its road model (``None`` in place of one: a fixed model).

    ``every``: updates per adaptation window; ``band``: relative distance of a group's NIS ratio
    from 1 within which nothing changes; ``gain``: fraction of the log-ratio applied per window
    (below 1 it averages the window noise over several windows); ``lo``/``hi``: the scales' range
    relative to the configured model; ``road_target``: the wheel channels' NIS the road scale steers to
    (1: a road model whose one-step innovation is right; a one-state model of a band-limited ISO road
    overstates that innovation by a nearly class-independent factor, module docstring).
    """

    every: int = ADAPT_EVERY
    band: float = ADAPT_BAND
    gain: float = 0.7
    lo: float = 1e-3
    hi: float = 1e3
    road_target: float = 1.0

    def __post_init__(self) -> None:
        check_int(self.every, "adapt every", low=64)
        check_number(self.band, "adapt band", nonnegative=True)
        check_number(self.gain, "adapt gain", positive=True, high=1.0)  # above 1 it overshoots
        check_number(self.lo, "adapt lo", positive=True, high=1.0)
        check_number(self.hi, "adapt hi", low=1.0)
        check_number(self.road_target, "adapt road_target", positive=True)


class RoadAdapter:
    """The covariance-matching state: per-channel NIS sums since the last adaptation, and the scales.

    :meth:`add` takes a folded block's finite counts and sums of ``q = y_i^2 / S_ii``; once ``every``
    updates are in, :attr:`due` is set and :meth:`take` returns the new scales (or ``None`` when every
    group is inside its band), and starts the next window.
    """

    def __init__(self, config: AdaptConfig) -> None:
        self.config = config
        self.scales = {"road": 1.0, "body": 1.0}
        self.adaptations = 0  # windows that changed the model
        self.windows = 0  # windows judged
        self.last_ratios: dict[str, float] = {}
        self._count = np.zeros(4)
        self._sum = np.zeros(4)
        self.due = False

    def add(self, counts: np.ndarray, sums: np.ndarray) -> None:
        """One folded block of the per-channel NIS."""
        self._count += counts
        self._sum += sums
        if self._count.min() >= self.config.every:
            self.due = True

    def restart(self) -> None:
        """Forget the current window (after a reset of the filter: its innovations are not the road's)."""
        self._count[:] = 0
        self._sum[:] = 0
        self.due = False

    def take(self) -> dict[str, float] | None:
        """The new scales after a full window, or ``None`` when nothing changes (and a new window)."""
        c = self.config
        ratios = {g: float(self._sum[list(ch)].sum() / self._count[list(ch)].sum()) for g, ch in GROUPS.items()}
        ratios["road"] /= c.road_target
        self.restart()
        self.windows += 1
        self.last_ratios = ratios
        changed = False
        for group, ratio in ratios.items():
            if not (math.isfinite(ratio) and ratio > 0) or abs(ratio - 1.0) <= c.band:
                continue
            step = min(max(ratio, 1.0 / MAX_STEP), MAX_STEP) ** c.gain
            new = min(max(self.scales[group] * step, c.lo), c.hi)
            if new != self.scales[group]:
                self.scales[group] = new
                changed = True
        if not changed:
            return None
        self.adaptations += 1
        return dict(self.scales)
