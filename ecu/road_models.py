"""Road-process models of the estimator: one first-order state per wheel, and their intensities in
closed form for the roads the plant makes.

The estimator's road is an unknown input it models as a shaped white noise. With one state ``r``
per wheel there are two first-order forms (:class:`RoadModel`):

* ``displacement``: the road *height* is first-order Gauss-Markov, ``r' = -r/tau + w``, ``zr = r``.
  Its height PSD is flat below ``1/(2 pi tau)`` and falls as ``f^-2`` above: a road with a
  low-frequency cut-off and a white velocity (``tau -> inf``: a random-walk height).
* ``velocity``: the road *velocity* is first-order Gauss-Markov, ``r' = -r/tau + w``, ``zr' = r``
  (the "integrated first-order velocity" model): its height PSD falls as ``f^-2`` down to DC and as
  ``f^-4`` above ``1/(2 pi tau)``: a road with a high-frequency cut-off.

Both have ``E[r^2] = std^2`` and white-noise intensity ``qc = 2 std^2 / tau``; the velocity
entering the tyre deflection ``t' = zu' - zr'`` is ``-r/tau + w`` (displacement) or ``r``
(velocity).

Which road needs which (derivations in :func:`iso_displacement`, :func:`iso_velocity`,
:func:`paper_displacement`):

* ISO 8608 at speed ``v``: ``G(f) = Gd(n0) n0^2 v / f^2`` for ``n_min v <= f <= n_max v``, so its
  velocity is white with one-sided PSD ``(2 pi n0)^2 Gd(n0) v`` inside the band. The body modes
  (~1 Hz) sit above ``n_min v`` (0.11-0.33 Hz at 10-30 m/s); the wheel channels' one-step
  innovation is set by the road *above* the wheel hop, where the band ends at ``n_max v`` (28-85 Hz).
* The paper's held road (std ``sigma``, held ``T_h``): ``G(f) = 2 sigma^2 T_h sinc^2(f T_h)``,
  flat at the body modes; its velocity is a train of steps whose mean one-sided PSD is
  ``4 sigma^2 / T_h``.

Discretisation: :func:`road_blocks` gives the continuous blocks the estimator assembles; the exact
ZOH ``F`` and Van Loan ``Q`` follow (:func:`ecu.sensor_model.van_loan`); :func:`scalar_q` is the
closed form of one road state's ``(F, Q)``, a check of the discretisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil_suspension.dbc.values import ConfigError, check_number

__all__ = ["DEFAULT_ROAD_MODEL", "VELOCITY_START", "KINDS", "ROAD_STD", "ROAD_TAU", "RoadModel", "iso_displacement", "iso_velocity",
           "paper_displacement", "road_blocks", "scalar_q", "select_road_model"]

#: the two first-order forms (module docstring)
KINDS = ("displacement", "velocity")
#: ISO 8608's reference spatial frequency (cycles/m) and its default band (the plant's IsoRoad)
ISO_N0 = 0.1
ISO_N_MIN = 0.011
ISO_N_MAX = 2.83
#: ISO 8608 class C's reference displacement PSD Gd(n0), m^3 (the geometric mean of the class)
ISO_C_GD = 256e-6
#: the displacement model given only by ``road_std`` (m) and ``road_tau`` (s) (issue 14's "today":
#: the paper road's body band, twice its velocity intensity)
ROAD_STD = 0.01
ROAD_TAU = 0.025


@dataclass(frozen=True, slots=True)
class RoadModel:
    """One road state per wheel: ``kind`` (:data:`KINDS`), its stationary ``std`` (m for a
    displacement, m/s for a velocity) and its correlation time ``tau`` (s)."""

    std: float
    tau: float
    kind: str = "displacement"

    def __post_init__(self) -> None:
        check_number(self.std, "road std", positive=True)
        check_number(self.tau, "road tau", unit="s", positive=True)
        if self.kind not in KINDS:
            raise ConfigError(f"road model kind must be one of {list(KINDS)}, got {self.kind!r}")

    @classmethod
    def of(cls, value: "RoadModel | dict | None", std: float, tau: float) -> "RoadModel":
        """``value`` as a model: a :class:`RoadModel`, its fields as a dict, or ``None`` (the
        displacement model of ``std`` and ``tau``); anything else is one :class:`ConfigError`."""
        if value is None:
            return cls(std, tau)
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            try:
                return cls(**value)
            except TypeError:
                raise ConfigError(f"road_model: its fields are {list(cls.__dataclass_fields__)}, "
                                  f"got {sorted(value)}") from None
        raise ConfigError(f"road_model: expected a RoadModel or an object of its fields "
                          f"{list(cls.__dataclass_fields__)}, got {value!r}")

    @property
    def qc(self) -> float:
        """White-noise intensity ``2 std^2 / tau`` (stationary variance ``std^2``)."""
        return 2.0 * self.std ** 2 / self.tau

    def height_psd(self, f: np.ndarray) -> np.ndarray:
        """One-sided road-height PSD (m^2/Hz) of the model at ``f`` (Hz)."""
        w2 = (2 * np.pi * np.asarray(f, dtype=float)) ** 2
        a2 = 1.0 / self.tau ** 2
        if self.kind == "displacement":
            return 2 * self.qc / (a2 + w2)
        with np.errstate(divide="ignore"):
            return 2 * self.qc / ((a2 + w2) * w2)


def road_blocks(model: RoadModel, G: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The continuous blocks of the road: ``A_rr`` (2x2), ``A_vr`` (vehicle rows x 2, how the road
    state enters the vehicle), ``Gw_v`` (vehicle rows x 2) and ``Gw_r`` (2x2, how the white noise
    enters the vehicle and the road state), for the vehicle's road input matrix ``G`` (the road
    velocity's column per wheel). The road part of ``Qc`` is ``qc Gw Gw'``."""
    a = 1.0 / model.tau
    if model.kind == "displacement":  # zr' = -r/tau + w
        return -a * np.eye(2), -a * G, G.copy(), np.eye(2)
    return -a * np.eye(2), G.copy(), np.zeros_like(G), np.eye(2)  # zr' = r


