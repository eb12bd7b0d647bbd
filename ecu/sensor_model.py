"""What the estimator assumes about its accelerometers, and the discretisation of its process noise.

:class:`SensorNoise`: the datasheet's noise figures and the wire's resolution as per-sample
variances (the filter's ``R``: :meth:`SensorNoise.variances` for the accelerometers,
:meth:`SensorNoise.height_variances` for the ride height); :func:`van_loan`: the exact discrete ``F`` and ``Q`` of a continuous
model (Van Loan 1978). Re-exported by :mod:`ecu.estimator`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from hil_suspension.dbc import Contract
from hil_suspension.dbc.datasheet import BODY_NOISE_DENSITY, HEIGHT_NOISE_STD, WHEEL_NOISE_DENSITY
from hil_suspension.dbc.values import check_number

G0 = 9.80665


@functools.lru_cache(maxsize=8)
def dbc_resolution(dbc: str | None = None) -> tuple[float, float, float]:
    """The body and wheel acceleration resolution (m/s^2) and the ride height's (m) of a DBC (the
    packaged one for ``None``)."""
    contract = Contract.load(dbc)
    return (contract.signal_resolution("BODY_ACC_F"), contract.signal_resolution("WHEEL_ACC_F"),
            contract.signal_resolution("SUSP_DEFL_F"))


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """What the ECU assumes about its sensors: the datasheet's noise figures
    (:mod:`hil_suspension.dbc.datasheet`: the accelerometers' densities, the ride height's RMS per
    sample) and the wire's resolution (the DBC's scale factor; ``None``: the packaged DBC's), whose
    quantisation adds ``lsb^2/12``."""

    body_density: float = BODY_NOISE_DENSITY  # noise density, g/sqrt(Hz)
    wheel_density: float = WHEEL_NOISE_DENSITY
    body_lsb: float | None = None  # m/s^2
    wheel_lsb: float | None = None
    bias_std: float = 0.5  # prior std of each bias, m/s^2 (about 50 mg)
    bias_walk: float = 1e-4  # bias random walk, (m/s^2)/sqrt(s)
    height_std: float = HEIGHT_NOISE_STD  # ride-height noise, m RMS per sample
    height_lsb: float | None = None  # m

    def __post_init__(self) -> None:
        for name in ("body_density", "wheel_density", "bias_std", "bias_walk", "height_std"):
            check_number(getattr(self, name), name, nonnegative=True)
        resolution = dbc_resolution()
        for name, lsb in zip(("body_lsb", "wheel_lsb", "height_lsb"), resolution):
            if getattr(self, name) is None:
                object.__setattr__(self, name, lsb)

    def variances(self, dt: float) -> np.ndarray:
        """Per-sample measurement variances ``(nd g)^2 fs/2 + lsb^2/12`` (m/s^2)^2."""
        fs = 1.0 / dt
        body = (self.body_density * G0) ** 2 * fs / 2 + self.body_lsb ** 2 / 12
        wheel = (self.wheel_density * G0) ** 2 * fs / 2 + self.wheel_lsb ** 2 / 12
        return np.array([body, body, wheel, wheel])

    def height_variances(self) -> np.ndarray:
        """Per-sample ride-height variances ``std^2 + lsb^2/12`` (m^2), front and rear."""
        var = self.height_std ** 2 + self.height_lsb ** 2 / 12
        return np.array([var, var])


def van_loan(A: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``F = e^{A dt}`` and ``Q = int_0^dt e^{A s} Qc e^{A' s} ds`` (Van Loan 1978)."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * dt)
    F = E[n:, n:].T
    Q = F @ E[:n, n:]
    return F, 0.5 * (Q + Q.T)
