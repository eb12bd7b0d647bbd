"""Online adaptation of the estimator's road-process model by covariance matching of its innovations.

A real ECU does not know the road class, so the intensity of the road process (and of the body's
model error) is learnt from the filter's own innovations. The method is covariance matching on the
innovation sequence (Mehra 1970, "On the identification of variances and adaptive Kalman
filtering", IEEE TAC 15(2); Myers & Tapley 1976, "Adaptive sequential estimation with unknown noise
statistics", IEEE TAC 21(4); in the scaling form of Mohamed & Schwarz 1999, "Adaptive Kalman
filtering for INS/GPS", J. Geodesy 73), on by default in the ECU (:class:`~ecu.config.EcuConfig`): for a filter whose model is right, the sample covariance of
the innovations equals the innovation covariance ``S`` the filter predicts, so the ratio
``mean(y_i^2) / S_ii`` (the per-channel NIS) is 1; a ratio off 1 scales the process noise that
drives that channel.

Two scales, one per channel group, because the groups see different parts of ``Q``:

* ``road``: the road-velocity intensity (the white noise of the Gauss-Markov road), driven by the
  wheel channels, whose innovations the road dominates (the tyre spring sees the road directly);
* ``body``: the model-error intensity on the body's heave and pitch, driven by the body channels.

The update is a stochastic approximation of ``E[ratio] = 1``, ``s <- s (1 + gain (ratio - 1) / share)``,
clipped to a factor :data:`MAX_STEP` per adaptation and to ``[lo, hi]`` overall (a step in log
space, ``log s <- log s + gain log(ratio)``, settles where the *median* window ratio is 1: on the
paper road, whose held steps make a 1 s window's NIS spread 0.8-1.7, that left the mean at 1.14). ``share`` is the
part of the group's predicted innovation variance that is not sensor noise, ``1 - R_ii / S_ii``
(the estimator passes the road group's; the body channels' ``S`` is nearly all sensor noise, so a
window's NIS noise divided by it would walk the body scale: 1 there): where the sensor noise dominates ``S`` (a smooth road: ISO A at 10 m/s)
the NIS moves little with the scale, and a step of the NIS ratio alone would take tens of windows;
dividing by the share (at least :data:`MIN_SHARE`) is the first-order solution of
``S(s) = sample covariance`` (Mehra 1970), so a wrong start settles in a few windows; a ratio off
by more than 2x takes the whole step, one within it ``gain`` of it (averaging the window noise).

It runs on a slow time scale (every
``every`` updates, from the blocks :class:`~ecu.consistency.ChannelNis` folds anyway) and only when a
group's ratio leaves ``1 +- band``, so on a stationary road the model settles and the steady gain is
recomputed (a DARE, in steps over the following cycles: :mod:`ecu.model_switch`) only when the road changes. The class is pure bookkeeping: the estimator owns the
filter and recomputes its gain when :meth:`RoadAdapter.take` returns new scales.

Fast attack (the maneuver detection of target tracking with an adjustable process-noise level,
Bar-Shalom, Li & Kirubarajan 2001, "Estimation with Applications to Tracking and Navigation",
sect. 11.2): a road that changes, a bump or a pothole on a smooth road, makes the road group's NIS
of one short block (``block`` updates, 32 ms) far larger than its chi-square spread allows; above
``attack`` the road scale is raised at once by that block's corrected ratio (at most
:data:`MAX_ATTACK`), so the gain follows the event within the block instead of a window later. The
slow windows bring it back down (the release). Off by default: measured worse (module end).

What it gives (issue 14's ``hil estimate`` table, 30 s; its "after" configuration
:data:`hil_suspension.sim.estimation.AFTER`: the velocity road model started at ISO C, 20 m/s, the ride
height): a displacement model steered to a wheel NIS of 1 lowers the road intensity and the body
velocity gets worse (ISO A at 10 m/s: 25 %); the velocity model's one-step innovation overstates the
band-limited ISO road less, and steered to 1 it passed 37 of 45 cases alone (every ISO class and speed
but ISO A at 10 m/s with sky-hook, 11.6 %, 1.1 mm/s; the paper road with sky-hook 10.6 %; the bump and
the pothole, 15-34 %), and 44 of 45 with the event step of :mod:`ecu.fading` (all but that ISO A case;
45 of 45 under 30 % drops, 1-5 step delays and rejected repeats). Where the road is
flat, the NIS falls toward 1 only as the scale falls toward 0 (about 0.6x per window), so a flat road
after a bump stays at a wheel NIS of 0.4-0.8. The fast attack, tried on a bump at 10 m/s with
sky-hook: it raised the road scale 90x one block after the impact and the front body velocity error
went from 21 % to 227 % (an offset of body and wheel velocity with the road velocity, which a large
road intensity no longer pulls back); capped at the start model it was still 217 %: the raise comes
after the impact has moved the state, so it is off by default. A single event is the event step's
(:mod:`ecu.fading`): a jump of the tyre deflection within the update that sees it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil_suspension.dbc.values import ConfigError, check_int, check_number

#: largest factor a scale may change by in one adaptation (the innovations of a 1-2 s window are noisy)
MAX_STEP = 4.0
#: the smallest share of a group's innovation variance the step divides by (a window's NIS has a
#: spread of about 0.03: divided by a share near 0, as the body channels' is, it would be noise)
MIN_SHARE = 0.2
#: largest factor the road scale may rise by in one attack
MAX_ATTACK = 1e3
#: the defaults: updates per adaptation window, and the NIS band inside which nothing changes
ADAPT_EVERY = 1024
ADAPT_BAND = 0.05
#: a shorter first window (``first``; the windows double from it up to ``every``), tried with 128 on the
#: paper road from ISO C's start (16x too low): the scale overshot to 121x, body-velocity error 43 % over
#: 1-3 s against 9.6 % with windows of 1024 from the start; so off by default (``first`` = ``every``)
#: the defaults: updates per attack block, and the road group's block NIS mean that triggers an attack
#: (0: off, the default: measured worse, module docstring; 4 on 64 chi-square(1) values is p < 1e-40
#: for a consistent filter)
ADAPT_BLOCK = 32
ADAPT_ATTACK = 0.0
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
    overstates that innovation by a nearly class-independent factor, module docstring); ``first``: the
    first window's updates (``None``: ``every``, all windows alike), each next window twice the previous
    up to ``every``; ``groups``: the scales that adapt (:data:`GROUPS`; the ECU's default: the road's only,
    module docstring).
    """

    every: int = ADAPT_EVERY
    band: float = ADAPT_BAND
    gain: float = 0.7
    lo: float = 1e-3
    hi: float = 1e3
    road_target: float = 1.0
    block: int = ADAPT_BLOCK
    attack: float = ADAPT_ATTACK
    first: int | None = None
    groups: tuple[str, ...] = ("road", "body")

    def __post_init__(self) -> None:
        check_int(self.every, "adapt every", low=64)
        check_number(self.band, "adapt band", nonnegative=True)
        check_number(self.gain, "adapt gain", positive=True, high=1.0)  # above 1 it overshoots
        check_number(self.lo, "adapt lo", positive=True, high=1.0)
        check_number(self.hi, "adapt hi", low=1.0)
        check_number(self.road_target, "adapt road_target", positive=True)
        check_int(self.block, "adapt block", low=8, high=self.every)
        if self.first is None:
            object.__setattr__(self, "first", self.every)
        check_int(self.first, "adapt first", low=8, high=self.every)
        object.__setattr__(self, "groups", tuple(self.groups))
        bad = sorted(set(self.groups) - set(GROUPS))
        if bad:
            raise ConfigError(f"adapt groups must be among {sorted(GROUPS)}, got {bad}")
        if self.attack != 0:
            check_number(self.attack, "adapt attack", low=1.5)  # nearer 1 the chi-square spread triggers it


