"""Ride comfort and road holding metrics of a run.

* comfort: RMS body vertical acceleration (at the CG and at each corner), its
  ISO 2631-1 Wk-weighted RMS, and the RMS pitch acceleration;
* road holding: RMS tyre deflection ``zu - zr`` per wheel and the RMS dynamic tyre
  load divided by the static load (above about 1/3 the tyre often nearly lifts off);
* rattle space: RMS suspension deflection ``zs - zu`` per corner.

Inputs are sampled time series; ``settle`` seconds at the start are left out: the RMS is
over the samples ``k >= round(settle / dt)``. The ISO 2631 Wk filter runs over the whole
signal (from rest, as the run starts) and only its RMS window starts there, so a metric
with a settle time is the same window of the same filtered signal, never a filter restarted
at ``settle`` (its 0.4 Hz high-pass would ring again). The plant node (over CAN) and the
offline twin (:func:`hil_suspension.sim.offline.run_offline`) both call
:func:`vehicle_metrics` on samples indexed alike (``t_k = k dt``, the force of step ``k``),
so with the same ``settle`` they use the same steps.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from hil_suspension.dbc.values import ConfigError, check_number

from .weighting import wk_filter


def rms(x: np.ndarray) -> float:
    """Root mean square ``sqrt(mean(x^2))``."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def first_sample(settle: float, dt: float) -> int:
    """The first sample of the metrics' window: ``round(settle / dt)``."""
    return int(round(settle / dt))


def metrics_settle(settle: float, steps: int, dt: float) -> float:
    """The settle time the metrics of a run of ``steps`` samples use: ``settle``, or 0 (the whole
    run) when the run is not longer than it (a short or stopped run still has metrics; the report
    says they include the start-up)."""
    return float(settle) if first_sample(settle, dt) < steps else 0.0


def vehicle_metrics(
    outputs: Mapping[str, np.ndarray],
    corners: tuple[str, ...],
    static_loads: np.ndarray,
    dt: float,
    settle: float = 0.0,
) -> dict[str, float]:
    """Metrics from sampled outputs named as :mod:`plant.model` names them.

    A quarter car (one corner) gets plain names (``tire_deflection_rms``); a half
    car gets one per corner (``tire_deflection_rms_front``, ``..._rear``). Every metric is
    over the samples ``k >= round(settle / dt)``; the Wk ones filter the whole signal first.
    A ``settle`` that leaves no sample is a :class:`ConfigError`.
    """
    check_number(settle, "settle", unit="s", nonnegative=True)
    k0 = first_sample(settle, dt)
    n = len(np.asarray(outputs["body_accel"]))
    if k0 >= n:
        raise ConfigError(f"settle must be shorter than the run ({n * dt:g} s) for its metrics to have a "
                          f"sample, got {settle:g} s")
    fs = 1.0 / dt
    cut = {k: np.asarray(v)[k0:] for k, v in outputs.items()}

    def wk(name: str) -> float:  # the whole signal filtered, its RMS from k0 (see the module's text)
        return rms(wk_filter(np.asarray(outputs[name], dtype=float), fs)[k0:])

    m: dict[str, float] = {}
    m["body_accel_rms"] = rms(cut["body_accel"])
    m["body_accel_wk_rms"] = wk("body_accel")
    if "pitch_accel" in cut:
        m["pitch_accel_rms"] = rms(cut["pitch_accel"])
    single = len(corners) == 1
    for c, load in zip(corners, static_loads):
        sfx = "" if single else f"_{c}"
        if not single:
            m[f"body_accel_rms{sfx}"] = rms(cut[f"body_accel_{c}"])
            m[f"body_accel_wk_rms{sfx}"] = wk(f"body_accel_{c}")
        m[f"tire_deflection_rms{sfx}"] = rms(cut[f"tire_deflection_{c}"])
        m[f"dynamic_tire_load_ratio{sfx}"] = rms(cut[f"tire_load_{c}"]) / float(load)
        m[f"susp_travel_rms{sfx}"] = rms(cut[f"susp_deflection_{c}"])
    return m