def scalar_q(model: RoadModel, dt: float) -> tuple[float, float]:
    """One road state's exact discretisation ``(phi, q)``: ``phi = exp(-dt/tau)``,
    ``q = std^2 (1 - phi^2)``."""
    phi = math.exp(-dt / model.tau)
    return phi, model.std ** 2 * (1.0 - phi * phi)


def iso_displacement(gd_n0: float, speed: float, n_min: float = ISO_N_MIN, n_max: float = ISO_N_MAX,
                     n0: float = ISO_N0) -> RoadModel:
    """The displacement model of an ISO 8608 road: the white velocity's intensity and the height's
    variance matched.

    The ISO road's velocity PSD inside its band is ``(2 pi n0)^2 Gd v`` (one-sided); the model's,
    above ``1/(2 pi tau)``, is ``2 qc``: ``qc = 2 pi^2 n0^2 Gd v``. Its variance
    ``sigma^2 = Gd n0^2 (1/n_min - 1/n_max)`` sets ``tau = 2 sigma^2 / qc``, i.e.
    ``tau ~ 1 / (pi^2 n_min v)`` (0.46 s at 20 m/s): ``sigma`` does not depend on the speed
    (3.8, 7.6, 15.2, 30.5 mm for A-D), ``tau`` goes as ``1/v``.
    """
    qc = 2 * math.pi ** 2 * n0 ** 2 * gd_n0 * speed
    var = gd_n0 * n0 ** 2 * (1.0 / n_min - 1.0 / n_max)
    return RoadModel(math.sqrt(var), 2 * var / qc, "displacement")


def iso_velocity(gd_n0: float, speed: float, n_max: float = ISO_N_MAX, n0: float = ISO_N0) -> RoadModel:
    """The velocity model of an ISO 8608 road: the velocity's low-frequency PSD and its cut-off.

    ``tau = 1 / (2 pi n_max v)`` (the band's upper edge, 2.8 ms at 20 m/s); below it the model's
    velocity PSD ``4 std^2 tau`` equals ``(2 pi n0)^2 Gd v``: ``std^2 = pi^2 n0^2 Gd v / tau``.
    """
    tau = 1.0 / (2 * math.pi * n_max * speed)
    return RoadModel(math.sqrt(math.pi ** 2 * n0 ** 2 * gd_n0 * speed / tau), tau, "velocity")


def paper_displacement(std: float = 0.01, hold: float = 0.05) -> RoadModel:
    """The displacement model of the paper's held road (``std``, held ``hold`` s).

    The held road's PSD ``2 std^2 T_h sinc^2(f T_h)`` is ``2 std^2 T_h`` at the body modes; its
    velocity (steps) has the mean PSD ``4 std^2 / T_h``, which sets the wheel channels' NIS. The
    model's are ``2 qc tau^2`` and ``2 qc``: ``qc = 2 std^2 / T_h``, ``tau = T_h / sqrt(2)``,
    model std ``std / 2^(1/4)`` (8.4 mm and 35 ms for the paper's 10 mm, 50 ms; the defaults
    10 mm, 25 ms match the body band but double the velocity, the NIS 0.6 of issue 14).
    """
    tau = hold / math.sqrt(2.0)
    return RoadModel(std * 2 ** -0.25, tau, "displacement")


#: issue 14's "after" road: the velocity model of ISO 8608 class C at 20 m/s (0.424 m/s, 2.81 ms) as
#: the adaptation's start (:mod:`ecu.adaptive`; the ECU is told neither the road class nor the speed).
#: The ECU's default (:class:`~ecu.config.EcuConfig`); it needs the ride height (without it the absolute
#: velocity drifts, 430-780 % error), so the estimator falls back to :data:`DEFAULT_ROAD_MODEL` when none
#: comes (:mod:`ecu.model_switch`)
VELOCITY_START = iso_velocity(ISO_C_GD, 20.0)
#: the Estimator class's default road (and the fall-back's): the displacement model of :data:`ROAD_STD`, :data:`ROAD_TAU`
DEFAULT_ROAD_MODEL = RoadModel(ROAD_STD, ROAD_TAU, "displacement")


def select_road_model(value: "RoadModel | dict | None", std: float | None = None,
                      tau: float | None = None) -> RoadModel:
    """The estimator's road model: ``value`` (:meth:`RoadModel.of`); else, when ``std`` or ``tau``
    is given, the displacement model of them (the other from :data:`ROAD_STD`, :data:`ROAD_TAU`);
    else :data:`DEFAULT_ROAD_MODEL`. Both forms at once are one :class:`ConfigError`."""
    if value is not None:
        if std is not None or tau is not None:
            raise ConfigError("road_model and road_std/road_tau: give one of them")
        return RoadModel.of(value, 0.0, 0.0)
    if std is None and tau is None:
        return DEFAULT_ROAD_MODEL
    if std is not None:
        check_number(std, "road_std", unit="m", positive=True)
    if tau is not None:
        check_number(tau, "road_tau", unit="s", positive=True)
    return RoadModel(ROAD_STD if std is None else std, ROAD_TAU if tau is None else tau, "displacement")
