"""Ride comfort and road holding metrics of a run.

* comfort: RMS body vertical acceleration (at the CG and at each corner), its
  ISO 2631-1 Wk-weighted RMS, and the RMS pitch acceleration;
* road holding: RMS tyre deflection ``zu - zr`` per wheel and the RMS dynamic tyre
  load divided by the static load (above about 1/3 the tyre often nearly lifts off);
* rattle space: RMS suspension deflection ``zs - zu`` per corner.

Inputs are sampled time series; ``settle`` seconds at the start are skipped (the
runs start at rest on a road that starts at zero, so the default is no skip).
"""

from __future__ import annotations

from typing import Mapping

import numpy as np

from .weighting import wk_rms


def rms(x: np.ndarray) -> float:
    """Root mean square ``sqrt(mean(x^2))``."""
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def vehicle_metrics(
    outputs: Mapping[str, np.ndarray],
    corners: tuple[str, ...],
    static_loads: np.ndarray,
    dt: float,
    settle: float = 0.0,
) -> dict[str, float]:
    """Metrics from sampled outputs named as :mod:`plant.model` names them.

    A quarter car (one corner) gets plain names (``tire_deflection_rms``); a half
    car gets one per corner (``tire_deflection_rms_front``, ``..._rear``).
    """
    k0 = int(round(settle / dt))
    fs = 1.0 / dt
    cut = {k: np.asarray(v)[k0:] for k, v in outputs.items()}
    m: dict[str, float] = {}
    acc = cut["body_accel"]
    m["body_accel_rms"] = rms(acc)
    m["body_accel_wk_rms"] = wk_rms(acc, fs, settle=0.0)
    if "pitch_accel" in cut:
        m["pitch_accel_rms"] = rms(cut["pitch_accel"])
    single = len(corners) == 1
    for c, load in zip(corners, static_loads):
        sfx = "" if single else f"_{c}"
        if not single:
            m[f"body_accel_rms{sfx}"] = rms(cut[f"body_accel_{c}"])
            m[f"body_accel_wk_rms{sfx}"] = wk_rms(cut[f"body_accel_{c}"], fs, settle=0.0)
        m[f"tire_deflection_rms{sfx}"] = rms(cut[f"tire_deflection_{c}"])
        m[f"dynamic_tire_load_ratio{sfx}"] = rms(cut[f"tire_load_{c}"]) / float(load)
        m[f"susp_travel_rms{sfx}"] = rms(cut[f"susp_deflection_{c}"])
    return m
