"""How each typed frame maps onto its DBC message: signal names, counters, limits and the
bytes E2E and SecOC cover, resolved once per codec (the hot path reads only these)."""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any

from .errors import DbcError, FrameValueError
from .frames import Axle, CommandFrame, EcuMode, FaultFlag, Frame, HeightFrame, SensorFrame, StatusFrame, StepEndFrame, TruthFrame

__all__ = ["Binding", "REQUIRED_SIGNALS", "limits", "stamp_modulo"]

#: per required message, the signals the codec reads and writes
REQUIRED_SIGNALS: dict[str, tuple[str, ...]] = {
    "SENS_FRONT": ("SENS_FRONT_CRC", "SENS_FRONT_CNT", "BODY_ACC_F", "WHEEL_ACC_F"),
    "SENS_REAR": ("SENS_REAR_CRC", "SENS_REAR_CNT", "BODY_ACC_R", "WHEEL_ACC_R"),
    "SENS_HEIGHT": ("SENS_HEIGHT_CRC", "SENS_HEIGHT_CNT", "SUSP_DEFL_F", "SUSP_DEFL_R"),
    "ACT_CMD": ("ACT_CMD_CRC", "ACT_CMD_CNT", "ACT_CMD_SENS_CNT", "FORCE_F", "FORCE_R"),
    "ECU_STATUS": (
        "ECU_STATUS_CRC",
        "ECU_STATUS_CNT",
        "ECU_MODE",
        "ECU_FAULT_FLAGS",
        "ECU_OVERRUNS",
        "ECU_REJECTED",
    ),
    "PLANT_TRUTH_F": ("TRUTH_BODY_VEL_F", "TRUTH_WHEEL_VEL_F", "TRUTH_SUSP_DEFL_F", "TRUTH_TIRE_DEFL_F"),
    "PLANT_TRUTH_R": ("TRUTH_BODY_VEL_R", "TRUTH_WHEEL_VEL_R", "TRUTH_SUSP_DEFL_R", "TRUTH_TIRE_DEFL_R"),
}


def _stamp_signal(contract: Any, name: str) -> Any:
    """The optional sample stamp ``<name>_STAMP`` of a sensor message (cantools signal), or None."""
    return next((s for s in contract.message(name).signals if s.name == f"{name}_STAMP"), None)


def stamp_modulo(contract: Any) -> int | None:
    """The wrap of the sensor frames' sample stamp, or None when the contract has none (the plain one).

    The stamp is an unsigned integer signal of ``n`` bits in ``SENS_FRONT`` and ``SENS_REAR``; its
    largest raw value ``2^n - 1`` is ``SNA`` (no stamp), so the stamps are the step modulo ``2^n - 1``.
    Both messages must carry the same kind of stamp, or none: a malformed one is one
    :class:`~hil_suspension.dbc.errors.DbcError` line.
    """
    found = [_stamp_signal(contract, n) for n in ("SENS_FRONT", "SENS_REAR")]
    if all(s is None for s in found):
        return None
    shapes = {None if s is None else (s.length, s.is_signed, s.scale, s.offset) for s in found}
    if len(shapes) != 1 or None in shapes or found[0].is_signed or (found[0].scale, found[0].offset) != (1, 0) \
            or found[0].length < 2:
        raise DbcError(f"DBC {contract.source}: SENS_FRONT_STAMP and SENS_REAR_STAMP must be the same unsigned "
                       f"integer signal of at least 2 bits, scale 1, offset 0")
    return (1 << found[0].length) - 1


def limits(signal: Any) -> tuple[float, float]:
    """DBC min/max of a signal, falling back to the raw range when the DBC leaves them unset."""
    lo, hi = signal.minimum, signal.maximum
    if lo is None or hi is None:
        raw_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
        raw_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
        scale, offset = signal.scale, signal.offset
        lo = raw_lo * scale + offset if lo is None else lo
        hi = raw_hi * scale + offset if hi is None else hi
    return lo, hi


class Binding:
    """Everything the hot path needs about one message, resolved once in ``Codec.__init__``."""

    __slots__ = ("name", "frame_id", "dlc", "msg", "ids", "counters", "limits", "to_values", "from_values", "is_fd",
                 "authentic", "trailer")

    def __init__(
        self,
        contract: Any,
        name: str,
        counters: tuple[str, ...],
        to_values: Callable[[Any], dict[str, Any]],
        from_values: Callable[[dict[str, Any]], Frame],
    ) -> None:
        msg = contract.message(name)
        self.name = name
        self.frame_id = contract.frame_id(name)
        self.dlc = contract.dlc(name)
        self.msg = msg
        self.ids = contract.data_id_list(name)
        self.counters = counters
        layout = contract.secoc(name)
        #: the SecOC trailer's signals, encoded as 0 (the node's SecOC layer fills them in)
        self.trailer = {f"{name}_FV": 0, f"{name}_MAC": 0} if layout is not None else {}
        skip = {f"{name}_CRC", *counters, *self.trailer}
        self.limits = tuple((s.name, *limits(s)) for s in msg.signals if s.name not in skip)
        self.to_values = to_values
        self.from_values = from_values
        self.is_fd = contract.is_fd(name)
        #: bytes the E2E CRC covers: the authentic PDU (the whole frame when not secured)
        self.authentic = layout.authentic if layout is not None else self.dlc


