"""State estimation from the accelerometers: a filterpy Kalman filter on the nominal model.

State ``x = [s_f, s_r, t_f, t_r, z', theta', zu_f', zu_r', b_bf, b_br, b_wf, b_wr]``:
the half car's relative deflections and absolute velocities (observable through
the tyre springs, see ``tests/test_estimator.py`` for the rank test) and one
constant bias per accelerometer (random walk), so a 5-50 mg bias is estimated
instead of integrating into a velocity offset.

Discrete model at the control step ``dt`` (exact ZOH, Van Loan for ``Q``)::

    x_{k+1} = F x_k + B u_k + w_k,       Q = E[w w']  (road velocity + model error)
    z_k     = H x_k + D u_{k-1} + v_k,    R = E[v v']  (sensor noise + quantisation)

The accelerometers sampled at ``t_k`` see the force held over the previous step,
``u_{k-1}``; the filter removes that known feed-through before its update.  The
road velocity under each wheel is the unknown input: it is white for an ISO 8608
road (``G_v = 4 pi^2 Gd(n0) n0^2 v``), so it enters ``Q`` as white noise of
two-sided intensity ``road_psd`` (m^2/s).

Consistency: each update's normalised innovation squared ``y' S^-1 y`` is kept;
for a consistent filter its mean over ``N`` updates lies inside the chi-square
bounds ``chi2.ppf([a/2, 1-a/2], N m) / N`` (``m`` = 4 measurements).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter
from scipy.linalg import expm
from scipy.stats import chi2

from .laws import CornerEstimate
from .nominal import N_BIAS, N_VEHICLE, Calibration, EstState, nominal_model

G0 = 9.80665


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """What the ECU assumes about its accelerometers (datasheet values)."""

    body_density: float = 100e-6  # noise density, g/sqrt(Hz)
    wheel_density: float = 300e-6
    body_lsb: float = 0.00125  # DBC resolution, m/s^2 (quantisation noise lsb^2/12)
    wheel_lsb: float = 0.01
    bias_std: float = 0.5  # prior std of each bias, m/s^2 (about 50 mg)
    bias_walk: float = 1e-4  # bias random walk, (m/s^2)/sqrt(s)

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


class Estimator:
    """Kalman filter of the half car from four accelerometers (and optional ride height).

    Call :meth:`update` with the accelerations sampled at ``t_k`` (or skip it when
    no valid frame came), read :meth:`corner_estimate`, then :meth:`predict` with
    the force commanded for the step.
    """

    def __init__(
        self,
        cal: Calibration | None = None,
        dt: float = 1e-3,
        noise: SensorNoise | None = None,
        road_psd: float = 4e-3,
        accel_model_psd: float = 1e-6,
    ) -> None:
        self.cal = cal or Calibration()
        self.dt = dt
        self.noise = noise or SensorNoise()
        m = nominal_model(self.cal)
        n = N_VEHICLE + N_BIAS
        A = np.zeros((n, n))
        A[:N_VEHICLE, :N_VEHICLE] = m.A
        Qc = np.zeros((n, n))
        Qc[:N_VEHICLE, :N_VEHICLE] = road_psd * (m.G @ m.G.T)
        for i in (EstState.HEAVE_VEL, EstState.WHEEL_VEL_F, EstState.WHEEL_VEL_R):
            Qc[i, i] += accel_model_psd
        Qc[EstState.PITCH_RATE, EstState.PITCH_RATE] += accel_model_psd / (self.cal.lf * self.cal.lr)
        for i in range(N_VEHICLE, n):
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
        H[:, N_VEHICLE:] = np.eye(N_BIAS)  # measured = true + bias
        kf = KalmanFilter(dim_x=n, dim_z=4, dim_u=2)
        kf.F, kf.B, kf.Q, kf.H = F, Bd, Q, H
        kf.R = np.diag(self.noise.variances(dt))
        P0 = np.zeros(n)
        P0[:N_VEHICLE] = [1e-4, 1e-4, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2, 1e-2]
        P0[N_VEHICLE:] = self.noise.bias_std ** 2
        kf.P = np.diag(P0)
        self.kf = kf
        self.model = m
        self._D = m.D_acc
        self._H_defl = np.hstack([m.C_defl, np.zeros((2, N_BIAS))])
        self._R_defl = np.eye(2) * (1e-5 ** 2 / 12 + (50e-6) ** 2)
        self._corner_rows = np.vstack([
            np.hstack([m.C_body_vel, np.zeros((2, N_BIAS))]),
            np.hstack([m.C_wheel_vel, np.zeros((2, N_BIAS))]),
            np.hstack([m.C_tire, np.zeros((2, N_BIAS))]),
        ])
        self._last_tire: np.ndarray | None = None
        self.last_corner = CornerEstimate(np.zeros(2), np.zeros(2), np.zeros(2))
        self._u = np.zeros((2, 1))
        self._z = np.zeros((4, 1))
        self.nis: list[float] = []

    @property
    def x(self) -> np.ndarray:
        """Current estimate, shape ``(12,)`` (layout :class:`EstState`)."""
        return self.kf.x[:, 0]

    def update(self, accel: np.ndarray, u_prev: np.ndarray) -> float:
        """Correct with ``accel = [body_f, body_r, wheel_f, wheel_r]`` (m/s^2) sampled
        while ``u_prev`` (N) acted; returns the normalised innovation squared."""
        z = self._z
        z[:, 0] = accel - self._D @ u_prev
        self.kf.update(z)
        y = self.kf.y
        nis = float((y.T @ self.kf.SI @ y)[0, 0])
        self.nis.append(nis)
        return nis

    def update_height(self, susp_defl: np.ndarray) -> None:
        """Correct with the ride-height sensors ``[s_f, s_r]`` (m)."""
        self.kf.update(np.asarray(susp_defl, dtype=float).reshape(2, 1), R=self._R_defl, H=self._H_defl)

    def predict(self, u: np.ndarray) -> None:
        """Propagate over one step with the commanded forces ``u`` (N)."""
        self._u[:, 0] = u
        self.kf.predict(u=self._u)

    def corner_estimate(self) -> CornerEstimate:
        """Per-corner velocities for the control law.

        The tyre deflection rate ``zu' - zr'`` needs the road velocity, which no
        sensor sees: it is the finite difference of the estimated tyre deflection
        between two cycles (the only form an ECU can have of the paper's eq. 18).
        """
        v = self._corner_rows @ self.kf.x[:, 0]
        tire = v[4:6]
        rate = np.zeros(2) if self._last_tire is None else (tire - self._last_tire) / self.dt
        self._last_tire = tire.copy()
        self.last_corner = CornerEstimate(v[0:2], v[2:4], rate)
        return self.last_corner

    def consistency(self, alpha: float = 0.05) -> dict[str, float]:
        """Mean NIS against its two-sided chi-square bounds (``m`` = 4 per update)."""
        nis = np.asarray(self.nis)
        n, m = len(nis), 4
        if n == 0:
            return {"updates": 0}
        lo, hi = chi2.ppf([alpha / 2, 1 - alpha / 2], n * m) / n
        lo1, hi1 = chi2.ppf([alpha / 2, 1 - alpha / 2], m)
        inside = float(np.mean((nis >= lo1) & (nis <= hi1)))
        mean = float(nis.mean())
        return {
            "updates": n, "dof": m, "nis_mean": mean, "nis_mean_bounds": [float(lo), float(hi)],
            "nis_mean_consistent": bool(lo <= mean <= hi),
            "fraction_inside_single_bounds": inside, "single_bounds": [float(lo1), float(hi1)],
            "expected_fraction": 1 - alpha,
        }
