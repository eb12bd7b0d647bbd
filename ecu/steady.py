"""The estimator's fused steady cycle on Python floats: what :class:`~ecu.core.EcuCore`'s steady fast path calls.

Once a steady gain is in use (the accelerometers', or the periodic one with the ride height in a cycle
of its pattern without a height update) and no update came yet in this cycle, one cycle of the filter is

* :meth:`SteadyCycle.steady_update` (the accelerations and the force that acted, as floats): the
  fused update of :mod:`ecu.estimator` (one matrix product into preallocated arrays), the NIS kept as
  by :meth:`~ecu.estimator.Estimator.update`, whether the state is finite, and the corner estimate
  (the quantities of the corrected state and the tyre deflection rates) as floats, for the law;
  :meth:`SteadyCycle.steady_revert` takes that corner estimate back when the cycle goes on through
  the full path;
* :meth:`SteadyCycle.steady_predict` (the force commanded, as floats): the fused prediction, the
  periodic pattern's phase, and the estimator's end of cycle (``_cycle_end``: the height's wait).

An update that makes an event step (:mod:`ecu.fading`) is found before anything changes and left to
:meth:`~ecu.estimator.Estimator.update` (``steady_update`` returns None).

They make the same arithmetic in the same order as ``update`` + ``corner_estimate`` + ``predict``
(the same matrix products on the same arrays, the tyre deflection rate as the same two float
operations, the NIS as the sum numpy's 4-element dot makes, checked once per process), so the
state, the NIS and every figure that follows are the same to the bit; a test runs both paths side by
side. Floats go in and out of the arrays through :mod:`struct` on memoryviews (one C call each way,
instead of a numpy item access per value). What only a reader needs is made when it is read:
:attr:`~SteadyCycle.last_quantities` and :attr:`~SteadyCycle.last_corner` (numpy arrays, as the full
path makes them) are built from the cycle's floats at the first read. The late-measurement history
(:mod:`ecu.late`) records the cycle's accelerations and forces as tuples of floats, which its
roll-back replays through the same code as arrays, and its states in a pool of arrays used in turn.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

from .laws import CornerEstimate


def _float_dot_is_numpy_s() -> bool:
    """Whether ``((0.0 + y0 s0) + y1 s1) + y2 s2) + y3 s3`` on Python floats is, to the bit, what numpy's
    ``y.dot(s)`` gives for 4-element float64 vectors (BLAS ``ddot``: a sequential sum below its vector
    kernel's block, without a fused multiply-add, on the BLAS this project ships with), on seeded vectors
    of many magnitudes in the layout of the fused step's output; checked once per process, and the NIS
    keeps numpy's dot where it is not so."""
    rng = np.random.default_rng(0)
    out = np.zeros(8)
    y, siy = out[0:4], out[4:8]
    for v in rng.normal(size=(512, 8)) * np.exp(rng.uniform(-30, 30, size=(512, 1))):
        out[:] = v
        y0, y1, y2, y3, s0, s1, s2, s3 = v.tolist()
        if (((0.0 + y0 * s0) + y1 * s1) + y2 * s2) + y3 * s3 != float(y.dot(siy)):
            return False
    return True


_FLOAT_NIS: list[bool] = []  # _float_dot_is_numpy_s(), once (the first steady estimator)
_PACK6 = struct.Struct("6d").pack_into  # native float64, as numpy's arrays hold them
_PACK2 = struct.Struct("2d").pack_into


class SteadyCycle:
    """The fused steady cycle and the lazily built estimates (a mixin of :class:`~ecu.estimator.Estimator`)."""

    _lazy: tuple[list[float], float, float] | None = None
    _pool: list[np.ndarray] | None = None
    _inv_seen: np.ndarray | None = None
    _inv_f: list[float]
    _lq: np.ndarray
    _lc: CornerEstimate

    #: what _views and _make_pool make from the arrays: not copied with the estimator, made again
    _DERIVED = ("_b_in", "_b_x", "_b_xu", "_o_y", "_o_siy", "_o_x", "_mv_buf", "_mv_out", "_mv_bx", "_mv_ox", "_mv_xn",
                "_unpack_out", "_pool", "_pool_mv", "_pool_at")

    def __getstate__(self) -> dict[str, Any]:
        """The state without the views of the fused path's arrays (a copy's views are of its own arrays)."""
        state = dict(self.__dict__)
        for name in self._DERIVED:
            state.pop(name, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._views()
        if self._steady:  # as _enter_steady: the filter's x and y are the fused path's arrays
            n = len(self._xnext)
            self._buf[6:6 + n] = self.kf.x[:, 0]
            self.kf.x = self._buf[6:6 + n].reshape(n, 1)
            self.kf.y = self._out[0:4].reshape(4, 1)

    def _make_pool(self) -> list[np.ndarray]:
        """The states :meth:`steady_predict` records in the history, used in turn: a record leaves the
        history (a deque of ``maxlen`` records, one appended per cycle, only ever read) before its array
        is written again; made at the first steady prediction (after the history)."""
        self._pool = pool = [np.zeros(len(self._xnext)) for _ in range(self._history.maxlen + 2)]
        self._pool_mv = [memoryview(x) for x in pool]
        self._pool_at = 0
        return pool

    def _views(self) -> None:
        """Views of the fused path's arrays (made once, after ``_buf``, ``_out`` and ``_xnext``): numpy
        views for the products, memoryviews and struct formats for the floats going in and out
        (``buf = [accel(4), u_prev(2), x(n), u(2)]``, ``out = [y(4), S^-1 y(4), x+(n), quantities]``)."""
        buf, out, n = self._buf, self._out, len(self._xnext)
        self._b_in, self._b_x, self._b_xu = buf[:6 + n], buf[6:6 + n], buf[6:6 + n + 2]
        self._o_y, self._o_siy, self._o_x = out[0:4], out[4:8], out[8:8 + n]
        self._mv_buf, self._mv_out = memoryview(buf), memoryview(out)
        self._mv_bx, self._mv_ox = self._mv_buf[6:6 + n], self._mv_out[8:8 + n]
        self._mv_xn = memoryview(self._xnext)
        self._u_at = 8 * (6 + n)  # byte offset of u in buf
        self._unpack_out = struct.Struct(f"{len(out)}d").unpack_from  # out as floats
        self._n = n
        if not _FLOAT_NIS:
            _FLOAT_NIS.append(_float_dot_is_numpy_s())
        self._float_nis = _FLOAT_NIS[0]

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
        """Whether :meth:`steady_update` applies: a steady state (the accelerometers', or the periodic one
        in a cycle without a height update due, phase > 0), no update yet this cycle."""
        return self._steady and not self._cyc_acc and (self._sched is None or self._sphase != 0)

    def steady_update(self, a: tuple[float, float, float, float], p0: float,
                      p1: float) -> tuple[float, bool, list[float], float, float] | None:
        """:meth:`~ecu.estimator.Estimator.update` with ``a = (body_f, body_r, wheel_f, wheel_r)`` sampled
        while ``(p0, p1)`` acted, only when :meth:`steady_ready`, then
        :meth:`~ecu.estimator.Estimator.corner_estimate` on floats; returns the NIS,
        :meth:`~ecu.estimator.Estimator.finite` of the corrected state, its quantities and the tyre
        deflection rates (front, rear): the same numbers. :attr:`last_quantities` and :attr:`last_corner`
        are made from them when read; :meth:`steady_revert` takes the corner estimate back, for a
        cycle that goes on through the full path instead. None, with nothing changed, when the update
        makes an event step (:mod:`ecu.fading`: a wheel channel's ``q`` above ``fade``): the caller
        makes the cycle through :meth:`~ecu.estimator.Estimator.update`, which does."""
        a0, a1, a2, a3 = a
        _PACK6(self._mv_buf, 0, a0, a1, a2, a3, p0, p1)  # buf[0:6] = a, p
        self._Mcur.dot(self._b_in, self._out)  # out = M buf[:6 + n] (np.dot without its dispatcher); buf's x kept
        t = self._unpack_out(self._mv_out)
        y0, y1, y2, y3, s0, s1, s2, s3 = t[:8]
        inv = self._inv_s_cur
        if inv is not self._inv_seen:  # 1 / diag(S) as floats, made again when the gain (or phase) changes
            self._inv_seen, self._inv_f = inv, inv.tolist()
        i0, i1, i2, i3 = self._inv_f
        q2, q3 = y2 * y2 * i2, y3 * y3 * i3  # the wheel channels' q, as ChannelNis.add and _fade make them
        fade = self.fade
        if fade is not None and max(q2, q3) > fade:
            return None  # _fade redoes this update: the full path's (buf[0:6] and out are scratch there)
        if self.max_lag:
            self._history[-1][1].append(("a", a, (p0, p1)))
        self.updates += 1
        self._predicted = 0
        self._cyc_acc = 1
        self._mv_bx[:] = self._mv_ox  # buf's x = x+
        n = self._n
        if self._float_nis:  # y.dot(S^-1 y): the same sum (_float_dot_is_numpy_s)
            nis = (((0.0 + y0 * s0) + y1 * s1) + y2 * s2) + y3 * s3
        else:
            nis = float(self._o_y.dot(self._o_siy))
        self._fresh = True
        self.nis.append(nis)
        self.channels.add4(y0 * y0 * i0, y1 * y1 * i1, q2, q3)  # ChannelNis.add
        # Estimator.finite, x.x finite: for sure when |x| < 1e154 (x.x < 1e308 whatever the order of the
        # sum), else numpy's own sum decides (|x| from 1.34e154 on overflows it)
        finite = math.hypot(*t[8:8 + n]) < 1e154 or math.isfinite(self._o_x.dot(self._o_x))
        if self.adapter is not None and self.adapter.due:
            self._adapt()
        # corner_estimate
        q = list(t[8 + n:]) if self._fresh else (self._corner_rows @ self.kf.x[:, 0]).tolist()  # _adapt may leave
        last = self._last_tire
        if last is None:
            r0 = r1 = 0.0
        else:
            dt = self.dt
            r0, r1 = (q[4] - last[0]) / dt, (q[5] - last[1]) / dt
        self._revert = (last, self._lazy)
        self._last_tire = (q[4], q[5])
        self._lazy = (q, r0, r1)
        return nis, finite, q, r0, r1

    def steady_revert(self) -> None:
        """Take back :meth:`steady_update`'s corner estimate (the full path makes its own)."""
        self._last_tire, self._lazy = self._revert

    def steady_predict(self, u0: float, u1: float) -> bool:
        """:meth:`~ecu.estimator.Estimator.predict` with ``(u0, u1)`` after :meth:`steady_update` (one
        accelerometer update, no height: the periodic steady state's phase advances as there); False
        (nothing done) when that is not the pattern of the cycle."""
        if not self._steady:
            return False
        sched = self._sched
        if sched is not None:
            j = self._sphase
            if self._cyc_acc != 1 or self._cyc_h != (j == 0):
                return False
        self._predicted += 1
        _PACK2(self._mv_buf, self._u_at, u0, u1)  # buf's u
        self._fresh = False
        self._cyc_acc = self._cyc_h = 0
        if sched is not None:
            self._hphase = j
            self._set_phase(j + 1 if j + 1 < sched.period else 0)
        if self.max_lag:  # _open_cycle's record, on the steady path: x at the start of the next cycle
            pool = self._pool
            if pool is None:
                pool = self._make_pool()
            k = self._pool_at = (self._pool_at + 1) % len(pool)
            x = pool[k]  # the record's x, no copy (_make_pool: it outlives the record)
            self._FB.dot(self._b_xu, x)
            self._mv_bx[:] = self._pool_mv[k]
            history = self._history
            history[-1][2] = (u0, u1)
            history.append([(x, None, True, sched, self._sphase, self._hphase, self._period,
                             self._pcalm, self._calm, self._predicted), [], None])
        else:
            self._FB.dot(self._b_xu, self._xnext)
            self._mv_bx[:] = self._mv_xn
        self._cycle_end()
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
