"""State estimation from the accelerometers: a filterpy Kalman filter on the nominal model.

State ``x = [s_f, s_r, t_f, t_r, z', theta', zu_f', zu_r', b_bf, b_br, b_wf, b_wr, r_f, r_r]``
(layout :class:`~ecu.nominal.EstState`): the half car's relative deflections and
absolute velocities (observable through the tyre springs, see
``tests/test_estimator.py`` for the rank test), one bias per accelerometer
(random walk), so a 5-50 mg bias is estimated instead of integrating into a
velocity offset, and the road height under each wheel.

The road is the unknown input.  It is modelled as first-order Gauss-Markov
displacement ``r' = -r/tau + w`` with stationary std ``road_std`` (so the road
velocity ``zr' = -r/tau + w`` has no power at DC, like a real, bounded road).
The defaults (10 mm, 25 ms) match the paper's held random road (10 mm held
50 ms); an ISO 8608 road is closer to ``tau ~ 0.5 s`` (its velocity is white
above ``n_min v``).  A white road velocity (random-walk road) was tried first
and overstates the road at the body modes, which costs a factor 3 in body
velocity accuracy.

Discrete model at the control step ``dt`` (exact ZOH, Van Loan for ``Q``)::

    x_{k+1} = F x_k + B u_k + w_k,       Q = E[w w']  (road + model error + bias walk)
    z_k     = H x_k + D u_{k-1} + v_k,    R = E[v v']  (sensor noise + quantisation)

The accelerometers sampled at ``t_k`` see the force held over the previous step,
``u_{k-1}``; the filter removes that known feed-through before its update.

Steady state: the filter starts with the full (time-varying) recursion of
filterpy's ``KalmanFilter``; once its gain is within ``steady_tol`` of the
Riccati (DARE) limit gain it switches to filterpy's ``update_steadystate`` /
``predict_steadystate`` with that gain, which is what keeps the ECU cycle short.

Consistency: each update's normalised innovation squared ``y' S^-1 y`` is kept;
for a consistent filter its mean over ``N`` updates lies inside the chi-square
bounds ``chi2.ppf([a/2, 1-a/2], N m) / N`` (``m`` = 4 measurements).  Per channel
(:data:`CHANNELS`) the filter also keeps ``q_i = y_i^2 / S_ii`` (chi-square, 1 dof, for a
consistent filter): the update writes the four values into a preallocated block, and each
full block is folded into running sums of ``q`` and ``q^2`` (mean NIS and the excess kurtosis
of the normalised innovation ``y_i / sqrt(S_ii)``) and a decimating reservoir (every update
until it is full, then every 2nd, 4th, ... of the whole run: bounded memory, no per-update
allocation) from which the median comes (:class:`ChannelNis`).  Its ``consistency`` turns that into a
verdict per channel; :func:`verdict` words the ratio (see there for the percentage).

Divergence: :meth:`Estimator.finite` says whether the state is still a number
(:class:`~ecu.core.EcuCore` checks it, and the NIS, every cycle); :meth:`Estimator.reset`
restarts the filter from its prior (the initial state and covariance, the full
recursion again until the gain is steady), as at power-up, so a diverged filter can come back.
Non-finite NIS values are left out of :meth:`Estimator.consistency` and counted.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import expm, solve_discrete_are
from scipy.stats import chi2, norm

from hil_suspension.dbc import Contract
from hil_suspension.dbc.datasheet import BODY_NOISE_DENSITY, WHEEL_NOISE_DENSITY
from hil_suspension.dbc.values import check_number

from .laws import CornerEstimate
from .nominal import N_BIAS, N_STATES, N_VEHICLE, Calibration, EstState, nominal_model

G0 = 9.80665


#: the accelerometer channels of the measurement vector, in order
CHANNELS = ("body_f", "body_r", "wheel_f", "wheel_r")
#: the quantities the plant's truth frames carry, as the estimator gives them (:meth:`Estimator.corner_estimate`
#: computes all of them, :attr:`Estimator.last_quantities`; :meth:`Estimator.quantity_covariance`)
QUANTITIES = ("body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear",
              "tire_deflection_front", "tire_deflection_rear", "susp_deflection_front", "susp_deflection_rear")
#: the median of chi-square with 1 dof: the median of ``y_i^2 / S_ii`` for a consistent Gaussian filter
CHI2_1_MEDIAN = float(chi2.ppf(0.5, 1))
#: excess kurtosis of the normalised innovations above which they count as heavy-tailed (a Gaussian
#: has 0, Laplace 3, Student-t with 6 dof 3); the limit grows for short runs (5 standard errors)
KURTOSIS_LIMIT = 1.0
_Q_BLOCK = 1024  # updates per fold of the per-channel NIS block
_RESERVOIR = 8192  # per-channel NIS values kept for the median


#: the road model's defaults: stationary std (m) and correlation time (s) of the road height
ROAD_STD = 0.01
ROAD_TAU = 0.025


@functools.lru_cache(maxsize=8)
def dbc_resolution(dbc: str | None = None) -> tuple[float, float]:
    """The body and wheel acceleration resolution of a DBC (the packaged one for ``None``), m/s^2."""
    contract = Contract.load(dbc)
    return contract.signal_resolution("BODY_ACC_F"), contract.signal_resolution("WHEEL_ACC_F")


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """What the ECU assumes about its accelerometers: the datasheet's noise densities
    (:mod:`hil_suspension.dbc.datasheet`) and the wire's resolution (the DBC's scale factor;
    ``None``: the packaged DBC's), whose quantisation adds ``lsb^2/12``."""

    body_density: float = BODY_NOISE_DENSITY  # noise density, g/sqrt(Hz)
    wheel_density: float = WHEEL_NOISE_DENSITY
    body_lsb: float | None = None  # m/s^2
    wheel_lsb: float | None = None
    bias_std: float = 0.5  # prior std of each bias, m/s^2 (about 50 mg)
    bias_walk: float = 1e-4  # bias random walk, (m/s^2)/sqrt(s)

    def __post_init__(self) -> None:
        for name in ("body_density", "wheel_density", "bias_std", "bias_walk"):
            check_number(getattr(self, name), name, nonnegative=True)
        if self.body_lsb is None or self.wheel_lsb is None:
            body, wheel = dbc_resolution()
            object.__setattr__(self, "body_lsb", body if self.body_lsb is None else self.body_lsb)
            object.__setattr__(self, "wheel_lsb", wheel if self.wheel_lsb is None else self.wheel_lsb)

    def variances(self, dt: float) -> np.ndarray:
        """Per-sample measurement variances ``(nd g)^2 fs/2 + lsb^2/12`` (m/s^2)^2."""
        fs = 1.0 / dt
        body = (self.body_density * G0) ** 2 * fs / 2 + self.body_lsb ** 2 / 12
        wheel = (self.wheel_density * G0) ** 2 * fs / 2 + self.wheel_lsb ** 2 / 12
        return np.array([body, body, wheel, wheel])


