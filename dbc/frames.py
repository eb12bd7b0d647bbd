"""Typed frames: what the rest of the code sees instead of cantools dicts or raw bytes.

All quantities are SI and vertical quantities are positive UP (see the CM_
comments in ``suspension.dbc``). Frames carry physical values; the
:class:`~dbc.codec.Codec` maps them onto the DBC signals, saturates them to the
DBC ranges and quantises them.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "Axle",
    "EcuMode",
    "FaultFlag",
    "SensorFrame",
    "HeightFrame",
    "CommandFrame",
    "StatusFrame",
    "TruthFrame",
    "Frame",
]


class Axle(enum.Enum):
    """Which axle (corner of the half car) a frame refers to."""

    FRONT = "F"
    REAR = "R"


class EcuMode(enum.IntEnum):
    """``ECU_MODE`` values; the codec checks them against the DBC ``VAL_`` table at load."""

    INIT = 0
    ACTIVE = 1
    PASSIVE_FALLBACK = 2
    FAULT = 3


class FaultFlag(enum.IntFlag):
    """``ECU_FAULT_FLAGS`` bits (documented in the DBC comment of the signal)."""

    NONE = 0
    SENSOR_TIMEOUT = 1 << 0
    WRONG_CRC = 1 << 1
    WRONG_SEQUENCE = 1 << 2
    REPEATED = 1 << 3
    BAD_LENGTH = 1 << 4
    OUT_OF_RANGE = 1 << 5
    ESTIMATOR_DIVERGENCE = 1 << 6
    OVERRUN = 1 << 7
    STUCK_SENSOR = 1 << 8
    IMPLAUSIBLE = 1 << 9


@dataclass(frozen=True, slots=True)
class SensorFrame:
    """Accelerometers of one axle (``SENS_FRONT`` / ``SENS_REAR``).

    Attributes
    ----------
    axle
        Which axle.
    counter
        E2E alive counter 0..15 (same value in the front and rear frame of one sample).
    body_accel
        Vertical body acceleration above the wheel, m/s^2, up positive, gravity removed.
    wheel_accel
        Vertical wheel acceleration, m/s^2, up positive, gravity removed.
    stamp
        The plant step the accelerations were sampled at (``<MSG>_STAMP``, secured contract only),
        ``None`` when the frame carries none (the plain contract; ``SNA`` on the wire). Encoded
        modulo the signal's wrap (:func:`~hil_suspension.dbc.bindings.stamp_modulo`), decoded as
        that wrapped value: a frame sent late keeps its sample's stamp, which the alive counter
        cannot reveal.
    """

    axle: Axle
    counter: int
    body_accel: float
    wheel_accel: float
    stamp: int | None = None


@dataclass(frozen=True, slots=True)
class HeightFrame:
    """Ride height sensors (``SENS_HEIGHT``).

    Attributes
    ----------
    counter
        E2E alive counter 0..15.
    susp_defl_front, susp_defl_rear
        Suspension deflection zs - zu, m, positive = extension from static ride height.
    """

    counter: int
    susp_defl_front: float
    susp_defl_rear: float


@dataclass(frozen=True, slots=True)
class CommandFrame:
    """Actuator force demand (``ACT_CMD``).

    Attributes
    ----------
    counter
        E2E alive counter 0..15 of the command stream.
    sensor_counter
        Alive counter of the sensor sample the command was computed from (latency matching).
    force_front, force_rear
        Actuator force, N, positive pushes the body up and the wheel down.
    """

    counter: int
    sensor_counter: int
    force_front: float
    force_rear: float


@dataclass(frozen=True, slots=True)
class StatusFrame:
    """ECU health (``ECU_STATUS``).

    Attributes
    ----------
    counter
        E2E alive counter 0..15.
    mode
        Operating mode.
    fault_flags
        Active faults.
    overruns
        Control cycles that missed their deadline (saturates at the DBC maximum).
    rejected
        Received frames rejected (saturates at the DBC maximum).
    """

    counter: int
    mode: EcuMode
    fault_flags: FaultFlag
    overruns: int
    rejected: int


@dataclass(frozen=True, slots=True)
class TruthFrame:
    """Plant truth at one corner, for the test bench only (``PLANT_TRUTH_F`` / ``PLANT_TRUTH_R``).

    Attributes
    ----------
    axle
        Which corner.
    body_vel, wheel_vel
        Vertical body / wheel velocity, m/s, up positive.
    susp_defl
        Suspension deflection zs - zu, m, positive = extension.
    tire_defl
        Tire deflection zu - zr from static, m, positive = tire less compressed.
    """

    axle: Axle
    body_vel: float
    wheel_vel: float
    susp_defl: float
    tire_defl: float


@dataclass(frozen=True, slots=True)
class StepEndFrame:
    """Lock-step end of a plant step whose ``SENS_REAR`` a fault removed (``STEP_END``, secured
    contracts only): the ECU answers it as it answers ``SENS_REAR``, with no fresh data.

    Attributes
    ----------
    counter
        The step's alive counter 0..15 (the one its ``SENS_REAR`` would have carried).
    """

    counter: int


Frame = SensorFrame | HeightFrame | CommandFrame | StatusFrame | TruthFrame | StepEndFrame
"""Any typed frame of the contract."""
