"""The estimator's fused steady cycle on Python floats: what :class:`~ecu.core.EcuCore`'s steady fast path calls.

Once the accelerometers' steady gain is in use (not the periodic one with the ride height) and no
update came yet in this cycle, one cycle of the filter is

* :meth:`SteadyCycle.steady_update` (the accelerations and the force that acted, as floats): the
  fused update of :mod:`ecu.estimator` (one ``np.dot`` into preallocated arrays), the NIS kept as by
  :meth:`~ecu.estimator.Estimator.update`, returned;
* :meth:`SteadyCycle.steady_corner`: the quantities of the corrected state and the tyre deflection
  rates as floats, for the control law;
* :meth:`SteadyCycle.steady_predict` (the force commanded, as floats): the fused prediction.

They make the same arithmetic in the same order as ``update`` + ``corner_estimate`` + ``predict``
(the same ``np.dot`` calls on the same arrays, the tyre deflection rate as the same two float
operations), so the state, the NIS and every figure that follows are the same to the bit; a test
runs both paths side by side. What only a reader needs is made when it is read:
:attr:`~SteadyCycle.last_quantities` and :attr:`~SteadyCycle.last_corner` (numpy arrays, as the full
path makes them) are built from the cycle's floats at the first read. The late-measurement history
(:mod:`ecu.late`) records the cycle's accelerations and forces as tuples of floats, which its
roll-back replays through the same code as arrays.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .laws import CornerEstimate


class SteadyCycle:
    """The fused steady cycle and the lazily built estimates (a mixin of :class:`~ecu.estimator.Estimator`)."""

    _lazy: tuple[list[float], float, float] | None = None
    _inv_seen: np.ndarray | None = None
    _inv_f: list[float]
    _lq: np.ndarray
    _lc: CornerEstimate

    def _views(self) -> None:
        """Views of the fused path's arrays (made once, after ``_buf``, ``_out`` and ``_xnext``)."""
        buf, out, n = self._buf, self._out, len(self._xnext)
        self._b_in, self._b_x, self._b_xu = buf[:20], buf[6:6 + n], buf[6:6 + n + 2]
        self._o_y, self._o_siy, self._o_x = out[0:4], out[4:8], out[8:8 + n]

    # ---------------------------------------------------------------- the lazily built estimates
    def _materialise(self) -> None:
        q, r0, r1 = self._lazy
        self._lazy = None
        v = np.array(q)
        self._lq = v
        self._lc = CornerEstimate(v[0:2], v[2:4], np.array([r0, r1]))

    @property
    def last_quantities(self) -> np.ndarray:
        """The quantities (:data:`~ecu.estimator.QUANTITIES`) of the latest :meth:`corner_estimate`."""
        if self._lazy is not None:
            self._materialise()
        return self._lq

    @last_quantities.setter
    def last_quantities(self, value: np.ndarray) -> None:
        if self._lazy is not None:
            self._materialise()
        self._lq = value

    @property
    def last_corner(self) -> CornerEstimate:
        """The latest :meth:`corner_estimate`, what the control law saw."""
        if self._lazy is not None:
            self._materialise()
        return self._lc

    @last_corner.setter
    def last_corner(self, value: CornerEstimate) -> None:
        if self._lazy is not None:
            self._materialise()
        self._lc = value

    def quantity_list(self) -> list[float]:
        """:attr:`last_quantities` as floats, without making the arrays (a recorder's read; do not change it)."""
        return self._lazy[0] if self._lazy is not None else self._lq.tolist()

    # ---------------------------------------------------------------- the fused steady cycle
    def steady_ready(self) -> bool:
        """Whether :meth:`steady_update` applies: the accelerometers' steady gain, no update yet this cycle."""
        return self._steady and self._sched is None and not self._cyc_acc

    def steady_update(self, a: tuple[float, float, float, float], p0: float, p1: float) -> float:
        """:meth:`~ecu.estimator.Estimator.update` with ``a = (body_f, body_r, wheel_f, wheel_r)`` sampled
        while ``(p0, p1)`` acted, only when :meth:`steady_ready`; returns the NIS."""
        if self.max_lag:
            self._history[-1][1].append(("a", a, (p0, p1)))
        self.updates += 1
        self._predicted = 0
        self._cyc_acc = 1
        buf = self._buf
        buf[0], buf[1], buf[2], buf[3] = a
        buf[4] = p0
        buf[5] = p1
        out = self._out
        np.dot(self._M, self._b_in, out=out)
        self._b_x[:] = self._o_x
        y = self._o_y
        nis = float(y.dot(self._o_siy))
        self._fresh = True
        self.nis.append(nis)
        inv = self._inv_s_cur
        if inv is not self._inv_seen:  # 1 / diag(S) as floats, made again when the gain changes
            self._inv_seen, self._inv_f = inv, inv.tolist()
        i0, i1, i2, i3 = self._inv_f
        self._o_list = o = out.tolist()
        y0, y1, y2, y3 = o[0:4]
        self.channels.add4(y0 * y0 * i0, y1 * y1 * i1, y2 * y2 * i2, y3 * y3 * i3)  # ChannelNis.add
        if self.adapter is not None and self.adapter.due:
            self._adapt()
        return nis

    def steady_corner(self) -> tuple[list[float], float, float]:
        """:meth:`~ecu.estimator.Estimator.corner_estimate` on floats: the quantities and the tyre
        deflection rates (front, rear); :attr:`last_quantities` and :attr:`last_corner` are made from
        them when read."""
        q = self._o_list[22:] if self._fresh else (self._corner_rows @ self.kf.x[:, 0]).tolist()  # _adapt may leave
        last, dt = self._last_tire, self.dt
        if last is None:
            r0 = r1 = 0.0
        else:
            r0, r1 = (q[4] - last[0]) / dt, (q[5] - last[1]) / dt
        self._last_tire = (q[4], q[5])
        self._lazy = (q, r0, r1)
        return self._lazy

    def steady_finite(self) -> bool:
        """:meth:`~ecu.estimator.Estimator.finite` right after :meth:`steady_update` (the same numbers)."""
        x = self._o_x
        return math.isfinite(x.dot(x))

    def steady_predict(self, u0: float, u1: float) -> bool:
        """:meth:`~ecu.estimator.Estimator.predict` with ``(u0, u1)`` on the accelerometers' steady path;
        False (nothing done) when that is not the path in use."""
        if not self._steady or self._sched is not None:
            return False
        self._predicted += 1
        buf = self._buf
        buf[20] = u0
        buf[21] = u1
        np.dot(self._FB, self._b_xu, out=self._xnext)
        self._b_x[:] = self._xnext
        self._fresh = False
        self._cyc_acc = self._cyc_h = 0
        if self.max_lag:  # _open_cycle's record, on the steady path
            history = self._history
            history[-1][2] = (u0, u1)
            history.append([(self._b_x.copy(), None, True, None, self._sphase, self._hphase, self._period,
                             self._pcalm, self._calm, self._predicted), [], None])
        return True

def propagate(kf: Any, P: np.ndarray, steps: int) -> np.ndarray:
    """``P`` through ``steps`` predictions of filterpy's filter ``kf``, ``P <- F P F' + Q``."""
    for _ in range(steps):
        P = kf.F @ P @ kf.F.T + kf.Q
    return P


def float_law(law: Any):
    """The float form of a control law (``f(bv_f, bv_r, wv_f, wv_r, rate_f, rate_r) -> (u_f, u_r)``,
    the same numbers as calling it), or None when it has none: the law's type defines ``float_law``."""
    make = getattr(type(law), "float_law", None)
    return None if make is None else make(law)
