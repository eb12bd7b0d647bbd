"""The ECU's logic, free of any bus or clock: one frame ingress, one control cycle.

``on_frame(msg)`` decodes and checks every frame that reaches the ECU (E2E
Profile 2, length, range) and accounts for each one by reason.  ``cycle()`` runs
one control period::

    complete, fresh sensor set?  -> Kalman update (else predict only); a late one at its own step
    supervision                  -> ACTIVE, or PASSIVE_FALLBACK (zero force)
    control law on the estimate  -> force demand
    Kalman predict with it       -> the command frame to send

Supervision, per cycle (the fault flags are what holds in this cycle):

* no fresh valid set for ``timeout_cycles`` cycles in a row -> ``SENSOR_TIMEOUT``
  and passive fallback (zero force); the E2E, length and range rejections of the
  cycle raise their own flags at once;
* plausibility (off unless configured): an accelerometer repeating the same raw
  value ``stuck_count`` times in a row (per sensor; noise makes that improbable,
  see :func:`stuck_counts`) ->
  ``STUCK_SENSOR``, the set is not used; the Kalman innovation's NIS above
  ``nis_limit`` for ``nis_cycles`` cycles in a row (a noise burst, a sudden bias
  step) -> ``IMPLAUSIBLE``; either enters the passive fallback at once.  A slow
  bias drift stays below the NIS limit: the estimator's bias states absorb it.
* a state estimate or NIS that is not a finite number (from any cause: a NaN in the
  filter, a singular innovation covariance) -> ``ESTIMATOR_DIVERGENCE`` and the passive
  fallback at once; a NaN NIS is also above ``nis_limit`` (it counts towards
  ``IMPLAUSIBLE``).  The estimator restarts from its prior
  (:meth:`~ecu.estimator.Estimator.reset`, as at power-up), so it can come back; the
  flag holds while the ECU is in that fallback (the filter is restarting), so the status
  frame shows the reason beside the mode;
* ``recover_cycles`` good cycles in a row (fresh, plausible, finite) -> active again
  (for a restarted filter as for the first activation, which also waits for one good set
  only).

A control law whose demand is not finite (a firmware step fault) gets zero force for that
cycle and ``ESTIMATOR_DIVERGENCE`` in that cycle only, without a fallback (the law is
called again the next cycle).

Late sets (secured contract): each sensor frame carries the step it was sampled at
(``SENS_*_STAMP``, 16 bits, wrapping). A set's age is the ECU's own step (its cycle count; in
lock-step the plant step it answers) minus the stamp unwrapped against it; its lateness is that age
minus the smallest age seen (the timely transport: 0 in lock-step once a timely set has arrived; in
real time it absorbs the offset between the two nodes' step counts). A timely set goes to
:meth:`~ecu.estimator.Estimator.update`, a set ``1 <= L <= max_lag`` steps late to
:meth:`~ecu.estimator.Estimator.update_late` with the force that acted when it was sampled (a ring
of the latest cycles' forces), which places it at its own step; a later one is not used and is not
fresh (it counts towards ``SENSOR_TIMEOUT``, like a missing set), and a sample already applied is
never applied again. A set stamped further in the future than ``max_lag`` (garbage, or another
node's clock) is refused without moving the reference; after :data:`~ecu.set_timing.RESYNC_SETS` refused sets in a row
(a restarted plant) the next set sets the reference again (counted ``resync``). On the plain
contract (no stamp) a late set is used as a fresh one: a constant delay is invisible there. Counts in :meth:`EcuCore.report` ``late_sets``.

A periodic loop that overruns its deadline or skips periods (real time; the node tells the core
through :meth:`EcuCore.note_overrun`) raises ``OVERRUN`` in the next cycle, without a fallback.

Each rising flag is counted in :attr:`EcuCore.detected`.  Tests drive all of it
through :meth:`on_frame` and :meth:`cycle` without a bus.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from hil_suspension.dbc import (
    Axle,
    Codec,
    CommandFrame,
    E2EReceiver,
    E2EStatus,
    EcuMode,
    FaultFlag,
    FrameError,
    HeightFrame,
    SensorFrame,
    StatusFrame,
)

from hil_suspension.dbc.bindings import stamp_modulo
from hil_suspension.dbc.compiled import Fragment, frozen_constructor, splice

from .estimator import Estimator, SensorNoise
from .laws import CycleEstimate, Law
from .nominal import N_BIAS, N_VEHICLE
from .set_timing import SetTiming
from .steady import float_law

#: E2E statuses that reject a frame, and the fault flag each raises
_E2E_FAULT = {
    E2EStatus.WRONG_CRC: FaultFlag.WRONG_CRC,
    E2EStatus.REPEATED: FaultFlag.REPEATED,
    E2EStatus.WRONG_SEQUENCE: FaultFlag.WRONG_SEQUENCE,
    E2EStatus.SYNC: FaultFlag.WRONG_SEQUENCE,
}
_REASON_FAULT = {"bad_length": FaultFlag.BAD_LENGTH}
_isfinite = math.isfinite
_NO_FAULT, _ACTIVE, _E2E_OK = FaultFlag.NONE, EcuMode.ACTIVE, E2EStatus.OK
_command = frozen_constructor(CommandFrame)  # CommandFrame(...), faster
#: the sensor ingress after the reader (EcuCore._sensor_ingress): E2E, counts, the set complete?
_INGRESS = ("    status = _t_check(got[0], got[4])  # got: (counter, body, wheel, stamp, crc_ok, in_range)",
            "    if status is _t_ok and got[5]:",
            "        _t_accepted['sensor'] += 1",
            "    elif not _t_accept(status, got[5], 'sensor'):",
            "        return False",
            "    _t_latest[_t_i] = got",
            "    other = _t_latest[_t_j]",
            "    return other is not None and other[0] == got[0] and other[3] == got[3]")


def stuck_counts(noise: SensorNoise, dt: float, false_alarm: float = 1e-9) -> np.ndarray:
    """Identical readings in a row that flag each accelerometer as stuck.

    Two successive readings of a sensor with white noise ``sigma`` quantised at
    ``lsb`` (``sigma >> lsb``) are equal with probability ``p = lsb / (2 sqrt(pi) sigma)``
    (the difference is ``N(0, 2 sigma^2)``); ``n`` equal in a row happen with
    ``p^(n-1)`` per cycle even at standstill.  The count is the smallest ``n`` with
    ``p^(n-1) <= false_alarm``: 7 for the body and 8 for the wheel sensors with
    the default datasheet values (at 1 kHz, 1e-9 is one false alarm in 11 days).
    """
    sigma = np.sqrt(noise.variances(dt) - np.array([noise.body_lsb, noise.body_lsb, noise.wheel_lsb,
                                                    noise.wheel_lsb]) ** 2 / 12)
    lsb = np.array([noise.body_lsb, noise.body_lsb, noise.wheel_lsb, noise.wheel_lsb])
    p = np.minimum(lsb / (2 * np.sqrt(np.pi) * sigma), 0.5)
    return (1 + np.ceil(np.log(false_alarm) / np.log(p))).astype(int)


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one control cycle did."""

    command: CommandFrame
    mode: EcuMode
    updated: bool  # a fresh sensor set was used
    sensor_counter: int | None


