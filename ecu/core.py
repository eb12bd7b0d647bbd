"""The ECU's logic, free of any bus or clock: one frame ingress, one control cycle.

``on_frame(msg)`` decodes and checks every frame that reaches the ECU (E2E
Profile 2, length, range) and accounts for each one by reason.  ``cycle()`` runs
one control period::

    complete, fresh sensor set?  -> Kalman update (else predict only)
    supervision                  -> ACTIVE, or PASSIVE_FALLBACK (zero force)
    control law on the estimate  -> force demand
    Kalman predict with it       -> the command frame to send

Supervision: a sensor set is missing or invalid for ``timeout_cycles`` cycles in a
row -> passive fallback (zero force, fault flags set); ``recover_cycles`` good
cycles in a row -> active again.  Tests drive all of it through :meth:`on_frame`
and :meth:`cycle` without a bus.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from dbc import (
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

from .estimator import Estimator
from .laws import Law
from .nominal import N_BIAS, N_VEHICLE

#: E2E statuses that reject a frame, and the fault flag each raises
_E2E_FAULT = {
    E2EStatus.WRONG_CRC: FaultFlag.WRONG_CRC,
    E2EStatus.REPEATED: FaultFlag.REPEATED,
    E2EStatus.WRONG_SEQUENCE: FaultFlag.WRONG_SEQUENCE,
    E2EStatus.SYNC: FaultFlag.WRONG_SEQUENCE,
}
_REASON_FAULT = {"bad_length": FaultFlag.BAD_LENGTH}


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one control cycle did."""

    command: CommandFrame
    mode: EcuMode
    updated: bool  # a fresh sensor set was used
    sensor_counter: int | None


class EcuCore:
    """Decode, supervise, estimate, control.  Pure: no bus, no clock, no threads."""

    def __init__(self, codec: Codec, law: Law, estimator: Estimator,
                 timeout_cycles: int = 3, recover_cycles: int = 3, use_height: bool = True) -> None:
        self.codec = codec
        self.law = law
        self.estimator = estimator
        self.timeout_cycles = timeout_cycles
        self.recover_cycles = recover_cycles
        self.use_height = use_height
        # per axle, indexed 0 = front, 1 = rear (lists: enum-keyed dicts cost on the hot path)
        self._rx = [E2EReceiver(sync_counter_init=1), E2EReceiver(sync_counter_init=1)]
        self._rx_height = E2EReceiver(sync_counter_init=1)
        self._latest: list[SensorFrame | None] = [None, None]
        self._height: HeightFrame | None = None
        self.accepted: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.mode = EcuMode.INIT
        self.faults = FaultFlag.NONE
        self._frame_faults = FaultFlag.NONE
        self._bad_cycles = 0
        self._good_cycles = 0
        self.fallbacks = 0
        self.cycles = 0
        self.updates = 0
        self._u = np.zeros(2)
        self._tx_counter = 0
        self._echo = 0  # sensor counter echoed in the command
        self._status_counter = 0
        self.overruns = 0

    # ------------------------------------------------------------------ ingress
    def on_frame(self, msg: can.Message) -> bool:
        """Take one frame; returns True when it completed a fresh front+rear sensor set."""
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
            self._latest[i] = frame
            other = self._latest[1 - i]
            return other is not None and other.counter == frame.counter
        if isinstance(frame, HeightFrame):
            status = self._rx_height.check(frame.counter, decoded.crc_ok)
            if self._accept(status, decoded.in_range, "height"):
                self._height = frame
            return False
        # a frame of the contract that is not for the ECU (its own, truth frames)
        self.rejected["not_for_ecu"] += 1
        return False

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
    def _take_sensor_set(self) -> tuple[np.ndarray, int] | None:
        front, rear = self._latest
        if front is None or rear is None or front.counter != rear.counter:
            return None
        self._latest[0] = self._latest[1] = None
        accel = np.array([front.body_accel, rear.body_accel, front.wheel_accel, rear.wheel_accel])
        return accel, front.counter

    def cycle(self) -> CycleResult:
        """One control period on whatever arrived since the previous one."""
        self.cycles += 1
        taken = self._take_sensor_set()
        est = self.estimator
        if taken is not None:
            accel, counter = taken
            self._echo = counter
            est.update(accel, self._u)
            self.updates += 1
            if self.use_height and self._height is not None:
                est.update_height(np.array([self._height.susp_defl_front, self._height.susp_defl_rear]))
                self._height = None
        else:
            counter = None
        self._supervise(taken is not None)
        corner = est.corner_estimate()
        if self.mode is EcuMode.ACTIVE:
            u = np.asarray(self.law(corner), dtype=float)
            if not np.all(np.isfinite(u)):
                self.faults |= FaultFlag.ESTIMATOR_DIVERGENCE
                u = np.zeros(2)
        else:
            u = np.zeros(2)
        est.predict(u)
        self._u = u
        cmd = CommandFrame(self._tx_counter, self._echo, float(u[0]), float(u[1]))
        self._tx_counter = (self._tx_counter + 1) & 0xF
        return CycleResult(cmd, self.mode, taken is not None, counter)

    def _supervise(self, fresh: bool) -> None:
        frame_faults, self._frame_faults = self._frame_faults, FaultFlag.NONE
        if fresh:
            self._bad_cycles = 0
            self._good_cycles += 1
        else:
            self._good_cycles = 0
            self._bad_cycles += 1
        current = frame_faults
        if self._bad_cycles >= self.timeout_cycles:
            current |= FaultFlag.SENSOR_TIMEOUT
        self.faults = current
        if self.mode is EcuMode.INIT:
            if fresh:
                self.mode = EcuMode.ACTIVE
        elif self.mode is EcuMode.ACTIVE:
            if self._bad_cycles >= self.timeout_cycles:
                self.mode = EcuMode.PASSIVE_FALLBACK
                self.fallbacks += 1
        elif self.mode is EcuMode.PASSIVE_FALLBACK:
            if self._good_cycles >= self.recover_cycles:
                self.mode = EcuMode.ACTIVE

    def status_frame(self) -> StatusFrame:
        frame = StatusFrame(self._status_counter, self.mode, self.faults,
                            min(self.overruns, 0xFFFF), min(sum(self.rejected.values()), 0xFFFF))
        self._status_counter = (self._status_counter + 1) & 0xF
        return frame

    def report(self) -> dict[str, Any]:
        return {
            "cycles": self.cycles, "updates": self.updates, "mode": self.mode.name,
            "fallbacks": self.fallbacks, "accepted": dict(self.accepted),
            "rejected": dict(self.rejected), "overruns": self.overruns,
            "estimator_consistency": self.estimator.consistency(),
            "estimated_bias_mps2": [float(b) for b in self.estimator.x[N_VEHICLE:N_VEHICLE + N_BIAS]],
        }
