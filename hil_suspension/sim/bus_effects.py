"""The CAN effects of ``hil estimate`` (:mod:`hil_suspension.sim.estimation`) on the stream of readings
between plant and estimator: which readings reach the estimator at each step, and how it takes them.

The effects (:class:`Effect`, :func:`delivery`, seeded; :func:`deliver` hands a step's readings over):

* drop: a reading is lost with probability ``drop``; the estimator predicts only;
* delay: the reading of step ``j`` arrives at ``j + d_j``, ``d_j`` uniform in ``delay`` (steps).
  ``delay3``, ``delay1-5``: the frame carries its sample's step (the secured contract's stamp), so
  each reading is applied at its own step when it arrives, ``est.update_late(z_j, u_{j-1}, k - j)``
  (roll-back and replay, :mod:`ecu.late`; what the ECU does on the secured contract); several
  arriving in one step are all applied, the oldest first; one later than the estimator's
  ``max_lag`` is refused by it (counted in the row). ``delay3-as-current``: no time stamp (the plain
  contract): it is used as the current one (with ``u_{k-1}``); when several arrive in one step the
  newest is used, one older than a reading already used is discarded (its E2E counter would be out
  of sequence). Both modes draw the same arrivals, so their rows compare the same bus;
* repeat: with probability ``repeat`` the frame of a step is the previous delivery again instead
  of the fresh reading. ``repeat_applied=False``: the E2E counter rejects the repeat (predict
  only); ``True``: the estimator uses the stale reading (no E2E).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from hil_suspension.dbc.values import ConfigError
from hil_suspension.ecu.estimator import Estimator


class EstimationError(ConfigError):
    """A bad specification of an estimation table (road, law, effect, variant, run length)."""


# ------------------------------------------------------------------------------------------------
# CAN effects on the reading stream


@dataclass(frozen=True)
class Effect:
    """What the bus does to the readings: loss, delay and repeats (see the module docstring)."""

    name: str = "none"
    drop: float = 0.0  # probability a reading is lost
    delay: tuple[int, int] = (0, 0)  # steps, lowest and highest (uniform per reading)
    repeat: float = 0.0  # probability a step's frame is the previous delivery again
    repeat_applied: bool = False  # the estimator uses a repeat (True) or E2E rejects it (False)
    as_current: bool = False  # a late reading is used as the current one (no time stamp), not at its step

    @property
    def stamped(self) -> bool:
        """Readings are applied at their own step (time stamp and E2E; not with an applied repeat,
        which only a stream without E2E lets through)."""
        return not self.as_current and not self.repeat_applied

    @property
    def clean(self) -> bool:
        return self.drop == 0 and self.delay == (0, 0) and self.repeat == 0

    @property
    def error_limit(self) -> float:
        """Relative RMS error that passes: 10 %, 15 % with any effect."""
        return 0.10 if self.clean else 0.15

    @property
    def nis_tolerance(self) -> float:
        """Relative distance of the mean NIS from its dof that passes: 10 %, 20 % with any effect."""
        return 0.10 if self.clean else 0.20


_EFFECT = re.compile(r"^(none|drop(\d+(?:\.\d+)?)|delay(\d+)(?:-(\d+))?(-as-current)?|repeat(\d+(?:\.\d+)?)?(?:-(applied|rejected))?)$")
EFFECT_USAGE = ("none, drop<percent> (drop30), delay<steps> or delay<low>-<high> (delay3, delay1-5; "
                "-as-current: used as the current reading, delay1-5-as-current), "
                "repeat[<percent>][-applied|-rejected] (repeat: 30 %, both)")


def parse_effects(specs: str | Iterable[str]) -> list[Effect]:
    """Effects from ``none,drop30,delay3,delay1-5,repeat`` (a comma text or a list); a bare
    ``repeat`` is 30 % and gives two effects, the E2E-rejected and the applied one."""
    items = [s for s in (specs.split(",") if isinstance(specs, str) else specs)]
    items = [s.strip().lower() for s in items if s.strip()]
    if not items:
        raise EstimationError(f"effects: expected at least one of {EFFECT_USAGE}")
    out: list[Effect] = []
    for s in items:
        m = _EFFECT.match(s)
        if not m:
            raise EstimationError(f"unknown effect {s!r}; expected {EFFECT_USAGE}")
        if s == "none":
            out.append(Effect())
        elif m.group(2) is not None:
            out.append(Effect(s, drop=_percent(m.group(2), s)))
        elif m.group(3) is not None:
            lo = int(m.group(3))
            hi = int(m.group(4)) if m.group(4) is not None else lo
            if hi < lo:
                raise EstimationError(f"effect {s!r}: the delay range {lo}-{hi} runs from high to low; give {hi}-{lo}")
            out.append(Effect(s, delay=(lo, hi), as_current=m.group(5) is not None))
        else:
            rate = _percent(m.group(6), s) if m.group(6) is not None else 0.30
            base = f"repeat{round(rate * 100):d}"
            modes = [m.group(7) == "applied"] if m.group(7) else [False, True]
            out.extend(Effect(f"{base}-{'applied' if a else 'rejected'}", repeat=rate, repeat_applied=a) for a in modes)
    return list(dict.fromkeys(out))


def _percent(text: str, spec: str) -> float:
    p = float(text)
    if not 0 < p < 100:
        raise EstimationError(f"effect {spec!r}: the percentage must be above 0 and below 100, got {text}")
    return p / 100.0


@dataclass(frozen=True)
class Delivery:
    """Per step ``k``: ``source[k]``, the reading the estimator gets (-1: none; the newest when
    several come), ``repeated[k]`` (it is a repeat of the previous delivery) and ``use[k]`` (the
    estimator updates with it). ``applied``: when stamped (:attr:`Effect.stamped`), per step the
    readings applied at their own step, oldest first (``use[k]`` = any; ``None``: as the current one)."""

    source: np.ndarray
    repeated: np.ndarray
    use: np.ndarray
    applied: tuple[tuple[int, ...], ...] | None = None

    def current(self, k: int) -> bool:
        """Whether step ``k``'s own reading updates the estimator at ``k`` (else its cycle is predict
        only, whatever late readings it places at earlier steps)."""
        if self.applied is None:
            return bool(self.use[k])
        return k in self.applied[k]


def delivery(n: int, effect: Effect, seed: int = 0) -> Delivery:
    """Which of ``n`` readings reaches the estimator at each step under ``effect`` (pure, seeded)."""
    rng = np.random.default_rng(seed)
    lo, hi = effect.delay
    arrive = np.arange(n) + (rng.integers(lo, hi + 1, n) if hi > 0 else 0)
    lost = rng.random(n) < effect.drop
    again = rng.random(n) < effect.repeat
    sent = np.flatnonzero(~lost & (arrive < n))
    arrivals: list[list[int]] = [[] for _ in range(n)]
    for j in sent[np.argsort(arrive[sent], kind="stable")]:  # per step, in the order sampled
        arrivals[arrive[j]].append(int(j))
    source, repeated = np.full(n, -1), np.zeros(n, dtype=bool)
    applied: list[tuple[int, ...]] = [()] * n
    last = -1
    for k in range(n):
        if again[k] and last >= 0:  # the previous frame once more, in place of the fresh ones
            source[k], repeated[k] = last, True
        elif effect.stamped and arrivals[k]:  # each at its own step (a repeat's stamp is never applied again)
            applied[k] = tuple(arrivals[k])
            source[k] = arrivals[k][-1]
            last = max(last, source[k])
        elif arrivals[k] and arrivals[k][-1] > last:
            source[k] = last = arrivals[k][-1]
    use = (source >= 0) & (~repeated if not effect.repeat_applied else True)
    return Delivery(source, repeated, use, tuple(applied) if effect.stamped else None)


def apply_effects(readings: np.ndarray, effect: Effect, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(delivered, use)``: the readings (rows) as the estimator gets them (the newest when several
    come), NaN where none comes, and whether it updates at each step (:func:`delivery`)."""
    readings = np.asarray(readings, dtype=float)
    d = delivery(len(readings), effect, seed)
    out = np.full_like(readings, np.nan)
    got = d.source >= 0
    out[got] = readings[d.source[got]]
    return out, d.use


def deliver(est: Estimator, d: Delivery, k: int, readings: np.ndarray, forces: np.ndarray) -> None:
    """Step ``k``'s updates: the reading of step ``j`` sampled while ``forces[j - 1]`` acted (zero
    before the first step); when stamped each at its own step (:meth:`Estimator.update_late`, ``k - j``
    late), else the delivered one as the current reading."""
    if d.applied is None:
        if d.use[k]:
            est.update(readings[d.source[k]], forces[k - 1] if k else np.zeros(2))
        return
    for j in d.applied[k]:
        est.update_late(readings[j], forces[j - 1] if j else np.zeros(2), k - j)