def sensor_binding(contract: Any, axle: Axle) -> Binding:
    name = "SENS_FRONT" if axle is Axle.FRONT else "SENS_REAR"
    crc, cnt, body, wheel = REQUIRED_SIGNALS[name]
    modulo = stamp_modulo(contract)
    if modulo is None:  # the plain contract: no room for a stamp, a late frame cannot be told

        def to_values(f: SensorFrame) -> dict[str, Any]:
            return {crc: 0, cnt: f.counter, body: f.body_accel, wheel: f.wheel_accel}

        def from_values(v: dict[str, Any]) -> SensorFrame:
            return SensorFrame(axle, v[cnt], v[body], v[wheel])

        return Binding(contract, name, (cnt,), to_values, from_values)
    stamp, sna = f"{name}_STAMP", modulo

    def to_values(f: SensorFrame) -> dict[str, Any]:
        s = f.stamp
        if s is not None:
            try:
                s = operator.index(s) % modulo
            except TypeError:
                raise FrameValueError(f"{name}.stamp must be an integer step or None; got {s!r}") from None
        return {crc: 0, cnt: f.counter, body: f.body_accel, wheel: f.wheel_accel, stamp: sna if s is None else s}

    def from_values(v: dict[str, Any]) -> SensorFrame:
        s = int(v[stamp])
        return SensorFrame(axle, v[cnt], v[body], v[wheel], None if s == sna else s)

    # the stamp's range is its whole raw range: its range check and saturation never act
    return Binding(contract, name, (cnt,), to_values, from_values)


def height_binding(contract: Any) -> Binding:
    name = "SENS_HEIGHT"
    crc, cnt, front, rear = REQUIRED_SIGNALS[name]

    def to_values(f: HeightFrame) -> dict[str, Any]:
        return {crc: 0, cnt: f.counter, front: f.susp_defl_front, rear: f.susp_defl_rear}

    def from_values(v: dict[str, Any]) -> HeightFrame:
        return HeightFrame(v[cnt], v[front], v[rear])

    return Binding(contract, name, (cnt,), to_values, from_values)


def command_binding(contract: Any) -> Binding:
    name = "ACT_CMD"
    crc, cnt, sens, front, rear = REQUIRED_SIGNALS[name]

    def to_values(f: CommandFrame) -> dict[str, Any]:
        return {crc: 0, cnt: f.counter, sens: f.sensor_counter, front: f.force_front, rear: f.force_rear}

    def from_values(v: dict[str, Any]) -> CommandFrame:
        return CommandFrame(v[cnt], v[sens], v[front], v[rear])

    return Binding(contract, name, (cnt, sens), to_values, from_values)


def status_binding(contract: Any) -> Binding:
    name = "ECU_STATUS"
    crc, cnt, mode, flags, overruns, rejected = REQUIRED_SIGNALS[name]

    def to_values(f: StatusFrame) -> dict[str, Any]:
        return {
            crc: 0,
            cnt: f.counter,
            mode: int(f.mode),
            flags: int(f.fault_flags),
            overruns: f.overruns,
            rejected: f.rejected,
        }

    def from_values(v: dict[str, Any]) -> StatusFrame:
        return StatusFrame(v[cnt], EcuMode(v[mode]), FaultFlag(v[flags]), v[overruns], v[rejected])

    return Binding(contract, name, (cnt,), to_values, from_values)


def step_end_binding(contract: Any) -> Binding:
    name = "STEP_END"
    cnt = "STEP_END_CNT"

    def to_values(f: StepEndFrame) -> dict[str, Any]:
        return {cnt: f.counter}

    def from_values(v: dict[str, Any]) -> StepEndFrame:
        return StepEndFrame(v[cnt])

    return Binding(contract, name, (cnt,), to_values, from_values)


def truth_binding(contract: Any, axle: Axle) -> Binding:
    name = "PLANT_TRUTH_F" if axle is Axle.FRONT else "PLANT_TRUTH_R"
    body, wheel, susp, tire = REQUIRED_SIGNALS[name]

    def to_values(f: TruthFrame) -> dict[str, Any]:
        return {body: f.body_vel, wheel: f.wheel_vel, susp: f.susp_defl, tire: f.tire_defl}

    def from_values(v: dict[str, Any]) -> TruthFrame:
        return TruthFrame(axle, v[body], v[wheel], v[susp], v[tire])

    return Binding(contract, name, (), to_values, from_values)