class RoadAdapter:
    """The covariance-matching state: per-channel NIS sums since the last adaptation, and the scales.

    :meth:`add` takes a folded block's finite counts and sums of ``q = y_i^2 / S_ii``; once ``every``
    updates are in, or a block's road NIS is above ``attack``, :attr:`due` is set and :meth:`take`
    returns the new scales (or ``None`` when every group is inside its band), and starts the next window.
    """

    def __init__(self, config: AdaptConfig) -> None:
        self.config = config
        self.scales = {"road": 1.0, "body": 1.0}
        self.adaptations = 0  # windows that changed the model
        self.windows = 0  # windows judged
        self.attacks = 0  # blocks that raised the road scale at once
        self._attack: float | None = None  # the triggering block's road NIS ratio
        self.last_ratios: dict[str, float] = {}
        self._count = np.zeros(4)
        self._sum = np.zeros(4)
        self.window = config.first  # the current window's updates (doubling up to config.every)
        self.due = False

    def add(self, counts: np.ndarray, sums: np.ndarray) -> None:
        """One folded block of the per-channel NIS."""
        self._count += counts
        self._sum += sums
        if self._count.min() >= self.window:
            self.due = True
        ch = list(GROUPS["road"])
        n = counts[ch].sum()
        if self.config.attack and n and sums[ch].sum() / n > self.config.attack * self.config.road_target:
            self._attack = max(self._attack or 0.0, float(sums[ch].sum() / n) / self.config.road_target)
            self.due = True

    def restart(self) -> None:
        """Forget the current window (after a reset of the filter: its innovations are not the road's)."""
        self._count[:] = 0
        self._sum[:] = 0
        self.due = False
        self._attack = None

    def take(self, shares: dict[str, float] | None = None) -> dict[str, float] | None:
        """The new scales after a full window or an attack, or ``None`` when nothing changes (and a new
        window). ``shares``: per group, the part of its predicted innovation variance that is not
        sensor noise (module docstring; ``None``: 1)."""
        c = self.config
        shares = shares or {}
        attack = self._attack
        if attack is not None:
            self.restart()  # the window holds the event: the release starts after it
            share = min(max(shares.get("road", 1.0), 1e-3), 1.0)
            new = min(self.scales["road"] * min(1.0 + (attack - 1.0) / share, MAX_ATTACK), c.hi)
            if new == self.scales["road"]:
                return None
            self.scales["road"] = new
            self.attacks += 1
            self.adaptations += 1
            return dict(self.scales)
        ratios = {g: float(self._sum[list(ch)].sum() / self._count[list(ch)].sum()) for g, ch in GROUPS.items()}
        ratios["road"] /= c.road_target
        self.restart()
        self.window = min(2 * self.window, c.every)
        self.windows += 1
        self.last_ratios = ratios
        changed = False
        for group, ratio in ratios.items():
            if group not in c.groups or not (math.isfinite(ratio) and ratio > 0) or abs(ratio - 1.0) <= c.band:
                continue
            share = min(max(shares.get(group, 1.0), MIN_SHARE), 1.0)
            gain = 1.0 if abs(math.log(ratio)) > math.log(2.0) else c.gain  # far off: the whole step
            step = min(max(1.0 + gain * (ratio - 1.0) / share, 1.0 / MAX_STEP), MAX_STEP)
            new = min(max(self.scales[group] * step, c.lo), c.hi)
            if new != self.scales[group]:
                self.scales[group] = new
                changed = True
        if not changed:
            return None
        self.adaptations += 1
        return dict(self.scales)
