"""Fault injection on what the plant sends: sensor values and sensor frames (pure, seeded).

The physics and the truth stay correct; a fault only changes the readings and
the frames the plant puts on the bus.  One fault, as a flag or a scenario table::

    KIND@START[+DURATION][:PARAMS]          --fault drop@2+0.5:30,axle=rear
    {kind = "drop", start = 2.0, duration = 0.5, percent = 30, axle = "rear"}

``START`` and ``DURATION`` are simulated seconds (no duration: to the end of the
run); ``PARAMS`` is the kind's main value and/or ``key=value`` pairs:

=========  =====================================================================  ==================
kind       what the plant sends from START for DURATION                           params (default)
=========  =====================================================================  ==================
drop       each sensor frame dropped with probability ``percent`` %               percent (100), axle
delay      each sensor frame sent ``steps`` steps late (stale data)               steps (5), axle
repeat     the previous step's frame again instead of the fresh one               axle
crc        the E2E CRC byte inverted                                              axle
counter    the alive counter frozen at the last value sent before START (CRC ok)  axle
dlc        the frame cut (or zero-padded) to ``dlc`` bytes                        dlc (4), axle
silent     no sensor frame at all (accelerometers and ride height)                -
stuck      one accelerometer keeps the last value it sent before START            sensor (body_front), value
bias       a bias added to one accelerometer, stepped or ramped over ``ramp`` s   value (0.5 m/s^2), sensor, ramp (0)
noise      white noise of std ``value`` added (a noise burst)                     value (1.0 m/s^2), sensor (all)
range      one accelerometer's raw value outside its DBC ``[min|max]``, E2E valid  sensor (body_front), value
=========  =====================================================================  ==================

``axle`` is ``front``, ``rear`` or ``both`` (default); ``sensor`` one of
``body_front``, ``body_rear``, ``wheel_front``, ``wheel_rear`` or ``all`` (not ``all`` for ``range``).

Out of range: the codec saturates every value at its signal's DBC range (as a sensor's ADC
would), so a ``range`` fault writes the raw field itself: the frame's payload is decoded raw and
re-encoded with cantools (``scaling=False``) with that one signal's raw value changed, and its E2E
CRC recomputed (:func:`~hil_suspension.dbc.e2e.protect` over the authentic PDU), all from the
DBC; the plant's SecOC guard signs it afterwards, as every frame. The ECU's E2E check passes
and its range check refuses the frame (``OUT_OF_RANGE``; the axle's set is then missing, so a
fault longer than the ECU's timeout also raises ``SENSOR_TIMEOUT``). ``value`` (m/s^2) must lie
outside the signal's range and inside what its field carries (checked when the schedule is made,
against the contract); by default the field's extreme on the side beyond the maximum (the one
beyond the minimum when the maximum is the field's extreme): for ``BODY_ACC_F``, a 16-bit signed
field at 0.00125 m/s^2 with a range of +-39.24, raw 32767 = 40.95875 m/s^2.

Sample stamp: each sensor frame carries the step it was sampled at (``SENS_*_STAMP``, on the
secured contract only), so a ``delay`` keeps its frames' stamps and the ECU can tell how late
each one is; the plain contract has no stamp, there a constant delay stays undetectable.

Lock-step marker: in lock-step mode the ECU answers once per frame carrying the
``SENS_REAR`` ID.  A step whose ``SENS_REAR`` the faults removed (drop, delay,
silent) ends with a remote frame of that ID instead (:func:`lockstep_marker`),
so the ECU still cycles on that step, sees no fresh data and its timeout counts
steps; the plant never waits for an answer the ECU cannot give.  Every fault
keeps at most one ``SENS_REAR`` frame per step, which keeps one ECU cycle per
plant step.  A ``delay`` is therefore defined in steps; when it ends, the frames
still queued are discarded (stale), so the counter jumps.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from hil_suspension.dbc import Axle, Contract, EcuMode, FaultFlag, SensorFrame
from hil_suspension.dbc.bindings import REQUIRED_SIGNALS, limits
from hil_suspension.dbc.e2e import protect
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import check_number, parse_pairs

from .sensors import ACCEL_NAMES

__all__ = ["FaultSpecError", "Fault", "FaultSchedule", "OutOfRange", "parse_fault", "fault_from_mapping",
           "lockstep_marker", "fault_outcomes", "format_fault", "KINDS"]

FRAME_KINDS = ("drop", "delay", "repeat", "crc", "counter", "dlc")
VALUE_KINDS = ("stuck", "bias", "noise")
KINDS = (*FRAME_KINDS, "silent", *VALUE_KINDS, "range")
#: the kinds :meth:`FaultSchedule._frame_fault` applies to a frame of their ``axle``
_ON_FRAMES = ("drop", "delay", "repeat", "crc", "dlc")
AXLES = ("front", "rear", "both")
SENSORS = (*ACCEL_NAMES, "all")

#: per kind: parameter -> (type, default); the first one is the value a bare PARAM sets
_PARAMS: dict[str, dict[str, tuple[type, Any]]] = {
    "drop": {"percent": (float, 100.0), "axle": (str, "both")},
    "delay": {"steps": (int, 5), "axle": (str, "both")},
    "repeat": {"axle": (str, "both")},
    "crc": {"axle": (str, "both")},
    "counter": {"axle": (str, "both")},
    "dlc": {"dlc": (int, 4), "axle": (str, "both")},
    "silent": {},
    "stuck": {"sensor": (str, "body_front"), "value": (float, None)},
    "bias": {"value": (float, 0.5), "sensor": (str, "body_front"), "ramp": (float, 0.0)},
    "noise": {"value": (float, 1.0), "sensor": (str, "all")},
    "range": {"sensor": (str, "body_front"), "value": (float, None)},
}


class FaultSpecError(HilError, ValueError):
    """A fault specification that cannot be understood."""


def _exact(value: float) -> str:
    """The shortest positional text that reads back as exactly ``value`` (no exponent: a ``+`` in
    ``1e+06`` would split a ``--fault`` spec)."""
    return np.format_float_positional(float(value), trim="-")


@dataclass(frozen=True)
class Fault:
    """One fault: its kind, when (s), for how long (s, None = to the end) and its parameters."""

    kind: str
    start: float
    duration: float | None = None
    params: Mapping[str, Any] = field(default_factory=dict)

    def steps(self, dt: float) -> tuple[int, int | None]:
        """First faulted step and the first step after the fault (None: to the end)."""
        k0 = int(round(self.start / dt))
        return k0, None if self.duration is None else k0 + max(1, int(round(self.duration / dt)))

    def to_text(self) -> str:
        """The ``--fault`` form; ``parse_fault(f.to_text()) == f``."""
        text = f"{self.kind}@{_exact(self.start)}" + ("" if self.duration is None else f"+{_exact(self.duration)}")
        params = ",".join(f"{k}={_exact(v)}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in self.params.items() if v is not None)
        return f"{text}:{params}" if params else text

    def to_mapping(self) -> dict[str, Any]:
        """The scenario-table form; ``fault_from_mapping(f.to_mapping()) == f``."""
        out: dict[str, Any] = {"kind": self.kind, "start": self.start}
        if self.duration is not None:
            out["duration"] = self.duration
        out.update({k: v for k, v in self.params.items() if v is not None})
        return out


def _seconds(name: str, value: Any, kind: str) -> float:
    return check_number(value, f"fault {kind}: {name}", unit="s", nonnegative=True, error=FaultSpecError)


def fault_from_mapping(table: Mapping[str, Any]) -> Fault:
    """A :class:`Fault` from a scenario table ``{kind=..., start=..., duration=..., <params>}``.

    Raises
    ------
    FaultSpecError
        Unknown kind or parameter, or a value of the wrong type or range (one line).
    """
    if not isinstance(table, Mapping):
        raise FaultSpecError(f"a fault must be a table with kind and start; got {table!r}")
    items = dict(table)
    kind = items.pop("kind", None)
    if kind not in _PARAMS:
        raise FaultSpecError(f"unknown fault kind {kind!r}; choose from {list(KINDS)}")
    if "start" not in items:
        raise FaultSpecError(f"fault {kind}: start (s) is missing")
    start = _seconds("start", items.pop("start"), kind)
    duration = items.pop("duration", None)
    if duration is not None:
        duration = _seconds("duration", duration, kind)
        if duration == 0:
            raise FaultSpecError(f"fault {kind}: duration must be > 0 s, got {duration!r}")
    spec = _PARAMS[kind]
    unknown = sorted(set(items) - set(spec))
    if unknown:
        raise FaultSpecError(f"fault {kind}: unknown parameter(s) {unknown}; choose from {sorted(spec)}")
    params: dict[str, Any] = {}
    for name, (typ, default) in spec.items():
        value = items.get(name, default)
        if value is not None:
            value = _typed(kind, name, typ, value)
        params[name] = value
    _check(kind, params)
    return Fault(kind, start, duration, params)


def _typed(kind: str, name: str, typ: type, value: Any) -> Any:
    if typ is str:
        if not isinstance(value, str):
            raise FaultSpecError(f"fault {kind}: {name} must be a name, got {value!r}")
        return value
    number = check_number(value, f"fault {kind}: {name}", error=FaultSpecError)
    if typ is int:
        if number != int(number):
            raise FaultSpecError(f"fault {kind}: {name} must be an integer, got {value!r}")
        return int(number)
    return number


def _check(kind: str, p: dict[str, Any]) -> None:
    if "axle" in p and p["axle"] not in AXLES:
        raise FaultSpecError(f"fault {kind}: axle must be one of {list(AXLES)}, got {p['axle']!r}")
    if "sensor" in p and p["sensor"] not in SENSORS:
        raise FaultSpecError(f"fault {kind}: sensor must be one of {list(SENSORS)}, got {p['sensor']!r}")
    bounds = {"percent": (0.0, 100.0), "steps": (1, 10_000), "dlc": (0, 8), "ramp": (0.0, math.inf)}
    for name, (lo, hi) in bounds.items():
        if name in p and not lo <= p[name] <= hi:
            raise FaultSpecError(f"fault {kind}: {name} must be in {lo:g}..{hi:g}, got {p[name]:g}")
    if kind == "range" and p["sensor"] not in ACCEL_NAMES:
        raise FaultSpecError(f"fault range: sensor must be one of {list(ACCEL_NAMES)}, got {p['sensor']!r}")
    if kind == "noise" and p["value"] < 0:
        raise FaultSpecError(f"fault noise: value (std, m/s^2) must be >= 0, got {p['value']:g}")


def parse_fault(text: str) -> Fault:
    """``KIND@START[+DURATION][:PARAMS]`` -> :class:`Fault` (see the module docstring).

    >>> parse_fault("drop@2+0.5:30,axle=rear")
    Fault(kind='drop', start=2.0, duration=0.5, params={'percent': 30.0, 'axle': 'rear'})
    """
    head, _, tail = text.strip().partition(":")
    kind, at, when = head.partition("@")
    if not at or not kind:
        raise FaultSpecError(f"fault must be KIND@START[+DURATION][:PARAMS]; got {text!r}")
    table: dict[str, Any] = {"kind": kind.strip()}
    start, plus, duration = when.partition("+")
    table["start"] = start.strip()
    if plus:
        table["duration"] = duration.strip()
    if table["kind"] not in _PARAMS:
        raise FaultSpecError(f"unknown fault kind {table['kind']!r} in {text!r}; choose from {list(KINDS)}")
    # unknown names are left to fault_from_mapping, which names them as for a scenario table
    main = list(_PARAMS[table["kind"]])[:1]
    table.update(parse_pairs(tail, f"fault {text!r}", positional=main, error=FaultSpecError))
    return fault_from_mapping(table)


def _targets(axle: str) -> tuple[Axle, ...]:
    return {"front": (Axle.FRONT,), "rear": (Axle.REAR,), "both": (Axle.FRONT, Axle.REAR)}[axle]


def _sensor_rows(sensor: str) -> list[int]:
    return list(range(len(ACCEL_NAMES))) if sensor == "all" else [ACCEL_NAMES.index(sensor)]


def lockstep_marker(frames: list[can.Message], rear_id: int, marker: can.Message | None = None,
                    carries: Callable[[can.Message], bool] | None = None) -> list[can.Message]:
    """``frames`` plus the end-of-step marker when none of them is a ``SENS_REAR`` frame (ends a
    lock-step step): ``marker`` (a ``STEP_END`` frame, authenticated on a secured contract), or a
    remote ``SENS_REAR`` frame on the plain contract. On a secured contract a ``SENS_REAR`` that
    cannot be signed (a wrong-DLC fault: ``carries`` false) does not end the step either."""
    for m in frames:  # a plain loop: once per step
        if m.arbitration_id == rear_id and not m.is_extended_id and (carries is None or carries(m)):
            return frames
    if marker is not None:
        return [*frames, marker]
    return [*frames, can.Message(arbitration_id=rear_id, is_extended_id=False, is_remote_frame=True, dlc=0)]


class OutOfRange:
    """A ``range`` fault resolved against the contract: the frame, signal and raw value it writes.

    Parameters
    ----------
    fault : the ``range`` fault
    contract : the contract its frames are encoded against
    encode : typed frame -> :class:`can.Message` (which message carries the sensor's axle)

    Raises
    ------
    FaultSpecError
        ``value`` inside the signal's DBC range or beyond what its field carries, or a signal
        whose range is its whole field (no raw value is out of range).
    """

    def __init__(self, fault: Fault, contract: Contract, encode: Callable[[SensorFrame], can.Message]) -> None:
        sensor = fault.params["sensor"]
        self.axle = Axle.FRONT if sensor.endswith("front") else Axle.REAR
        self.message = contract.database.get_message_by_frame_id(
            encode(SensorFrame(self.axle, 0, 0.0, 0.0, 0)).arbitration_id)
        name = self.message.name
        # REQUIRED_SIGNALS: (crc, counter, body, wheel) per sensor message
        self.signal = REQUIRED_SIGNALS[name][2 if sensor.startswith("body") else 3]
        sig = self.message.get_signal_by_name(self.signal)
        lo, hi = limits(sig)
        bits = sig.length - 1 if sig.is_signed else sig.length
        field = (-(1 << bits), (1 << bits) - 1) if sig.is_signed else (0, (1 << bits) - 1)

        def physical(raw: int) -> float:
            return raw * sig.scale + sig.offset

        carried = f"its {sig.length}-bit field carries {min(map(physical, field)):g}..{max(map(physical, field)):g} m/s^2"
        value = fault.params["value"]
        if value is None:  # the field's extreme beyond max, else the one beyond min
            top, bottom = max(field, key=physical), min(field, key=physical)
            raw = top if physical(top) > hi else bottom
        else:
            raw = int(round((value - sig.offset) / sig.scale))
            if not field[0] <= raw <= field[1]:
                raise FaultSpecError(f"fault range: value {value:g} m/s^2 does not fit {self.signal}: {carried}")
        if lo <= physical(raw) <= hi:
            what = f"value {value:g} m/s^2 is" if value is not None else f"{carried}, all"
            raise FaultSpecError(f"fault range: {what} inside {self.signal}'s DBC range [{lo:g}|{hi:g}]: "
                                 f"nothing the ECU would refuse")
        self.raw = raw
        #: the value the raw field carries, m/s^2
        self.value = physical(raw)
        self.data_ids = contract.data_id_list(name)
        layout = contract.secoc(name)
        #: the bytes the E2E CRC covers: the authentic PDU (the whole frame when not secured)
        self.authentic = layout.authentic if layout is not None else contract.dlc(name)

    def apply(self, msg: can.Message) -> can.Message:
        """``msg`` (this fault's message, as encoded) with the signal's raw value replaced, E2E valid."""
        raw = self.message.decode(bytes(msg.data), decode_choices=False, scaling=False)
        raw[self.signal] = self.raw
        data = self.message.encode(raw, scaling=False, padding=False, strict=False)
        if self.data_ids is not None:
            data = protect(data[:self.authentic], self.data_ids) + data[self.authentic:]
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=len(data), data=data,
                           check=False, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


class FaultSchedule:
    """The faults of one run, applied step by step.  Pure: no bus, no clock; seeded.

    Parameters
    ----------
    faults : the faults
    dt : the step (s)
    encode : typed frame -> :class:`can.Message` (``Codec.encode``)
    seed : seeds the drop and noise draws (one generator per fault)
    contract : the contract ``encode`` encodes against, for the ``range`` faults (default: that of
        the codec whose bound method ``encode`` is)
    sensor_encoders : optional ``(front, rear)``: what ``encode`` does to the sensor frame of each axle
        (the codec's hot path for them), used by a step with no fault to do (default: ``encode``)

    Attributes
    ----------
    plain : whether the last :meth:`step` had no fault to do: its frames are the two sensor frames as
        encoded (so a lock-step step's ``SENS_REAR`` is there, :func:`lockstep_marker` adds nothing)

    Raises
    ------
    FaultSpecError
        A ``range`` fault this contract cannot carry (:class:`OutOfRange`), or one without a contract.
    """

    def __init__(self, faults: Sequence[Fault], dt: float, encode: Callable[[SensorFrame], can.Message],
                 seed: int = 0, contract: Contract | None = None,
                 sensor_encoders: tuple[Callable[[SensorFrame], can.Message], Callable[[SensorFrame], can.Message]]
                 | None = None) -> None:
        self.faults = list(faults)
        self._sensor_encoders = (encode, encode) if sensor_encoders is None else tuple(sensor_encoders)
        self.plain = False
        if contract is None:
            contract = getattr(getattr(encode, "__self__", None), "contract", None)
        if contract is None and any(f.kind == "range" for f in self.faults):
            raise FaultSpecError("fault range: the schedule needs the contract its frames are encoded against")
        self._range = {i: OutOfRange(f, contract, encode) for i, f in enumerate(self.faults) if f.kind == "range"}
        self.dt = dt
        self.encode = encode
        self.windows = [f.steps(dt) for f in self.faults]
        self._rng = [np.random.default_rng([seed, i]) for i in range(len(self.faults))]
        self._last_sent = np.zeros(len(ACCEL_NAMES))  # readings of the previous step, after faults
        self._stuck: dict[int, np.ndarray] = {}
        self._frozen: dict[tuple[int, Axle], int] = {}
        self._prev: dict[Axle, can.Message] = {}
        #: the frames of the last step without a fault, (front, rear), not yet in _prev (None: none)
        self._prev_plain: tuple[can.Message, can.Message] | None = None
        self._queues: dict[int, dict[Axle, deque[can.Message]]] = {}

    def active(self, k: int) -> list[int]:
        """Indices of the faults active at step ``k``."""
        return [i for i, (k0, k1) in enumerate(self.windows) if k >= k0 and (k1 is None or k < k1)]

    def silent(self, k: int) -> bool:
        """True when no sensor frame (also no ride height) goes out at step ``k``."""
        return any(self.faults[i].kind == "silent" for i in self.active(k))

    # ------------------------------------------------------------------ values
    def values(self, k: int, accel: np.ndarray) -> np.ndarray:
        """The readings ``[body_f, body_r, wheel_f, wheel_r]`` (m/s^2) the sensors report at step ``k``."""
        out = np.array(accel, dtype=float)
        active = self.active(k)
        for i in active:
            f = self.faults[i]
            rows = _sensor_rows(f.params.get("sensor", "all"))
            if f.kind == "bias":
                k0 = self.windows[i][0]
                ramp = f.params["ramp"]
                scale = 1.0 if ramp <= 0 else min(1.0, (k - k0 + 1) * self.dt / ramp)
                out[rows] += f.params["value"] * scale
            elif f.kind == "noise":
                out[rows] += f.params["value"] * self._rng[i].standard_normal(len(rows))
        for i in active:  # a stuck sensor overrides everything else on it
            f = self.faults[i]
            if f.kind == "stuck":
                rows = _sensor_rows(f.params["sensor"])
                if i not in self._stuck:
                    v = f.params["value"]
                    self._stuck[i] = self._last_sent[rows].copy() if v is None else np.full(len(rows), v)
                out[rows] = self._stuck[i]
        for i in list(self._stuck):
            if i not in active:
                del self._stuck[i]
        self._last_sent = out.copy()
        return out

    # ------------------------------------------------------------------ frames
    def frames(self, k: int, accel: np.ndarray) -> list[can.Message]:
        """The sensor frames to send at step ``k`` from the readings ``accel`` (after :meth:`values`)."""
        active = self.active(k)
        kinds = {self.faults[i].kind for i in active}
        out: list[can.Message] = []
        if self._prev_plain is not None:  # what the steps without a fault sent last (step() leaves it here)
            self._prev[Axle.FRONT], self._prev[Axle.REAR] = self._prev_plain
            self._prev_plain = None
        for axle, body, wheel in ((Axle.FRONT, accel[0], accel[2]), (Axle.REAR, accel[1], accel[3])):
            counter = k & 0xF
            for i in active:
                f = self.faults[i]
                if f.kind == "counter" and axle in _targets(f.params["axle"]):
                    counter = self._frozen.setdefault((i, axle), (self.windows[i][0] - 1) & 0xF)
            # stamped with the step it was sampled at: a delayed frame keeps it (on the secured contract)
            msg: can.Message | None = self.encode(SensorFrame(axle, counter, float(body), float(wheel), k))
            for i in active:
                if i in self._range and self._range[i].axle is axle:
                    msg = self._range[i].apply(msg)  # the reading itself, before any fault on the frame
            fresh = msg
            for i in active:
                f = self.faults[i]
                if f.kind not in _ON_FRAMES or axle not in _targets(f.params["axle"]):
                    continue
                msg = self._frame_fault(i, f, k, axle, msg)
            self._prev[axle] = msg if msg is not None and "repeat" in kinds else fresh
            if msg is not None:
                out.append(msg)
        for key in [key for key in self._frozen if key[0] not in active]:
            del self._frozen[key]
        for i in [i for i in self._queues if i not in active]:
            del self._queues[i]  # the delay is over: what is still queued is stale, dropped
        if "silent" in kinds:
            out = []
        return out

    def _frame_fault(self, i: int, f: Fault, k: int, axle: Axle, msg: can.Message | None) -> can.Message | None:
        if msg is None:
            return None
        kind = f.kind
        if kind == "repeat":
            return self._prev.get(axle, msg)
        if kind == "delay":
            q = self._queues.setdefault(i, {}).setdefault(axle, deque())
            q.append(msg)
            return q.popleft() if len(q) > f.params["steps"] else None
        if kind == "drop":
            return None if self._rng[i].random() * 100.0 < f.params["percent"] else msg
        data = bytearray(msg.data)
        if kind == "crc":
            if not data:  # a frame already cut to no bytes (a dlc fault before it) has no CRC to break
                return msg
            data[0] ^= 0xFF
        elif kind == "dlc":
            n = f.params["dlc"]
            data = data[:n] + bytes(max(0, n - len(data)))
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, dlc=len(data), data=bytes(data),
                           check=False, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)

    def step(self, k: int, accel: np.ndarray) -> list[can.Message]:
        """:meth:`values` then :meth:`frames`: what the plant sends at step ``k``.

        A step with no fault active and nothing left over from one (a stuck value, a frozen counter,
        a delay's queue: the first step after a fault clears those the long way) only encodes the
        two frames: the same readings and frames as the long way, at a fraction of its cost."""
        if self.faults and (self._stuck or self._frozen or self._queues or self.active(k)):
            self.plain = False
            return self.frames(k, self.values(k, accel))
        self.plain = True
        out = np.array(accel, dtype=float)
        self._last_sent = out
        body_f, body_r, wheel_f, wheel_r = out.tolist()
        (enc_front, enc_rear), counter = self._sensor_encoders, k & 0xF
        front = enc_front(SensorFrame(Axle.FRONT, counter, body_f, wheel_f, k))
        rear = enc_rear(SensorFrame(Axle.REAR, counter, body_r, wheel_r, k))
        self._prev_plain = (front, rear)  # the previous frames of a repeat fault, put in _prev when one needs them
        return [front, rear]

    def describe(self) -> list[dict[str, Any]]:
        """The faults with their step windows, for the plant's report (a ``range`` fault's
        ``value`` is the one its raw field carries, with the signal and that raw value)."""
        out = []
        for i, (f, (k0, k1)) in enumerate(zip(self.faults, self.windows)):
            params = dict(f.params)
            if i in self._range:
                r = self._range[i]
                params.update(value=r.value, signal=r.signal, raw=r.raw)
            out.append({"kind": f.kind, "spec": f.to_text(), "start_s": f.start, "duration_s": f.duration,
                        "start_step": k0, "end_step": k1, "params": params})
        return out


def _holding(step: np.ndarray, a: int, b: float) -> tuple[np.ndarray, np.ndarray]:
    """The entries in force over steps ``a .. b-1`` (``step`` nondecreasing) and the step from which
    each counts there: those starting in the range, and the one before when none starts at ``a``
    (it still holds at ``a``; not when the run ended before ``a``)."""
    lo, hi = np.searchsorted(step, [a, b])
    idx, at = np.arange(lo, hi), step[lo:hi]
    if 0 < lo < len(step) and step[lo] > a:
        idx, at = np.r_[lo - 1, idx], np.r_[a, at]
    return idx, at


def fault_outcomes(injected: Sequence[Mapping[str, Any]], step: np.ndarray, flags: np.ndarray, modes: np.ndarray,
                   dt: float, grace: int = 3) -> list[dict[str, Any]]:
    """Each injected fault against the ECU's fault flags and mode over the run.

    Parameters
    ----------
    injected : :meth:`FaultSchedule.describe` of the plant
    step : plant step each entry answered, nondecreasing (same length as ``flags`` and ``modes``)
    flags, modes : the ECU's fault flags and mode, each entry holding until the next one: one entry
        per cycle (the ECU's records), or only the changes (its detection log), or changes then
        records (:func:`hil_suspension.bench.report.flag_history`)
    grace : cycles after the fault's end still attributed to it (the E2E relock after a delay, say)

    Detected: the first cycle from the fault's first step with any fault flag set;
    fallback: the ECU was in passive fallback in the window; recovered: the first
    ACTIVE cycle after the fault's end, following that fallback.  A state that began
    before a step with no entry of its own still holds there (counted from that step).
    """
    step, flags, modes = np.asarray(step), np.asarray(flags), np.asarray(modes)
    out = []
    for f in injected:
        k0, k1 = f["start_step"], f["end_step"]
        idx, at = _holding(step, k0, np.inf if k1 is None else k1 + grace)
        hit = np.flatnonzero(flags[idx] != 0)
        fell = np.flatnonzero(modes[idx] == EcuMode.PASSIVE_FALLBACK)
        row: dict[str, Any] = {"kind": f["kind"], "spec": f["spec"], "injected_s": k0 * dt,
                               "detected_s": None, "cycles_to_detection": None, "flags": [],
                               "fallback": bool(fell.size), "fallback_s": None, "recovered_s": None}
        if hit.size:
            j = hit[0]
            row["detected_s"] = float(at[j] * dt)
            row["cycles_to_detection"] = int(at[j] - k0 + 1)
            row["flags"] = [fl.name for fl in FaultFlag if fl and int(flags[idx[j]]) & fl]
        if fell.size:
            fell_at = at[fell[0]]
            row["fallback_s"] = float(fell_at * dt)
            if k1 is not None:
                back_idx, back_at = _holding(step, max(k1, fell_at), np.inf)
                back = np.flatnonzero(modes[back_idx] == EcuMode.ACTIVE)
                if back.size:
                    row["recovered_s"] = float(back_at[back[0]] * dt)
        out.append(row)
    return out


def format_fault(fault: Fault) -> str:
    """The ``--fault`` text of ``fault`` (:meth:`Fault.to_text`)."""
    return fault.to_text()