_result = frozen_constructor(CycleResult)  # CycleResult(...), faster
class EcuCore(SetTiming):
    """Decode, supervise, estimate, control.  Pure: no bus, no clock, no threads.

    The steady fast path: a cycle in which nothing but the usual is due (the ECU active without a
    fault, a complete timely set that is neither a duplicate nor stuck, the estimator on its steady
    gain, no ride height to apply, a law with a float form, :meth:`~ecu.laws.ControlLaw.float_law`)
    takes the fast path of :meth:`cycle`: the same decisions and the same numbers on Python floats, with the
    estimator's fused cycle (:mod:`ecu.steady`); anything else, found before anything changes, takes
    the full path, and what the update itself raises (a high or non-finite NIS, a non-finite state)
    goes on through the full path's tail. ``steady_fast_path`` False (a subclass's) keeps the full path.
    """

    steady_fast_path = True

    def __init__(self, codec: Codec, law: Law, estimator: Estimator,
                 timeout_cycles: int = 3, recover_cycles: int = 3, use_height: bool = True,
                 stuck_count: int | np.ndarray | None = None, nis_limit: float | None = None, nis_cycles: int = 2) -> None:
        self.codec = codec
        self.law = law
        self.estimator = estimator
        self.timeout_cycles = timeout_cycles
        self.recover_cycles = recover_cycles
        self.use_height = use_height
        self.stuck_count = stuck_count
        self.nis_limit = nis_limit
        self.nis_cycles = nis_cycles
        self._cycle_inputs = bool(getattr(law, "wants_cycle_inputs", False))
        ranges = [codec.contract.signal_range(name) for name in ("FORCE_F", "FORCE_R")]
        # the hot path works on Python floats: numpy costs more than it saves on 2- and 4-element values
        (self._lo_f, self._hi_f), (self._lo_r, self._hi_r) = ((float(lo), float(hi)) for lo, hi in ranges)
        #: per accelerometer [body_f, body_r, wheel_f, wheel_r]: readings in a row that flag it stuck
        self._stuck_at = None if stuck_count is None else tuple(int(n) for n in np.broadcast_to(stuck_count, 4))
        self._last_raw = [math.nan] * 4  # previous set's readings, for the stuck check
        self._same = [0] * 4  # identical readings in a row, per accelerometer
        self._high_nis = 0
        self._restarting = False  # the estimator was reset after a divergence; until active again
        self.detected: Counter[str] = Counter()  # rising fault flags, by name
        self.fallback_reasons: Counter[str] = Counter()
        # per axle, indexed 0 = front, 1 = rear (lists: enum-keyed dicts cost on the hot path)
        self._rx = [E2EReceiver(sync_counter_init=1), E2EReceiver(sync_counter_init=1)]
        self._rx_height = E2EReceiver(sync_counter_init=1)
        #: per axle the latest usable sensor frame's ``(counter, body_accel, wheel_accel, stamp, ...)``
        #: (:meth:`~hil_suspension.dbc.Codec.sensor_reader`'s fields; no frame object on the hot path)
        self._latest: list[tuple | None] = [None, None]
        self._height: HeightFrame | None = None
        #: the sensor set the pending height belongs to, ``(counter, stamp)``: the plant sends SENS_HEIGHT
        #: before its step's SENS_REAR, so it is the next set to complete (None: not complete yet)
        self._height_set: tuple | None = None
        self.heights_dropped = 0  # heights whose set was superseded or refused: not applied at another step
        self.accepted: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.mode = EcuMode.INIT
        self.faults = FaultFlag.NONE
        self._frame_faults = FaultFlag.NONE
        self._bad_cycles = 0
        self._good_cycles = 0
        self.fallbacks = 0
        self.cycles = self.skipped = 0  # steps (cycles run + periods skipped, :meth:`skip`), periods skipped
        self.updates = 0
        self._u = np.zeros(2)  # the full path's: the force of its latest cycle, N (the estimator's input)
        # late sets: the stamp's wrap (None: the contract has none), the smallest age seen, the
        # forces of the latest cycles and the samples applied, both indexed by ECU step % ring
        self._stamp_mod = stamp_modulo(codec.contract)
        self.max_lag = int(estimator.max_lag)
        self._ring = self.max_lag + 2
        self._forces = [(0.0, 0.0)] * self._ring
        self._u_prev = (0.0, 0.0)  # the force applied since the last cycle, N, as floats (either path's)
        self._law_seen: Any = None  # the law whose float form _law_floats is (None: it has none)
        self._law_floats: Any = None
        #: sensor frame ID -> (axle index, the codec's compiled reader of that message alone)
        self._sensor_readers = {codec.contract.frame_id(name): (i, read)
                                for i, (name, axle) in enumerate((("SENS_FRONT", Axle.FRONT), ("SENS_REAR", Axle.REAR)))
                                if (read := codec.sensor_reader(axle)) is not None}
        self._sensor_frags = [codec.sensor_fragment(axle) for axle in (Axle.FRONT, Axle.REAR)]
        #: sensor frame ID -> its ingress on the compiled reader (:meth:`_sensor_ingress`)
        self._fast_rx = {k: self._sensor_ingress(i, read, self._sensor_frags[i]) for k, (i, read) in self._sensor_readers.items()}
        self._applied = [-1] * self._ring
        self._age_base: int | None = None
        self._stamp_refusals = 0  # sets in a row refused for their stamp
        #: set by a real-time loop before :meth:`cycle`: it is over a quarter period past its deadline, so a set
        #: "timelier" than the reference is the plant's next step's, not a shorter transport delay
        #: (moving the reference on it made every later set one step late: rolled back and replayed)
        self.woke_late = False
        self.late: Counter[str] = Counter()  # late sets: applied, too_late, duplicate
        self.max_lateness = 0  # steps, of the sets applied late
        self._tx_counter = 0
        self._echo = 0  # sensor counter echoed in the command
        self._status_counter = 0
        self.overruns = 0

    def __getstate__(self) -> dict[str, Any]:  # _fast_rx is bound to this core's receivers: a copy binds its own
        return {k: v for k, v in self.__dict__.items() if k != "_fast_rx"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._fast_rx = {k: self._sensor_ingress(i, read, self._sensor_frags[i]) for k, (i, read) in self._sensor_readers.items()}

    # ------------------------------------------------------------------ ingress
    def _sensor_ingress(self, i: int, read: Any, frag: Fragment | None = None) -> Any:
        """:meth:`on_frame` of axle ``i``'s sensor frame on the codec's :meth:`~hil_suspension.dbc.Codec.sensor_reader`
        results (the same checks and counts): ``frag`` (its :meth:`~hil_suspension.dbc.Codec.sensor_fragment`)
        spliced in, else a call of ``read``; ``None`` for a frame it leaves to :meth:`~hil_suspension.dbc.Codec.decode`."""
        ns = {"_t_check": self._rx[i].check, "_t_ok": _E2E_OK, "_t_accepted": self.accepted, "_t_accept": self._accept,
              "_t_latest": self._latest, "_t_i": i, "_t_j": 1 - i}
        if frag is None:
            ns["_t_read"] = read
            head = ["    got = _t_read(msg)", "    if got is None:", "        return None"]
        else:
            ns.update(frag.ns)
            head = [*frag.lines, f"    got = ({', '.join(frag.results)})"]
        return splice("ingress", "msg", [*head, *_INGRESS], ns, f"sensor ingress of axle {i}")

    def on_frame(self, msg: can.Message) -> bool:
        """Take one frame; returns True when it completed a fresh front+rear sensor set."""
        fast = self._fast_rx.get(msg.arbitration_id)
        if fast is not None and (done := fast(msg)) is not None:  # a sensor frame, as decode gives it
            if done and self._height is not None and self._height_set is None:
                self._pair_height()
            return done
        try:
            decoded = self.codec.decode(msg)
        except FrameError as exc:
            reason = exc.reason or "malformed"
            self.rejected[reason] += 1
            self._frame_faults |= _REASON_FAULT.get(reason, FaultFlag.NONE)
            return False
        frame = decoded.frame
        if isinstance(frame, SensorFrame):
            i = 0 if frame.axle is Axle.FRONT else 1
            status = self._rx[i].check(frame.counter, decoded.crc_ok)
            if not self._accept(status, decoded.in_range, "sensor"):
                return False
            self._latest[i] = got = (frame.counter, frame.body_accel, frame.wheel_accel, frame.stamp)
            other = self._latest[1 - i]
            done = other is not None and other[0] == got[0] and other[3] == got[3]
            if done and self._height is not None and self._height_set is None:
                self._pair_height()
            return done
        if isinstance(frame, HeightFrame):
            status = self._rx_height.check(frame.counter, decoded.crc_ok)
            if self._accept(status, decoded.in_range, "height"):
                if self.use_height and self._height is not None and self._height_set is not None:
                    self.heights_dropped += 1  # its set never came to a cycle
                self._height, self._height_set = frame, None
            return False
        # a frame of the contract that is not for the ECU (its own, truth frames)
        self.rejected["not_for_ecu"] += 1
        return False

    def skip(self, periods: int) -> None:
        """Periods the real-time loop slept through: the step count and the prediction go on through them
        with the force held (the actuator's), so the next stamped set is used at its own step, not the
        wrong one (tests/test_realtime_skip.py). No command, no supervision count (their sets are
        superseded in the queue, not missing; OVERRUN says the loop was late)."""
        if periods < 0:
            raise ValueError(f"periods must be >= 0, got {periods}")
        u, self.skipped = np.array(self._u_prev), self.skipped + periods
        for _ in range(periods):
            self._forces[self.cycles % self._ring] = self._u_prev
            self.estimator.predict(u)
            self.cycles += 1

    def note_overrun(self, periods: int = 1) -> None:
        """The loop overran its deadline or skipped ``periods`` periods since the last cycle: ``OVERRUN``
        in the next cycle's flags (counted in :attr:`detected` when it rises), no fallback."""
        if periods > 0:
            self._frame_faults |= FaultFlag.OVERRUN

    def _accept(self, status: E2EStatus, in_range: bool, kind: str) -> bool:
        if not status.usable:
            self.rejected[status.name.lower()] += 1
            self._frame_faults |= _E2E_FAULT.get(status, FaultFlag.NONE)
            return False
        if not in_range:
            self.rejected["out_of_range"] += 1
            self._frame_faults |= FaultFlag.OUT_OF_RANGE
            return False
        self.accepted[kind] += 1
        return True

    # ------------------------------------------------------------------ cycle
    def _take_sensor_set(self) -> tuple[tuple[float, float, float, float], int] | None:
        """The fresh front+rear set ``(body_f, body_r, wheel_f, wheel_r)`` and its counter, if complete
        (both frames of one sample: the same counter and stamp)."""
        front, rear = self._latest
        if front is None or rear is None or front[0] != rear[0] or front[3] != rear[3]:
            return None
        self._latest[0] = self._latest[1] = None
        return (front[1], rear[1], front[2], rear[2]), front[0]

    def cycle(self) -> CycleResult:
        """One control period on whatever arrived since the previous one: the steady fast path when
        nothing but the usual is due (class docstring), else :meth:`_full_cycle`, decided before
        anything changes."""
        latest = self._latest
        front, rear = latest
        est = self.estimator
        if (not self.steady_fast_path or front is None or rear is None or front[0] != rear[0] or front[3] != rear[3]
                or self.mode is not _ACTIVE or self.faults is not _NO_FAULT or self._frame_faults is not _NO_FAULT
                or self._restarting or self._cycle_inputs or (self.use_height and self._height is not None)
                or self.timeout_cycles < 1 or not est.steady_ready()):
            return self._full_cycle()
        step = self.cycles
        slot = step % self._ring
        stamp = front[3]
        if stamp is not None:
            mod = self._stamp_mod
            if mod is not None:  # _lateness: timely against the reference, which stays
                age = (step - stamp) % mod
                if age > mod // 2:
                    age -= mod
                if age != self._age_base:
                    return self._full_cycle()
            if self._applied[slot] == step:
                return self._full_cycle()  # already applied
        a = (front[1], rear[1], front[2], rear[2])
        limit = self._stuck_at
        if limit is not None:  # _stuck, committed below once the set is used
            last, same = self._last_raw, self._same
            n0 = same[0] + 1 if a[0] == last[0] else 1
            n1 = same[1] + 1 if a[1] == last[1] else 1
            n2 = same[2] + 1 if a[2] == last[2] else 1
            n3 = same[3] + 1 if a[3] == last[3] else 1
            if n0 >= limit[0] or n1 >= limit[1] or n2 >= limit[2] or n3 >= limit[3]:
                return self._full_cycle()
        p0, p1 = self._u_prev
        got = est.steady_update(a, p0, p1)
        if got is None:  # an event step (ecu.fading), nothing changed: the full path makes it
            return self._full_cycle()
        if limit is not None:
            same[0], same[1], same[2], same[3] = n0, n1, n2, n3
            self._last_raw = list(a)
        nis, finite, q, r0, r1 = got
        self.cycles = step + 1
        latest[0] = latest[1] = None
        self._stamp_refusals = 0
        self._applied[slot] = step
        counter = front[0]
        self._echo = counter
        self.updates += 1
        implausible = _NO_FAULT
        if self.nis_limit is not None:
            self._high_nis = self._high_nis + 1 if not nis <= self.nis_limit else 0
            if self._high_nis >= self.nis_cycles:
                implausible = FaultFlag.IMPLAUSIBLE
        if implausible is not _NO_FAULT or not finite or not _isfinite(nis):
            est.steady_revert()
            return self._finish(step, a, counter, implausible, not _isfinite(nis))
        self._bad_cycles = 0  # _supervise of a good cycle, active, no flag
        self._good_cycles += 1
        law = self.law
        if law is not self._law_seen:
            self._law_seen, self._law_floats = law, float_law(law)
        floats = self._law_floats
        if floats is None:
            u0, u1 = self._demand(est.last_corner)
        else:
            u0, u1 = floats(q[0], q[1], q[2], q[3], r0, r1)
            u0, u1 = float(u0), float(u1)
            u0, u1 = self._limit(u0, u1) if not (_isfinite(u0) and _isfinite(u1)) else (
                self._lo_f if u0 < self._lo_f else self._hi_f if u0 > self._hi_f else u0,  # _limit, inline
                self._lo_r if u1 < self._lo_r else self._hi_r if u1 > self._hi_r else u1)
        self._forces[slot] = self._u_prev = (u0, u1)
        est.steady_predict(u0, u1)
        tx = self._tx_counter
        self._tx_counter = (tx + 1) & 0xF
        return _result(_command(tx, counter, u0, u1), _ACTIVE, True, counter)

    def _full_cycle(self) -> CycleResult:
        """:meth:`cycle`, every case."""
        self.cycles += 1
        step = self.cycles - 1
        front = self._latest[0]
        stamp = None if front is None else front[3]  # the set's, when it is complete
        taken = self._take_sensor_set()
        implausible = FaultFlag.NONE
        diverged = False
        if taken is not None:
            accel, counter = taken
            lateness = self._lateness(step, stamp)
            if lateness > self.max_lag or lateness < 0:
                self._refused_stamp("too_late" if lateness > 0 else "from_future")
                taken = None  # not used, not fresh
            elif stamp is not None and self._applied[(step - lateness) % self._ring] == step - lateness:
                self.late["duplicate"] += 1
                taken = None  # this sample was applied already
            else:
                self._stamp_refusals = 0
        if taken is not None:
            if self._stuck_at is not None and self._stuck(accel):
                self._echo = counter
                implausible |= FaultFlag.STUCK_SENSOR  # not used: predict only
                self._high_nis = 0
            elif (nis := self._correct(accel, step, lateness, self._take_height(counter, stamp))) is None:
                taken = None  # older than the filter's history: not used, not fresh
            else:
                self._echo = counter
                self.updates += 1
                if self.nis_limit is not None:
                    # "not <=": a NaN NIS is above any limit
                    self._high_nis = self._high_nis + 1 if not nis <= self.nis_limit else 0
                    if self._high_nis >= self.nis_cycles:
                        implausible |= FaultFlag.IMPLAUSIBLE
                diverged = not math.isfinite(nis)
        if taken is None:
            return self._finish(step, None, None, implausible, diverged)
        return self._finish(step, accel, counter, implausible, diverged)

    def _finish(self, step: int, accel: tuple[float, float, float, float] | None, counter: int | None,
                implausible: FaultFlag, diverged: bool) -> CycleResult:
        """The rest of a cycle after the update (``accel`` None: no set used): divergence, supervision,
        the law, the prediction and the command."""
        est = self.estimator
        if accel is None:
            counter = None
            self._high_nis = 0  # "in a row" counts cycles, not updates
        if diverged or not est.finite():
            implausible |= FaultFlag.ESTIMATOR_DIVERGENCE
            est.reset()  # from the prior again, so the filter can come back
            self._restarting = True
        self._supervise(accel is not None, implausible)
        corner = est.corner_estimate()
        if self._cycle_inputs:
            raw = np.array(accel) if accel is not None else None
            corner = CycleEstimate(corner.body_vel, corner.wheel_vel, corner.tire_defl_rate,
                                   None if raw is None else raw[:2], None if raw is None else raw[2:4],
                                   self.cycles - 1, self.mode)
        u0, u1 = self._demand(corner) if self.mode is EcuMode.ACTIVE else (0.0, 0.0)
        u = self._u
        u[0] = u0
        u[1] = u1
        self._forces[step % self._ring] = self._u_prev = (u0, u1)
        est.predict(u)
        cmd = CommandFrame(self._tx_counter, self._echo, u0, u1)
        self._tx_counter = (self._tx_counter + 1) & 0xF
        return CycleResult(cmd, self.mode, accel is not None, counter)

    def _demand(self, corner: Any) -> tuple[float, float]:
        """The law's force demand ``(front, rear)``, N, clipped to what the wire carries (what the
        actuator gets and the estimator predicts with); zero and ``ESTIMATOR_DIVERGENCE`` when not finite."""
        demand = self.law(corner)
        if type(demand) is np.ndarray and demand.shape == (2,):
            u0, u1 = demand.tolist()
        else:  # a list, a tuple; any other shape as numpy broadcasts it (a scalar drives both corners)
            u0, u1 = np.broadcast_to(np.asarray(demand, dtype=float), 2).tolist()
        return self._limit(float(u0), float(u1))

    def _limit(self, u0: float, u1: float) -> tuple[float, float]:
        """A demand clipped to what the wire carries; zero and ``ESTIMATOR_DIVERGENCE`` when not finite."""
        if not (_isfinite(u0) and _isfinite(u1)):
            return self._not_finite()
        return (self._lo_f if u0 < self._lo_f else self._hi_f if u0 > self._hi_f else u0,
                self._lo_r if u1 < self._lo_r else self._hi_r if u1 > self._hi_r else u1)

    def _not_finite(self) -> tuple[float, float]:
        """A demand that is not finite: zero force and ``ESTIMATOR_DIVERGENCE`` in this cycle only."""
        if not self.faults & FaultFlag.ESTIMATOR_DIVERGENCE:
            self.detected["estimator_divergence"] += 1
        self.faults |= FaultFlag.ESTIMATOR_DIVERGENCE
        return 0.0, 0.0

    def _stuck(self, accel: tuple[float, float, float, float]) -> bool:
        """Count identical readings in a row; True when one accelerometer reached its ``stuck_count``."""
        same, last, stuck = self._same, self._last_raw, False
        for i, (a, limit) in enumerate(zip(accel, self._stuck_at)):
            n = same[i] + 1 if a == last[i] else 1
            same[i] = n
            stuck = stuck or n >= limit
        self._last_raw = list(accel)
        return stuck

    def _supervise(self, fresh: bool, implausible: FaultFlag = FaultFlag.NONE) -> None:
        frame_faults, self._frame_faults = self._frame_faults, FaultFlag.NONE
        good = fresh and not implausible
        if fresh:
            self._bad_cycles = 0
        else:
            self._bad_cycles += 1
        self._good_cycles = self._good_cycles + 1 if good else 0
        current = frame_faults | implausible
        if self._bad_cycles >= self.timeout_cycles:
            current |= FaultFlag.SENSOR_TIMEOUT
        for flag in current & ~self.faults:
            self.detected[flag.name.lower()] += 1
        self.faults = current
        if self.mode is EcuMode.INIT:
            if good:
                self.mode = EcuMode.ACTIVE
                self._restarting = False
        elif self.mode is EcuMode.ACTIVE:
            if self._bad_cycles >= self.timeout_cycles or implausible:
                self.mode = EcuMode.PASSIVE_FALLBACK
                self.fallbacks += 1
                for flag in current:
                    self.fallback_reasons[flag.name.lower()] += 1
        elif self.mode is EcuMode.PASSIVE_FALLBACK:
            if self._good_cycles >= self.recover_cycles:
                self.mode = EcuMode.ACTIVE
                self._restarting = False
        if self._restarting:  # the divergence's flag holds until the restarted filter is trusted again
            self.faults |= FaultFlag.ESTIMATOR_DIVERGENCE

    def status_frame(self) -> StatusFrame:
        frame = StatusFrame(self._status_counter, self.mode, self.faults,
                            min(self.overruns, 0xFFFF), min(sum(self.rejected.values()), 0xFFFF))
        self._status_counter = (self._status_counter + 1) & 0xF
        return frame

    def report(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles - self.skipped, "skipped_periods": self.skipped, "updates": self.updates, "mode": self.mode.name,
            "fallbacks": self.fallbacks, "fallback_reasons": dict(self.fallback_reasons),
            "detected": dict(self.detected), "accepted": dict(self.accepted),
            "rejected": dict(self.rejected), "overruns": self.overruns,
            "late_sets": {"stamped": self._stamp_mod is not None, "applied": self.late["applied"],
                          "too_late": self.late["too_late"], "duplicate": self.late["duplicate"],
                          "from_future": self.late["from_future"], "resync": self.late["resync"],
                          "max_lateness_steps": self.max_lateness, "max_lag_steps": self.max_lag,
                          "heights_dropped": self.heights_dropped},
            "estimator_consistency": self.estimator.consistency(),
            "estimator_covariance": self.estimator.quantity_covariance(predictions=0),
            "estimated_bias_mps2": [float(b) for b in self.estimator.x[N_VEHICLE:N_VEHICLE + N_BIAS]],
        }
