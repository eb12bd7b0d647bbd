"""Estimator accuracy across roads, speeds and control laws, in a closed loop without CAN.

One case is the plant's numerical core (:class:`~hil_suspension.plant.core.PlantCore`, the
in-wheel-motor half car by default) closed by the ECU's estimator
(:class:`~hil_suspension.ecu.estimator.Estimator`) and a control law
(:func:`~hil_suspension.ecu.laws.make_law`), stepped at the DBC's sensor cycle time::

    z_k = wire(plant.sense())          # saturated to the DBC range, rounded to its resolution
    (the CAN effects choose which readings, if any, reach the estimator at step k)
    est.update(z, u_{k-1})             # or skipped: predict only; a late z_j: see delay below
    corner = est.corner_estimate()     # compared with plant.truth() at t_k
    u_k = law(corner); est.predict(u_k); plant.advance(u_k)

The accelerometers sampled at ``t_k`` see the force of step ``k-1``, as on the bus.

CAN effects on the stream of readings between plant and estimator: drops, delays (applied at
their own step, or as the current reading) and repeats (:mod:`hil_suspension.sim.bus_effects`).

Per case (:func:`run_case`): the relative and absolute RMS error of the body and wheel
velocity per corner over a window (after ``settle`` s on a random road; around the event for a
bump or a pothole, which is placed at ``settle`` s), the mean NIS per accelerometer channel over
the same window (on a bump or a pothole shown, not judged: the innovations of one deterministic event
are no sample of a stationary process, so their mean has no chi-square bounds; the run goes on to the
duration and the flat road's mean after the event window is kept as ``after_mean``, not judged
either: a road of zero intensity is overstated by any road model with a positive one) (from :meth:`Estimator.channels.sums <ecu.estimator.ChannelNis.sums>`, one
chi-square dof each) and the whole run's verdict (:meth:`Estimator.consistency`), and the NEES
of the truth-frame quantities (``e' (C P C')^-1 e`` with :meth:`Estimator.quantity_covariance`,
8 dof, every :data:`NEES_STRIDE`-th step of the window).

A variant is the estimator's keyword arguments (``road_model`` as a dict of
:class:`~ecu.road_models.RoadModel` fields, or ``"matched"``: :func:`matched_road_model` of the case's
road) and one more (:data:`CASE_KEYS`): ``height`` (the ride-height frame every SENS_HEIGHT cycle,
read by the plant's :class:`~hil_suspension.plant.sensors.HeightSensors`, rounded as the wire does,
:meth:`Estimator.update_height`). :data:`AFTER` is issue 14's "after" configuration. Each row also carries the filter's own std of the velocities at
the end (``body_pred_mm_s``, ``wheel_pred_mm_s``), the Riccati prediction to set against the error.

Pass: every corner's error <= 10 % (15 % with effects) or <= 1 mm/s absolute (a tiny true RMS,
e.g. after a bump), and every channel's window NIS mean within +-10 % (+-20 % with effects)
of its 1 dof (a random road's; an event road passes on its errors). :func:`run_cases` runs cases over processes; every case is seeded from its own
description, so the result does not depend on the number of processes.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import inspect
import json
import os
import zlib
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from hil_suspension.dbc import Contract
from hil_suspension.dbc.values import ConfigError, check_int, check_number, json_safe, parse_pairs
from hil_suspension.ecu.estimator import CHANNELS, QUANTITIES, Estimator, SensorNoise
from hil_suspension.ecu.laws import make_law
from hil_suspension.ecu.nominal import Calibration
from hil_suspension.ecu.config import ADAPT_GROUPS, FADE, MODEL_PSD
from hil_suspension.ecu.model_switch import HEIGHT_TIMEOUT
from hil_suspension.ecu.road_models import ROAD_STD, ROAD_TAU, VELOCITY_START, iso_displacement, paper_displacement
from hil_suspension.plant.core import TRUTH, PlantCore, PlantDivergedError
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road, wheel_delays
from hil_suspension.plant.road.iso import IsoRoad
from hil_suspension.plant.road.paper import PaperRandomRoad
from hil_suspension.plant.sensors import HeightSensors, SensorConfig
from hil_suspension.sim.bus_effects import (EFFECT_USAGE, Delivery, Effect, EstimationError, apply_effects,
                                           deliver, delivery, parse_effects)
from hil_suspension.sim.offline import contract_dt

__all__ = ["DEFAULT_LAWS", "DEFAULT_ROADS", "DEFAULT_SPEEDS", "DEFAULT_VARIANTS", "EFFECT_USAGE", "Case", "Delivery",
           "Effect", "EstimationError", "Settings", "apply_effects", "case_seed", "cases", "check_variants", "deliver",
           "delivery", "dumps", "make_estimator", "parse_effects", "parse_law", "report", "run_case", "run_cases",
           "summary_lines", "table_lines", "wire"]  # the bus effects (bus_effects) are part of this API

DEFAULT_ROADS = ("paper", "iso:A", "iso:B", "iso:C", "iso:D", "bump", "pothole")
DEFAULT_SPEEDS = (10.0, 20.0, 30.0)
#: the speed of the roads that are not run at every speed (all but ISO 8608) unless asked
REFERENCE_SPEED = 20.0
#: the laws by their short names: (registry name, gains)
DEFAULT_LAWS = {"passive": ("passive", {}), "skyhook": ("skyhook", {"c_sky": 2500.0}),
                "groundhook": ("groundhook", {"c_grd": 2500.0})}
#: issue 14's "after" configuration, the ECU's defaults (:class:`~ecu.config.EcuConfig`): the velocity
#: road model from ISO C at 20 m/s, learnt online (covariance matching), the ride height, model error 1e-7,
#: the fall-back to the displacement model without the height, the event step (ecu.fading)
AFTER: dict[str, Any] = {"road_model": {"std": VELOCITY_START.std, "tau": VELOCITY_START.tau, "kind": "velocity"},
                         "accel_model_psd": MODEL_PSD, "adapt": {"groups": list(ADAPT_GROUPS)},
                         "height_timeout": HEIGHT_TIMEOUT, "fade": FADE,
                         "height": True}
#: the former defaults ("today" in issue 14): the displacement model of 10 mm, 25 ms, fixed, model error
#: 1e-6, no ride height (the ECU's ``--road-model displacement --road-adapt-every 0 --model-psd 1e-6 --fade 0``)
TODAY: dict[str, Any] = {"road_model": {"std": ROAD_STD, "tau": ROAD_TAU, "kind": "displacement"},
                         "accel_model_psd": 1e-6, "adapt": None, "height": False}
#: the named variants (``hil estimate --variant NAME``)
PRESETS: dict[str, dict[str, Any]] = {"today": TODAY, "after": AFTER}
#: what runs when no variant is given: the ECU's defaults
DEFAULT_VARIANTS: dict[str, dict[str, Any]] = {"after": AFTER}
#: the event window of a bump or pothole: from this long before the front wheel reaches it ...
EVENT_BEFORE = 0.1
#: ... to this long after the rear wheel has
EVENT_AFTER = 2.0
#: absolute RMS error that passes whatever the relative one, m/s
ABS_TOLERANCE = 1e-3
#: NEES is evaluated on every this many steps of the window (the covariance work is the cost)
NEES_STRIDE = 10
#: the velocities compared, in the order of the arrays and of ``TRUTH``
VELOCITIES = ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear")


# ------------------------------------------------------------------------------------------------
# settings and cases


@dataclass(frozen=True)
class Settings:
    """What every case shares: run length (s), step (s; ``None``: the DBC's), seeds, vehicle."""

    duration: float = 30.0
    settle: float = 5.0
    dt: float | None = None
    seed: int = 0
    vehicle: str = "iwm"
    keep_arrays: bool = False  # return the compared velocities of the window in each row

    def checked(self) -> "Settings":
        duration = check_number(self.duration, "duration", unit="s", positive=True, error=EstimationError)
        settle = check_number(self.settle, "settle", unit="s", nonnegative=True, error=EstimationError)
        if settle >= duration:
            raise EstimationError(f"settle {settle:g} s must be shorter than the duration {duration:g} s")
        dt = contract_dt() if self.dt is None else \
            check_number(self.dt, "dt", unit="s", positive=True, error=EstimationError)
        if self.vehicle not in HALF_CARS:
            raise EstimationError(f"unknown vehicle {self.vehicle!r}; choose from {sorted(HALF_CARS)}")
        return dataclasses.replace(self, duration=duration, settle=settle, dt=dt,
                                   seed=check_int(self.seed, "seed", low=0, error=EstimationError))


@dataclass(frozen=True)
class Case:
    road: str
    speed: float
    law: str
    effect: Effect = field(default_factory=Effect)
    variant: str = "after"
    settings: dict[str, Any] = field(default_factory=dict)  # Estimator keyword arguments of the variant

    @property
    def key(self) -> str:
        return f"{self.road}@{self.speed:g}/{self.law}/{self.effect.name}/{self.variant}"


def parse_law(spec: str) -> tuple[str, dict[str, float]]:
    """``skyhook`` or ``skyhook:c_sky=3000`` as (registry name, gains); the short names take the
    default gains of :data:`DEFAULT_LAWS`. The law is built once to check it."""
    name, _, rest = spec.strip().partition(":")
    base, gains = DEFAULT_LAWS.get(name, (name, {}))
    given = parse_pairs(rest, f"law {name!r}", error=EstimationError)
    gains = {**gains, **{k: check_number(v, f"law {name!r} gain {k}", error=EstimationError) for k, v in given.items()}}
    make_law(base, **gains)
    return base, gains


#: variant settings that are not Estimator arguments: the ride-height sensor (``height``: true, its
#: frame every SENS_HEIGHT cycle, with the datasheet's noise)
CASE_KEYS = ("height",)
#: Estimator keyword arguments a variant may set (``cal`` and ``noise`` as dicts of their fields), and CASE_KEYS
VARIANT_KEYS = tuple(p for p in inspect.signature(Estimator).parameters if p != "dt") + CASE_KEYS


def matched_road_model(road: Any) -> dict[str, Any] | None:
    """The closed-form road model (:mod:`ecu.road_models`) of the road the plant makes, as a
    variant's ``road_model``: an ISO 8608 road's displacement model (its velocity intensity and
    variance), the paper road's (its body-band PSD and mean velocity intensity); ``None`` for the
    others (the variant's ``road_std``/``road_tau`` stay)."""
    if isinstance(road, IsoRoad):
        m = iso_displacement(road.gd_n0, road.speed, road.n_min, road.n_max)
    elif isinstance(road, PaperRandomRoad):
        m = paper_displacement(road.std, road.hold)
    else:
        return None
    return {"std": m.std, "tau": m.tau, "kind": m.kind}


def make_estimator(settings: dict[str, Any], dt: float) -> Estimator:
    """The estimator of a variant: ``Estimator(dt=dt, **settings)``, ``cal`` and ``noise`` given as
    dicts of :class:`Calibration` and :class:`SensorNoise` fields, ``road_model`` as a dict of
    :class:`~ecu.road_models.RoadModel` fields (``"matched"``: resolved per case, here the default)."""
    kw = {k: v for k, v in settings.items() if k not in CASE_KEYS}
    if kw.get("road_model") == "matched":  # resolved per case (matched_road_model)
        kw.pop("road_model")
    for key, cls in (("cal", Calibration), ("noise", SensorNoise)):
        if key in kw and isinstance(kw[key], dict):
            names = [f.name for f in dataclasses.fields(cls)]
            bad = sorted(set(kw[key]) - set(names))
            if bad:
                raise EstimationError(f"{key} has no field {bad[0]!r}; choose from {names}")
            kw[key] = cls(**kw[key])
    try:
        return Estimator(dt=dt, **kw)
    except ConfigError as exc:
        raise EstimationError(str(exc)) from None


def check_variants(variants: dict[str, dict[str, Any]], dt: float | None = None) -> dict[str, dict[str, Any]]:
    """The variants, each checked by building its estimator once (one error naming the variant)."""
    if not variants:
        raise EstimationError("variants: expected at least one")
    dt = contract_dt() if dt is None else dt
    for name, kw in variants.items():
        if not isinstance(kw, dict):
            raise EstimationError(f"variant {name!r}: expected a JSON object of estimator settings, got {kw!r}")
        bad = sorted(set(kw) - set(VARIANT_KEYS))
        if bad:
            raise EstimationError(f"variant {name!r}: the estimator has no setting {bad[0]!r}; "
                                  f"choose from {list(VARIANT_KEYS)}")
        try:
            make_estimator(kw, dt)
        except (TypeError, ValueError) as exc:
            raise EstimationError(f"variant {name!r}: {' '.join(str(exc).split())}") from None
    return variants


def cases(roads: Sequence[str] = DEFAULT_ROADS, speeds: Sequence[float] = DEFAULT_SPEEDS,
          laws: Sequence[str] = tuple(DEFAULT_LAWS), effects: Sequence[Effect] = (Effect(),),
          variants: dict[str, dict[str, Any]] | None = None, every_speed: bool = False) -> list[Case]:
    """The product of roads x speeds x laws x effects x variants. Roads other than ISO 8608 run at
    :data:`REFERENCE_SPEED` only (the first speed when it is not among them) unless ``every_speed``."""
    variants = check_variants(dict(DEFAULT_VARIANTS if variants is None else variants))
    speeds = [check_number(s, "speed", unit="m/s", positive=True, error=EstimationError) for s in speeds]
    for what, items in (("roads", roads), ("speeds", speeds), ("laws", laws), ("effects", effects)):
        if not items:
            raise EstimationError(f"{what}: expected at least one, got none")
    ref = REFERENCE_SPEED if REFERENCE_SPEED in speeds else speeds[0]
    for spec in roads:
        make_road(spec, speed=ref)  # every road checked before anything runs
    for spec in laws:
        parse_law(spec)
    out = []
    for spec in dict.fromkeys(roads):
        random_road = spec.strip().lower().startswith("iso")
        for speed in (speeds if random_road or every_speed else [ref]):
            out += [Case(spec, speed, law, e, v, variants[v])
                    for law in dict.fromkeys(laws) for e in effects for v in variants]
    return out


# ------------------------------------------------------------------------------------------------
# one case


def wire(accel: np.ndarray, lsb: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The readings as the wire carries them: saturated to the DBC range, rounded to its resolution."""
    return np.round(np.clip(accel, lo, hi) / lsb) * lsb


def _wire_limits() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = Contract.load()
    names = ("BODY_ACC_F", "BODY_ACC_R", "WHEEL_ACC_F", "WHEEL_ACC_R")
    ranges = np.array([c.signal_range(n) for n in names])
    return np.array([c.signal_resolution(n) for n in names]), ranges[:, 0], ranges[:, 1]


def case_seed(case: Case, seed: int) -> int:
    """The effect's seed: from the case's description (not Python's salted hash) and the run seed."""
    return (zlib.crc32(case.key.encode()) ^ seed) & 0x7FFFFFFF


def run_case(case: Case, settings: Settings = Settings()) -> dict[str, Any]:
    """One closed loop; its row (see the module docstring)."""
    s = settings.checked()
    dt = s.dt
    params = HALF_CARS[s.vehicle]
    road = make_road(case.road, speed=case.speed, seed=s.seed)
    event = road.name in ("bump", "pothole")
    if event and "start=" not in case.road.replace(" ", ""):
        road = dataclasses.replace(road, start=s.settle)
    delays = wheel_delays(params.wheelbase, road.speed)
    if event:
        t0 = max(0.0, road.start - EVENT_BEFORE)
        t1 = min(s.duration, road.start + road.duration + delays[-1] + EVENT_AFTER)
    else:
        t0, t1 = s.settle, s.duration
    # an event road runs on to the duration: its NIS is judged on the flat road after the event
    n, k0, k1 = int(round((s.duration if event else t1) / dt)), int(round(t0 / dt)), int(round(t1 / dt))
    if k1 - k0 < 1:
        raise EstimationError(f"case {case.key}: its window {t0:g}..{t1:g} s holds no step")
    zr = road.profiles(dt, n, delays)
    sensors = SensorConfig(seed=s.seed + 1)
    plant = PlantCore(params, zr, dt, sensors=sensors)
    heights = HeightSensors(sensors)
    settings = dict(case.settings)
    if settings.get("road_model") == "matched":
        settings["road_model"] = matched_road_model(road)
    est = make_estimator(settings, dt)
    base, gains = parse_law(case.law)
    law = make_law(base, **gains)
    lsb, lo, hi = _wire_limits()
    d = delivery(n, case.effect, case_seed(case, s.seed))
    height_every, height_lsb = _height(case.settings, dt)
    defl_rows = [TRUTH.index("susp_deflection_front"), TRUTH.index("susp_deflection_rear")]
    vel = [TRUTH.index(q) for q in VELOCITIES]
    qrows = [TRUTH.index(q) for q in QUANTITIES]
    estimate, truth = np.zeros((k1 - k0, 4)), np.zeros((k1 - k0, 4))
    nees: list[float] = []
    nq: list[np.ndarray] = []
    nees_updated: list[bool] = []  # whether the sample's step had an update (else predict only)
    inv_cov = None
    readings, forces = np.zeros((n, 4)), np.zeros((n, 2))
    saturated = 0
    sums0 = sums1 = None
    diverged = None
    for k in range(n):
        raw = plant.sense()
        saturated += int(np.count_nonzero((raw < lo) | (raw > hi)))
        readings[k] = wire(raw, lsb, lo, hi)
        if k == k0:
            sums0 = est.channels.sums()
        if k == k1 and event:
            sums1 = est.channels.sums()
        deliver(est, d, k, readings, forces)
        current = d.current(k)
        if height_every and k % height_every == 0:  # the ride height, as SENS_HEIGHT carries it
            est.update_height(np.round(heights.read(plant.truth()[defl_rows]) / height_lsb) * height_lsb)
        corner = est.corner_estimate()
        if k0 <= k < k1:
            t = plant.truth()
            estimate[k - k0, :2], estimate[k - k0, 2:] = corner.body_vel, corner.wheel_vel
            truth[k - k0] = t[vel]
            if (k - k0) % NEES_STRIDE == 0:
                if current and est.steady and inv_cov is not None:
                    now = inv_cov  # the steady posterior's, the same every updated step
                else:  # a predict-only step's covariance is the posterior propagated since the update
                    now = np.linalg.inv(np.asarray(est.quantity_covariance()["covariance"]))
                    inv_cov = now if current and est.steady else inv_cov
                e = est.last_quantities - t[qrows]
                nees.append(float(e @ now @ e))
                nq.append(e * e * np.diag(now))
                nees_updated.append(current)
        u = forces[k] = np.asarray(law(corner), dtype=float)
        est.predict(u)
        try:
            plant.advance(u)
        except PlantDivergedError:  # an unstable loop: the row says so, the table goes on
            diverged = k
            break
    if diverged is not None:  # keep what was measured up to the divergence
        done = min(max(0, diverged + 1 - k0), k1 - k0)
        estimate, truth = estimate[:done], truth[:done]
        if done == 0:
            estimate = truth = np.full((1, 4), np.nan)
    row = _errors(estimate, truth, case.effect)
    row.update(road=case.road, label=road.label, speed=case.speed, law=case.law, effects=case.effect.name,
               variant=case.variant, estimator=case.settings, window_s=[t0, t1], steps=n,
               window_steps=k1 - k0, updates=int(d.use.sum()), updates_in_window=int(d.use[k0:k1].sum()),
               saturated_readings=saturated, diverged_at_s=None if diverged is None else diverged * dt,
               late_applied=est.late_applied, late_rejected=est.late_rejected)
    if event:  # not judged (module docstring): the event window's mean and the flat road's after it, shown
        row["nis"] = _nis(est, sums0, case.effect, sums1)
        after = _nis(est, sums1, case.effect) if sums1 is not None else {}
        for ch, c in row["nis"].items():
            c.update({"pass": None, "after_mean": after.get(ch, {}).get("mean")})
        row["nis_window_s"] = [t0, t1]
    else:
        row["nis"] = _nis(est, sums0, case.effect)
        row["nis_window_s"] = [t0, t1]
    row["nees"] = _nees(nees, nq, nees_updated)
    cov = np.diag(np.asarray(est.quantity_covariance(0)["covariance"]))  # the filter's own error, at the end
    pred = 1e3 * np.sqrt(cov[[QUANTITIES.index(q) for q in VELOCITIES]])
    row.update(body_pred_mm_s=pred[:2].tolist(), wheel_pred_mm_s=pred[2:].tolist(), height_every=height_every)
    row["passed"] = bool(diverged is None and row["error_pass"] and all(c["pass"] is not False for c in row["nis"].values()))
    if s.keep_arrays:
        row["arrays"] = {"estimate": estimate, "truth": truth, "use": d.use[k0:k1].copy()}
    return row


def _height(settings: dict[str, Any], dt: float) -> tuple[int, float]:
    """A variant's ride-height updates (``height`` true): every how many steps (0: none) and the
    signal's resolution."""
    if not settings.get("height"):
        return 0, 0.0
    c = Contract.load()
    return max(1, round(c.cycle_time_s("SENS_HEIGHT") / dt)), c.signal_resolution("SUSP_DEFL_F")


def _errors(estimate: np.ndarray, truth: np.ndarray, effect: Effect) -> dict[str, Any]:
    err = np.sqrt(np.mean((estimate - truth) ** 2, axis=0))
    rms = np.sqrt(np.mean(truth ** 2, axis=0))
    rel = np.divide(err, rms, out=np.full(4, np.inf), where=rms > 0)
    ok = (rel <= effect.error_limit) | (err <= ABS_TOLERANCE)
    return {"body_err_pct": (100 * rel[:2]).tolist(), "wheel_err_pct": (100 * rel[2:]).tolist(),
            "body_err_abs_mm_s": (1e3 * err[:2]).tolist(), "wheel_err_abs_mm_s": (1e3 * err[2:]).tolist(),
            "body_rms_mm_s": (1e3 * rms[:2]).tolist(), "wheel_rms_mm_s": (1e3 * rms[2:]).tolist(),
            "error_limit_pct": 100 * effect.error_limit, "abs_tolerance_mm_s": 1e3 * ABS_TOLERANCE,
            "corner_pass": dict(zip(VELOCITIES, ok.tolist())), "error_pass": bool(ok.all())}


def _nis(est: Estimator, sums0, effect: Effect, sums1=None) -> dict[str, dict[str, Any]]:
    """Per channel: the window's mean NIS (1 dof, from ``sums0`` to ``sums1``, ``None``: the end)
    against ``1 +- tolerance``, and the whole run's verdict of :meth:`Estimator.consistency` (its
    chi-square bounds, mean or median)."""
    n1, s1, _, _ = est.channels.sums() if sums1 is None else sums1
    n0, s0 = (sums0[0], sums0[1]) if sums0 is not None else (np.zeros(len(CHANNELS)), np.zeros(len(CHANNELS)))
    run = est.consistency().get("channels", {})
    tol = effect.nis_tolerance
    out = {}
    for i, ch in enumerate(CHANNELS):
        count = int(n1[i] - n0[i])
        mean = float((s1[i] - s0[i]) / count) if count else float("nan")
        c = run.get(ch, {})
        out[ch] = {"mean": mean, "updates": count, "dof": 1, "tolerance": tol,
                   "pass": bool(count and abs(mean - 1.0) <= tol),
                   "run_verdict": c.get("verdict"), "run_ratio": c.get("ratio"), "run_measure": c.get("measure"),
                   "run_bounds": c.get("bounds"), "run_text": c.get("text")}
    return out


def _nees(values: list[float], per_quantity: list[np.ndarray], updated: list[bool]) -> dict[str, Any]:
    """Mean NEES over its dof, per quantity, and split by steps with and without an update (on a
    predict-only step :meth:`Estimator.quantity_covariance` is the posterior propagated through the
    predictions since the update)."""
    dof = len(QUANTITIES)
    if not values:
        return {"mean": None, "dof": dof, "ratio": None, "samples": 0}
    mean = float(np.mean(values))
    pq = np.mean(per_quantity, axis=0)
    v, up = np.asarray(values), np.asarray(updated, dtype=bool)
    return {"mean": mean, "dof": dof, "ratio": mean / dof, "samples": len(values), "stride": NEES_STRIDE,
            "per_quantity": dict(zip(QUANTITIES, pq.tolist())),
            "mean_updated_steps": float(v[up].mean()) if up.any() else None,
            "mean_predict_only_steps": float(v[~up].mean()) if (~up).any() else None,
            "predict_only_samples": int((~up).sum())}


# ------------------------------------------------------------------------------------------------
# many cases


def run_cases(todo: Sequence[Case], settings: Settings = Settings(), jobs: int | None = None,
              progress: Callable[..., Any] | None = None) -> list[dict[str, Any]]:
    """Every case's row, in the order given; over ``jobs`` processes (``None``: ``os.cpu_count()``,
    1: in this process). ``progress(total=cases)`` may return a bar with ``update(n)``/``close()``."""
    settings = settings.checked()
    jobs = os.cpu_count() or 1 if jobs is None else check_int(jobs, "jobs", low=1, error=EstimationError)
    bar = progress(total=len(todo)) if progress is not None else None
    rows: list[dict[str, Any] | None] = [None] * len(todo)
    try:
        if jobs == 1 or len(todo) == 1:
            for i, case in enumerate(todo):
                rows[i] = run_case(case, settings)
                if bar is not None:
                    bar.update(1)
        else:
            with concurrent.futures.ProcessPoolExecutor(max_workers=min(jobs, len(todo))) as pool:
                futures = {pool.submit(run_case, case, settings): i for i, case in enumerate(todo)}
                for f in concurrent.futures.as_completed(futures):
                    rows[futures[f]] = f.result()
                    if bar is not None:
                        bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return rows  # type: ignore[return-value]


def _mark(ok: bool | None) -> str:
    return "n/j " if ok is None else "PASS" if ok else "MISS"


def _num(x: float | None, digits: int = 1) -> str:
    """A table number: fixed point below 1000, else 3 significant digits (a diverged case)."""
    if x is None or not np.isfinite(x):
        return "-"
    return f"{x:.{digits}f}" if abs(x) < 1000 else f"{x:.2g}"


def table_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line per row: errors in % (front/rear, * above the limit), NIS mean per channel with its
    mark, NEES over its dof, the case's result; then a legend."""
    head = (f"{'road':8s} {'m/s':>4s} {'law':10s} {'effects':19s} {'variant':10s} {'body err %':>13s} "
            f"{'wheel err %':>13s} {'body mm/s':>11s} " + " ".join(f"{'NIS ' + c:>12s}" for c in CHANNELS) + f" {'NEES/8':>8s} result")
    lines = [head]
    for r in rows:
        cells = []
        for kind, qs in (("body", VELOCITIES[:2]), ("wheel", VELOCITIES[2:])):
            f, b = (_num(v) for v in r[f"{kind}_err_pct"])
            cells.append(f"{f + '/' + b + ('*' if not all(r['corner_pass'][q] for q in qs) else ' '):>13s}")
        pred = r.get("body_pred_mm_s")
        cells.append(f"{_num(r['body_err_abs_mm_s'][0]) + '|' + (_num(pred[0]) if pred else '-'):>11s}")
        nis = " ".join(f"{_num(r['nis'][c]['mean'], 2):>7s} {_mark(r['nis'][c]['pass'])}" for c in CHANNELS)
        result = _mark(r["passed"]) + (f" (diverged at {r['diverged_at_s']:g} s)" if r.get("diverged_at_s") is not None else "")
        if "after_mean" in r["nis"][CHANNELS[0]]:
            result += " NIS after the event " + "/".join(_num(r["nis"][c]["after_mean"], 2) for c in CHANNELS)
        lines.append(f"{r['road']:8s} {r['speed']:4g} {r['law']:10s} {r['effects']:19s} {r['variant']:10s} "
                     f"{cells[0]} {cells[1]} {cells[2]} {nis} {_num(r['nees']['ratio'], 2):>8s} {result}")
    lines.append("errors: relative RMS of the corner velocity, % front/rear; * marks a corner above the limit "
                 "(10 %, 15 % with effects) and above 1 mm/s; body mm/s: the front body velocity's RMS error | the filter's own std of it (its covariance at the end); NIS: window mean, 1 dof, PASS within +-10 % "
                 "(+-20 % with effects); NEES/8: mean NEES of the 8 truth quantities over its 8 dof; "
                 "bump, pothole: errors, NIS and NEES over the event window, the NIS not judged (n/j): one "
                 "deterministic event is no sample of a stationary road, so its NIS mean has no chi-square bounds, "
                 "and the flat road after it (its NIS shown after the result) has zero road intensity, which "
                 "any road model with a positive one overstates; such a row passes on its errors")
    return lines


def _where(row: dict[str, Any]) -> str:
    return f"{row['road']}@{row['speed']:g} {row['law']}"


def summary_lines(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Per variant and effect: ``N of M cases pass``, how many miss on error and on NIS, and the
    worst velocity error and the worst channel NIS (farthest from its 1 dof) with their cases."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["variant"], r["effects"]), []).append(r)
    out = []
    for (variant, effect), rs in groups.items():
        passed = sum(r["passed"] for r in rs)
        err = sum(not r["error_pass"] for r in rs)
        nis = sum(not all(c["pass"] is not False for c in r["nis"].values()) for r in rs)
        e_val, e_row = max(((max(r["body_err_pct"] + r["wheel_err_pct"]), r) for r in rs), key=lambda t: t[0])
        n_val, n_ch, n_row = max(((c["mean"], ch, r) for r in rs for ch, c in r["nis"].items()
                                  if np.isfinite(c["mean"]) and c["pass"] is not None),  # judged channels only
                                 key=lambda t: abs(t[0] - 1.0), default=(np.nan, "-", None))
        worst_nis = "-" if n_row is None else f"{_num(n_val, 2)} {n_ch} ({_where(n_row)})"
        out.append(f"variant {variant} ({'no effects' if effect == 'none' else 'effect ' + effect}): {passed} of "
                   f"{len(rs)} cases pass ({err} miss on velocity error, {nis} on NIS); worst error "
                   f"{_num(e_val)} % ({_where(e_row)}), worst NIS {worst_nis}")
    return out


def report(rows: Sequence[dict[str, Any]], settings: Settings) -> dict[str, Any]:
    """The JSON-ready report: the settings, the summary lines and every row (arrays as lists)."""
    def plain(r: dict[str, Any]) -> dict[str, Any]:
        if "arrays" not in r:
            return r
        return {**r, "arrays": {k: np.asarray(v).tolist() for k, v in r["arrays"].items()}}
    s = settings.checked()
    return {"settings": dataclasses.asdict(s), "summary": summary_lines(rows), "rows": [plain(r) for r in rows]}


def dumps(rep: dict[str, Any]) -> str:
    """The report as JSON text (non-finite numbers as null)."""
    return json.dumps(json_safe(rep), indent=1)