def van_loan(A: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``F = e^{A dt}`` and ``Q = int_0^dt e^{A s} Qc e^{A' s} ds`` (Van Loan 1978)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * dt)
    F = E[n:, n:].T
    Q = F @ E[:n, n:]
    return F, 0.5 * (Q + Q.T)


def _propagate(kf: KalmanFilter, P: np.ndarray, steps: int) -> np.ndarray:
    """``P`` through ``steps`` predictions, ``P <- F P F' + Q``."""
    for _ in range(steps):
        P = kf.F @ P @ kf.F.T + kf.Q
    return P


class Estimator:
    """Kalman filter of the half car from four accelerometers (and optional ride height).

    Call :meth:`update` with the accelerations sampled at ``t_k`` (or skip it when
    no valid frame came), read :meth:`corner_estimate`, then :meth:`predict` with
    the force commanded for the step.
    """

    def __init__(
        self,
        cal: Calibration | None = None,
        dt: float | None = None,
        noise: SensorNoise | None = None,
        road_std: float = ROAD_STD,
        road_tau: float = ROAD_TAU,
        accel_model_psd: float = 1e-6,
        steady_tol: float | None = 0.1,
        steady_cycles: int = 100,
    ) -> None:
        self.cal = cal or Calibration()
        if dt is None:  # the packaged DBC's sensor cycle time
            dt = Contract.load().cycle_time_s("SENS_FRONT")
        self.dt = dt = check_number(dt, "estimator dt", unit="s", positive=True)
        check_number(road_std, "road_std", unit="m", positive=True)
        check_number(road_tau, "road_tau", unit="s", positive=True)
        self.noise = noise or SensorNoise()
        m = nominal_model(self.cal)
        n = N_STATES
        A = np.zeros((n, n))
        A[:N_VEHICLE, :N_VEHICLE] = m.A
        # road height under each wheel, first-order Gauss-Markov: r' = -r/tau + w,
        # so zr' = -r/tau + w enters t' = zu' - zr' (G = -1 on t, +1 on r)
        road = slice(N_VEHICLE + N_BIAS, n)
        A[road, road] = -np.eye(2) / road_tau
        A[:N_VEHICLE, road] = -m.G / road_tau
        Gw = np.zeros((n, 2))
        Gw[:N_VEHICLE] = m.G
        Gw[road] = np.eye(2)
        Qc = 2 * road_std ** 2 / road_tau * (Gw @ Gw.T)  # stationary variance road_std^2
        for i in (EstState.HEAVE_VEL, EstState.WHEEL_VEL_F, EstState.WHEEL_VEL_R):
            Qc[i, i] += accel_model_psd
        Qc[EstState.PITCH_RATE, EstState.PITCH_RATE] += accel_model_psd / (self.cal.lf * self.cal.lr)
        for i in range(N_VEHICLE, N_VEHICLE + N_BIAS):
            Qc[i, i] = self.noise.bias_walk ** 2
        F, Q = van_loan(A, Qc, dt)
        # input matrix by ZOH of [A B; 0 0]
        Mb = np.zeros((N_VEHICLE + 2, N_VEHICLE + 2))
        Mb[:N_VEHICLE, :N_VEHICLE] = m.A
        Mb[:N_VEHICLE, N_VEHICLE:] = m.B
        Bd = np.zeros((n, 2))
        Bd[:N_VEHICLE] = expm(Mb * dt)[:N_VEHICLE, N_VEHICLE:]

        H = np.zeros((4, n))
        H[:, :N_VEHICLE] = m.C_acc
        H[:, N_VEHICLE:N_VEHICLE + N_BIAS] = np.eye(N_BIAS)  # measured = true + bias
        kf = KalmanFilter(dim_x=n, dim_z=4, dim_u=2)
        kf.F, kf.B, kf.Q, kf.H = F, Bd, Q, H
        kf.R = np.diag(self.noise.variances(dt))
        P0 = np.zeros(n)
        P0[:N_VEHICLE] = [1e-4, 1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2, 1e-2]
        P0[N_VEHICLE:N_VEHICLE + N_BIAS] = self.noise.bias_std ** 2
        P0[road] = road_std ** 2
        kf.P = np.diag(P0)
        self.kf = kf
        self._x0, self._P0 = kf.x.copy(), kf.P.copy()  # the prior, for reset()
        self.resets = 0
        self.model = m
        self._D = m.D_acc
        self._H_defl = np.hstack([m.C_defl, np.zeros((2, N_STATES - N_VEHICLE))])
        self._R_defl = np.eye(2) * (1e-5 ** 2 / 12 + (50e-6) ** 2)
        self._corner_rows = np.vstack([
            np.hstack([m.C_body_vel, np.zeros((2, N_STATES - N_VEHICLE))]),
            np.hstack([m.C_wheel_vel, np.zeros((2, N_STATES - N_VEHICLE))]),
            np.hstack([m.C_tire, np.zeros((2, N_STATES - N_VEHICLE))]),
            np.hstack([m.C_defl, np.zeros((2, N_STATES - N_VEHICLE))]),
        ])  # rows in the order of QUANTITIES
        self.last_quantities = np.zeros(len(QUANTITIES))
        self._last_tire: np.ndarray | None = None
        self.last_corner = CornerEstimate(np.zeros(2), np.zeros(2), np.zeros(2))
        self._u = np.zeros((2, 1))
        self._z = np.zeros((4, 1))
        self.nis: list[float] = []
        # steady-state switch: the limit gain from the discrete Riccati equation; once
        # the time-varying gain is within ``steady_tol`` (relative) of it for
        # ``steady_cycles`` updates in a row, the filter takes that gain and runs
        # filterpy's update_steadystate / predict_steadystate (no covariance work)
        self.steady_tol = steady_tol
        self.steady_cycles = steady_cycles
        self.steady = False
        self.steady_at: int | None = None
        self._calm = 0
        self._K_ss, self._P_ss, self._SI_ss = self._riccati(F, H, Q, kf.R)
        self.updates = 0
        self._predicted = 0  # predictions since the latest update (quantity_covariance)
        # per-channel NIS q_i = y_i^2 / S_ii (module docstring), with 1 / diag(S) of the steady state
        self._inv_s_ss = None if self._SI_ss is None else 1.0 / np.diag(np.linalg.inv(self._SI_ss))
        self.channels = ChannelNis(CHANNELS)

    @property
    def x(self) -> np.ndarray:
        """Current estimate, shape ``(12,)`` (layout :class:`EstState`)."""
        return self.kf.x[:, 0]

    def finite(self) -> bool:
        """True while every state is a finite number (a magnitude past 1e154 counts as diverged too)."""
        x = self.kf.x[:, 0]
        return math.isfinite(x.dot(x))

    def reset(self) -> None:
        """Restart from the prior: the initial state and covariance, the time-varying gain again.

        What a diverged filter needs to come back; the NIS history and the counts stay.
        """
        kf = self.kf
        kf.x, kf.P = self._x0.copy(), self._P0.copy()
        self.steady, self._calm = False, 0
        self._last_tire = None
        self.last_corner = CornerEstimate(np.zeros(2), np.zeros(2), np.zeros(2))
        self.last_quantities = np.zeros(len(QUANTITIES))
        self.resets += 1

    def update(self, accel: np.ndarray, u_prev: np.ndarray) -> float:
        """Correct with ``accel = [body_f, body_r, wheel_f, wheel_r]`` (m/s^2) sampled
        while ``u_prev`` (N) acted; returns the normalised innovation squared."""
        z = self._z
        z[:, 0] = accel - self._D @ u_prev
        kf = self.kf
        self.updates += 1
        self._predicted = 0
        if self.steady:
            kf.K = self._K_ss
            kf.update_steadystate(z)
        else:
            kf.update(z)
            self._check_steady()
        y = kf.y
        nis = float((y.T @ self.kf.SI @ y)[0, 0])
        self.nis.append(nis)
        self.channels.add(y[:, 0], self._inv_s_ss if self.steady else 1.0 / np.diag(kf.S))
        return nis

    def quantity_covariance(self, predictions: int | None = None) -> dict[str, object]:
        """The filter's covariance of the quantities the plant's truth frames carry (:data:`QUANTITIES`),
        ``C P C'`` with ``P`` the covariance of the current estimate: the posterior right after an
        update (the steady state's once the gain is steady, else the latest update's); after
        predictions without an update (a dropped or rejected frame) that posterior propagated
        through them, ``P <- F P F' + Q``, as the filter's own prior is. ``predictions`` given: as after
        that many predictions since the latest update (0: the corrected estimates a node records)."""
        rows, kf = self._corner_rows, self.kf
        m = self._predicted if predictions is None else predictions
        if self.steady:
            P = _propagate(kf, self._P_ss, m)
        else:
            P = kf.P_post if m == 0 else kf.P if m == self._predicted else _propagate(kf, kf.P_post, m)
        cov = rows @ P @ rows.T
        source = "steady state" if self.steady else "latest update"
        return {"quantities": list(QUANTITIES), "covariance": (0.5 * (cov + cov.T)).tolist(),
                "source": source if m == 0 else f"{source}, then {m} prediction(s) without update"}

    @staticmethod
    def _riccati(F: np.ndarray, H: np.ndarray, Q: np.ndarray, R: np.ndarray):
        """Steady-state gain, posterior covariance and ``S^-1`` (``None`` if the DARE fails)."""
        try:
            P = solve_discrete_are(F.T, H.T, Q, R)  # prior covariance, P = F (P - K S K') F' + Q
        except (np.linalg.LinAlgError, ValueError):
            return None, None, None
        S = H @ P @ H.T + R
        SI = np.linalg.inv(S)
        K = P @ H.T @ SI  # K = P H' S^-1
        return K, (np.eye(P.shape[0]) - K @ H) @ P, SI

    def _check_steady(self) -> None:
        if self.steady_tol is None or self._K_ss is None:
            return
        K = self.kf.K
        change = float(np.max(np.abs(K - self._K_ss)) / np.max(np.abs(self._K_ss)))
        self._calm = self._calm + 1 if change < self.steady_tol else 0
        if self._calm >= self.steady_cycles:
            kf = self.kf
            kf.K, kf.P, kf.SI = self._K_ss.copy(), self._P_ss.copy(), self._SI_ss.copy()
            self.steady, self.steady_at = True, self.updates

    def update_height(self, susp_defl: np.ndarray) -> None:
        """Correct with the ride-height sensors ``[s_f, s_r]`` (m).

        A second measurement model changes the gain every time, so a filter fed
        ride height keeps the full (time-varying) Kalman recursion.
        """
        self.steady_tol = None
        if self.steady:
            self.steady = False
        self.kf.update(np.asarray(susp_defl, dtype=float).reshape(2, 1), R=self._R_defl, H=self._H_defl)

    def predict(self, u: np.ndarray) -> None:
        """Propagate over one step with the commanded forces ``u`` (N)."""
        self._u[:, 0] = u
        self._predicted += 1
        if self.steady:
            self.kf.predict_steadystate(u=self._u)
        else:
            self.kf.predict(u=self._u)

    def corner_estimate(self) -> CornerEstimate:
        """Per-corner velocities for the control law.

        The tyre deflection rate ``zu' - zr'`` needs the road velocity, which no
        sensor sees: it is the finite difference of the estimated tyre deflection
        between two cycles (the only form an ECU can have of the paper's eq. 18).
        """
        v = self._corner_rows @ self.kf.x[:, 0]
        self.last_quantities = v
        tire = v[4:6]
        rate = np.zeros(2) if self._last_tire is None else (tire - self._last_tire) / self.dt
        self._last_tire = tire.copy()
        self.last_corner = CornerEstimate(v[0:2], v[2:4], rate)
        return self.last_corner

    def consistency(self, alpha: float = 0.05) -> dict[str, float]:
        """Mean NIS against its two-sided chi-square bounds (``m`` = 4 per update), and per
        channel (``channels``, :meth:`ChannelNis.consistency`)."""
        nis = np.asarray(self.nis)
        extra: dict[str, int] = {"resets": self.resets} if self.resets else {}
        finite = np.isfinite(nis)
        if not finite.all():
            extra["non_finite_nis"] = int(nis.size - finite.sum())
            nis = nis[finite]
        n, m = len(nis), 4
        if n == 0:
            return {"updates": 0, "steady_state_from_update": self.steady_at, **extra}
        lo, hi = chi2.ppf([alpha / 2, 1 - alpha / 2], n * m) / n
        lo1, hi1 = chi2.ppf([alpha / 2, 1 - alpha / 2], m)
        inside = float(np.mean((nis >= lo1) & (nis <= hi1)))
        mean = float(nis.mean())
        return {
            "updates": n, "dof": m, "nis_mean": mean, "nis_mean_bounds": [float(lo), float(hi)],
            "nis_mean_consistent": bool(lo <= mean <= hi),
            "fraction_inside_single_bounds": inside, "single_bounds": [float(lo1), float(hi1)],
            "expected_fraction": 1 - alpha, "steady_state_from_update": self.steady_at,
            "channels": self.channels.consistency(alpha), **extra,
        }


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
    Non-finite values are left out of both.
    """

    def __init__(self, names: tuple[str, ...] = CHANNELS, block: int = _Q_BLOCK, reservoir: int = _RESERVOIR) -> None:
        m = len(names)
        self.names = names
        self._block = np.zeros((block, m))
        self._pos = 0
        self._base = 0  # values folded so far
        self._sums = np.zeros((3, m))  # finite count, sum q, sum q^2
        self._cap = reservoir
        self._res = np.zeros((reservoir + block, m))
        self._res_n = 0
        self._stride = 1

    def add(self, y: np.ndarray, inv_s: np.ndarray) -> None:
        """One update's innovations ``y`` and ``1 / diag(S)``."""
        q = self._block[self._pos]
        np.multiply(y, y, out=q)
        q *= inv_s
        self._pos += 1
        if self._pos == len(self._block):
            self._fold()

    def _fold(self) -> None:
        n = self._pos
        if n == 0:
            return
        block = self._block[:n]
        finite = np.isfinite(block)
        b = np.where(finite, block, 0.0)
        self._sums += np.vstack([finite.sum(axis=0), b.sum(axis=0), (b * b).sum(axis=0)])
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
        """Per channel: finite values, sum of ``q``, sum of ``q^2``, and the reservoir's finite ``q``."""
        self._fold()
        res = self._res[:self._res_n]
        n, s1, s2 = self._sums
        return n.copy(), s1.copy(), s2.copy(), [res[np.isfinite(res[:, i]), i] for i in range(len(self.names))]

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
