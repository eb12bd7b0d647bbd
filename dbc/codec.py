"""The typed codec around ``suspension.dbc``: :class:`Codec` (frames <-> CAN) on a :class:`~.contract.Contract`.

The DBC is the only source of IDs, DLCs, layout, scaling, ranges, senders,
receivers, cycle times and E2E DataIDs; this module only binds the typed
frames of :mod:`dbc.frames` to DBC message and signal *names* and refuses a DBC
that lacks any of them.

>>> from hil_suspension.dbc import Codec, SensorFrame, Axle
>>> codec = Codec()
>>> msg = codec.encode(SensorFrame(Axle.FRONT, counter=3, body_accel=1.0, wheel_accel=-2.0))
>>> hex(msg.arbitration_id), msg.dlc, msg.is_fd        # the secured contract: CAN FD, 12 bytes
('0x100', 12, True)
>>> d = codec.decode(msg)
>>> d.frame.body_accel, d.crc_ok
(1.0, True)
"""

from __future__ import annotations

import operator
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from .compiled import CompiledMessage, Fragment, compile_checked, frozen_constructor, splice
from .e2e import COUNTER_MODULO, crc8h2f_function, crc8h2f_source, crc8h2f_with_id
from .errors import FrameError, FrameValueError, LengthError, UnknownFrameError
from .frames import (
    Axle,
    CommandFrame,
    Frame,
    HeightFrame,
    SensorFrame,
    StatusFrame,
    StepEndFrame,
    TruthFrame,
)
from .bindings import (
    REQUIRED_SIGNALS as _REQUIRED_SIGNALS,
    Binding as _Binding,
    command_binding as _command_binding,
    height_binding as _height_binding,
    limits as _limits,
    sensor_binding as _sensor_binding,
    stamp_modulo as _stamp_modulo,
    status_binding as _status_binding,
    step_end_binding as _step_end_binding,
    truth_binding as _truth_binding,
)
from .contract import Contract
from .values import one_line as _one_line
from .wire import MESSAGE_NS, data_frame, message_lines

__all__ = ["Codec", "Decoded", "data_frame"]

_BUFFERS = frozenset({bytes, bytearray})  # payload types a compiled decoder reads as they are


def _crc(data: bytes | bytearray, data_id: int, end: int) -> int:
    """:func:`~.e2e.crc8h2f_with_id` over ``data[1:end]`` (``end`` within ``data``), unrolled where it can be."""
    return crc8h2f_function(end)(data, data_id) if end >= 2 else crc8h2f_with_id(data, data_id, end)


@dataclass(frozen=True, slots=True)
class Decoded:
    """Result of :meth:`Codec.decode`.

    Attributes
    ----------
    frame
        The typed frame, values in SI units as on the wire (after quantisation).
    crc_ok
        True when the E2E Profile 2 CRC matches; always True for unprotected frames.
        A frame with ``crc_ok False`` must not be used (feed ``E2EReceiver.check``).
    protected
        True when the message is E2E protected (its frame has a ``counter``).
    in_range
        True when every signal lies inside its DBC ``[min|max]``.
    """

    frame: Frame
    crc_ok: bool
    protected: bool
    in_range: bool


class Codec:
    """Typed frames <-> :class:`can.Message`, saturating, quantising and E2E-protecting as the DBC says.

    Parameters
    ----------
    contract
        The contract to encode against; the packaged DBC when None.
    compiled
        Encode and decode through codecs compiled from the DBC's signal objects
        (:mod:`~hil_suspension.dbc.compiled`, self-tested against cantools here; identical payloads and
        values); ``False`` keeps cantools' generic codec for every message (the reference).

    Attributes
    ----------
    saturated : collections.Counter
        Per DBC signal name, how many encoded values were clipped to the
        signal's ``[min|max]`` (the way a sensor or a DAC saturates).
    """

    def __init__(self, contract: Contract | None = None, compiled: bool = True) -> None:
        self.contract = contract if contract is not None else Contract.load()
        self.saturated: Counter[str] = Counter()
        sens = {a: _sensor_binding(self.contract, a) for a in Axle}
        truth = {a: _truth_binding(self.contract, a) for a in Axle}
        height = _height_binding(self.contract)
        command = _command_binding(self.contract)
        status = _status_binding(self.contract)
        step_end = _step_end_binding(self.contract) if "STEP_END" in self.contract.message_names else None
        self._route: dict[type, Callable[[Any], _Binding]] = {
            SensorFrame: lambda f: sens[f.axle],
            TruthFrame: lambda f: truth[f.axle],
            HeightFrame: lambda f: height,
            CommandFrame: lambda f: command,
            StatusFrame: lambda f: status,
        }
        bindings = [*sens.values(), *truth.values(), height, command, status]
        if step_end is not None:
            self._route[StepEndFrame] = lambda f: step_end
            bindings.append(step_end)
        self._by_id: dict[int, _Binding] = {b.frame_id: b for b in bindings}
        self._sensor = sens
        self._known_ids = ", ".join(f"0x{i:03X}" for i in sorted(self._by_id))
        #: per bound message name, its compiled codec (absent: cantools codes it)
        self._compiled: dict[str, CompiledMessage] = {}
        if compiled:
            for b in bindings:
                names = {s.name for s in b.msg.signals}  # the CRC and the SecOC trailer: 0 when encoded
                zeros = ([n for n in (f"{b.name}_CRC", *b.trailer) if n in names]
                         if b is command or b in sens.values() else [])
                c = compile_checked(b.msg, self.contract.source, [*b.counters, *(sig for sig, _, _ in b.limits)],
                                    {sig: (lo, hi) for sig, lo, hi in b.limits}, zeros)
                if c is not None:
                    self._compiled[b.name] = c
        #: frame type -> its encoder for the usual case (the generic path for everything else)
        self._fast_enc: dict[type, Callable[[Any], can.Message | None]] = {}
        if command.name in self._compiled:
            self._fast_enc[CommandFrame] = self._command_encoder(command, self._compiled[command.name])

    @staticmethod
    def _command_encoder(b: _Binding, c: CompiledMessage) -> Callable[[CommandFrame], can.Message | None]:
        """:meth:`encode` of a command whose counters are ints in 0..15 and forces floats inside their
        range (nothing to saturate, count or refuse); ``None`` for any other, which :meth:`encode` judges.
        One generated function: the checks, the compiled codec's packing (its
        :attr:`~.compiled.CompiledMessage.pack_fragment`), the E2E CRC and the message."""
        crc, cnt, sens, front, rear = _REQUIRED_SIGNALS[b.name]
        (_, lo_f, hi_f), (_, lo_r, hi_r) = (next(t for t in b.limits if t[0] == n) for n in (front, rear))
        ids, authentic, frame_id, is_fd, trailer = b.ids, b.authentic, b.frame_id, b.is_fd, b.trailer
        frag = c.pack_fragment
        if frag is None or c.args != (cnt, sens, front, rear):  # the others are not all 0: the values by name
            encode = c.encode

            def enc(f: CommandFrame) -> can.Message | None:
                n, e, u0, u1 = f.counter, f.sensor_counter, f.force_front, f.force_rear
                if (type(n) is not int or type(e) is not int or type(u0) is not float or type(u1) is not float
                        or not (0 <= n < COUNTER_MODULO and 0 <= e < COUNTER_MODULO and lo_f <= u0 <= hi_f
                                and lo_r <= u1 <= hi_r)):
                    return None
                payload = encode({crc: 0, cnt: n, sens: e, front: u0, rear: u1, **trailer})
                if payload is None:
                    return None
                data = bytearray(payload)
                if ids is not None:
                    data[0] = crc8h2f_with_id(data, ids[data[1] & 0x0F], authentic)
                return data_frame(frame_id, data, is_fd)

            return enc
        a_n, a_e, a_f, a_r = frag.inputs
        ns = {**frag.ns, "_x_lo_f": lo_f, "_x_hi_f": hi_f, "_x_lo_r": lo_r, "_x_hi_r": hi_r, "_x_mod": COUNTER_MODULO,
              "_x_ids": ids, "_x_frame_id": frame_id, "_x_fd": is_fd, "_x_crc": crc8h2f_with_id, **MESSAGE_NS}
        if ids is None:
            crc_line = []
        elif authentic >= 2:
            expr, crc_ns = crc8h2f_source(authentic, "payload", "_x_ids[payload[1] & 0x0F]")
            ns.update(crc_ns)
            crc_line = [f"    data[0] = {expr}"]
        else:
            crc_line = [f"    data[0] = _x_crc(data, _x_ids[data[1] & 0x0F], {authentic})"]
        lines = [f"    {a_n}, {a_e}, {a_f}, {a_r} = f.counter, f.sensor_counter, f.force_front, f.force_rear",
                 f"    if (type({a_n}) is not int or type({a_e}) is not int or type({a_f}) is not float"
                 f" or type({a_r}) is not float or not (0 <= {a_n} < _x_mod and 0 <= {a_e} < _x_mod"
                 f" and _x_lo_f <= {a_f} <= _x_hi_f and _x_lo_r <= {a_r} <= _x_hi_r)):",
                 "        return None",
                 # the counters are ints here: the identity conversion's round() gives them back as they are
                 f"    r{a_n[1:]}, r{a_e[1:]} = {a_n}, {a_e}",
                 *(line for line in frag.lines if line not in (f"    r{a_n[1:]} = round({a_n})", f"    r{a_e[1:]} = round({a_e})")),
                 f"    payload = ({frag.results[0]}).to_bytes({c.length}, 'little')",
                 "    data = bytearray(payload)",
                 *crc_line,
                 *message_lines("_x_frame_id", "data", "_x_fd", str(c.length), "_x_fd"),  # data_frame, inline
                 "    return msg"]
        return splice("enc", "f", lines, ns, f"command encoder of {b.name}")

    def sensor_encoder(self, axle: Axle) -> Callable[[SensorFrame], can.Message]:
        """:meth:`encode` of the sensor frame of ``axle``, for the plant's hot path: a frame whose counter
        is an int in 0..15, accelerations floats inside their DBC range and stamp an int (or None on a
        contract without one) goes through the compiled codec's positional encoder; any other (to
        saturate, count or refuse) through :meth:`encode` itself. The same frames as :meth:`encode`."""
        b = self._sensor[axle]
        c = self._compiled.get(b.name)
        _, cnt, body, wheel = _REQUIRED_SIGNALS[b.name]
        modulo = _stamp_modulo(self.contract)
        stamped = modulo is not None
        if (c is None or c.encode_numbers is None or (b.ids is not None and b.authentic < 2)
                or c.args != ((cnt, body, wheel, f"{b.name}_STAMP") if stamped else (cnt, body, wheel))):
            return self.encode
        (lo_b, hi_b), (lo_w, hi_w) = (next((lo, hi) for sig, lo, hi in b.limits if sig == n) for n in (body, wheel))
        encode_numbers, ids, frame_id, is_fd, slow = c.encode_numbers, b.ids, b.frame_id, b.is_fd, self.encode
        crc_of = crc8h2f_function(b.authentic) if ids is not None else None

        def enc(f: SensorFrame) -> can.Message:
            n, a, w, s = f.counter, f.body_accel, f.wheel_accel, f.stamp
            if (type(n) is not int or type(a) is not float or type(w) is not float
                    or not (0 <= n < COUNTER_MODULO and lo_b <= a <= hi_b and lo_w <= w <= hi_w)
                    or (stamped and type(s) is not int)):
                return slow(f)
            payload = encode_numbers(n, a, w, s % modulo) if stamped else encode_numbers(n, a, w)
            if payload is None:
                return slow(f)
            data = bytearray(payload)
            if crc_of is not None:
                data[0] = crc_of(payload, ids[payload[1] & 0x0F])
            return data_frame(frame_id, data, is_fd)

        return enc

    def command_decoder(self) -> Callable[[can.Message], tuple[CommandFrame, bool, bool] | None] | None:
        """A decoder of ``ACT_CMD`` alone, for the plant's hot path: ``dec(msg)`` of a frame on its ID gives
        ``(frame, crc_ok, in_range)`` as :meth:`decode` would, or ``None`` for a frame :meth:`decode` must
        judge (another format or length: it raises what it raises); ``None`` when it is not compiled."""
        b = self._by_id[self.contract.frame_id("ACT_CMD")]
        c = self._compiled.get(b.name)
        _, cnt, sens, front, rear = _REQUIRED_SIGNALS[b.name]
        if (c is None or c.unpack is None or [*b.counters, *(sig for sig, _, _ in b.limits)] != [cnt, sens, front, rear]
                or (b.ids is not None and b.authentic < 2)):
            return None
        unpack, ids, dlc, is_fd = c.unpack, b.ids, b.dlc, b.is_fd
        crc_of = crc8h2f_function(b.authentic) if ids is not None else None
        command_frame = frozen_constructor(CommandFrame)

        def dec(msg: can.Message) -> tuple[CommandFrame, bool, bool] | None:
            data = msg.data
            if (msg.is_fd is not is_fd or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                    or type(data) not in _BUFFERS or len(data) != dlc or msg.dlc != dlc):
                return None
            n, e, u0, u1, in_range = unpack(data)
            return (command_frame(n, e, u0, u1), crc_of is None or data[0] == crc_of(data, ids[data[1] & 0x0F]),
                    in_range)

        return dec

    def sensor_reader(self, axle: Axle) -> Callable[[can.Message], tuple | None] | None:
        """A reader of the sensor frame of ``axle`` alone, for the ECU's hot path: ``read(msg)`` gives
        ``(counter, body_accel, wheel_accel, stamp, crc_ok, in_range)``, the fields of what :meth:`decode`
        would give (its frame's, ``crc_ok``, ``in_range``) without making the frame, or ``None`` for a
        frame :meth:`decode` must judge (another kind, format or length: it raises what it raises);
        ``None`` when the message is not compiled."""
        frag = self.sensor_fragment(axle)
        if frag is None:
            return None
        return splice("read", "msg", [*frag.lines, f"    return {', '.join(frag.results)}"], dict(frag.ns),
                      f"sensor reader of {self._sensor[axle].name}")

    def sensor_fragment(self, axle: Axle) -> Fragment | None:
        """:meth:`sensor_reader`'s body as a :class:`~.compiled.Fragment` (input ``msg``, its six results),
        for a receiver that splices what it does with them into the same function (one call less); ``None``
        when the message is not compiled."""
        b = self._sensor[axle]
        c = self._compiled.get(b.name)
        _, cnt, body, wheel = _REQUIRED_SIGNALS[b.name]
        stamp = f"{b.name}_STAMP"
        order = [*b.counters, *(sig for sig, _, _ in b.limits)]
        stamped = order == [cnt, body, wheel, stamp]
        if c is None or c.unpack_fragment is None or not (stamped or order == [cnt, body, wheel]):
            return None
        ids, authentic, dlc, is_fd = b.ids, b.authentic, b.dlc, b.is_fd
        frag = c.unpack_fragment
        ns = {**frag.ns, "_x_fd": is_fd, "_x_buffers": _BUFFERS, "_x_dlc": dlc, "_x_ids": ids, "_x_crc": crc8h2f_with_id,
              "_x_sna": _stamp_modulo(self.contract)}  # the stamp's SNA (no stamp) is its wrap
        if ids is None:
            crc_ok = "True"
        elif authentic >= 2:
            crc_ok, crc_ns = crc8h2f_source(authentic, "data", "_x_ids[data[1] & 0x0F]")
            ns.update(crc_ns)
            crc_ok = f"data[0] == {crc_ok}"
        else:
            crc_ok = f"data[0] == _x_crc(data, _x_ids[data[1] & 0x0F], {authentic})"
        n, a_body, a_wheel, *rest = frag.results
        stamp_lines = [f"    stamp = {rest[0]}", "    if type(stamp) is not int:", "        stamp = int(stamp)",
                       "    if stamp == _x_sna:", "        stamp = None"] if stamped else ["    stamp = None"]
        # "is not _x_fd": an is_fd that is not a bool goes to decode too, which judges it the same
        lines = ["    data = msg.data",
                 "    if (msg.is_fd is not _x_fd or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame",
                 "            or type(data) not in _x_buffers or len(data) != _x_dlc or msg.dlc != _x_dlc):",
                 "        return None",
                 *frag.lines, *stamp_lines]
        return Fragment(("msg",), tuple(lines), (n, a_body, a_wheel, "stamp", crc_ok, rest[-1]), ns)

    def sensor_decoder(self, axle: Axle) -> Callable[[can.Message], tuple[SensorFrame, bool, bool] | None] | None:
        """:meth:`sensor_reader` with the frame made: ``dec(msg)`` gives ``(frame, crc_ok, in_range)`` as
        :meth:`decode` would, or ``None`` for a frame :meth:`decode` must judge; ``None`` when the
        message is not compiled."""
        read = self.sensor_reader(axle)
        if read is None:
            return None
        sensor_frame = frozen_constructor(SensorFrame)

        def dec(msg: can.Message) -> tuple[SensorFrame, bool, bool] | None:
            got = read(msg)
            if got is None:
                return None
            n, a_body, a_wheel, s, crc_ok, in_range = got
            return sensor_frame(axle, n, a_body, a_wheel, s), crc_ok, in_range

        return dec

    @property
    def compiled_messages(self) -> tuple[str, ...]:
        """The messages coded by compiled codecs (the rest by cantools)."""
        return tuple(self._compiled)

    def message_name(self, frame: Frame) -> str:
        """DBC message name a typed frame is sent as, e.g. ``'SENS_FRONT'``."""
        return self._binding(frame).name

    def _binding(self, frame: Frame) -> _Binding:
        route = self._route.get(type(frame))
        if route is None:
            raise FrameValueError(f"cannot encode {type(frame).__name__}; expected one of {[t.__name__ for t in self._route]}")
        return route(frame)

    def encode(self, frame: Frame) -> can.Message:
        """Encode a typed frame into a data frame with an 11-bit ID (CAN FD where the DBC says so;
        a secured message's SecOC trailer is left 0 here, the node's :class:`~hil_suspension.dbc.guard.SecOcGuard`
        signs it just before sending).

        Physical values outside the DBC range are saturated to the limit and
        counted in :attr:`saturated`; values are then quantised (rounded) by the
        DBC scaling. For E2E protected messages the frame's ``counter`` goes into
        the alive counter and the Profile 2 CRC into byte 0.

        Raises
        ------
        FrameValueError
            A value is NaN, or a counter is not an integer in 0..15.
        """
        fast = self._fast_enc.get(type(frame))
        if fast is not None and (msg := fast(frame)) is not None:
            return msg
        b = self._binding(frame)
        values = b.to_values(frame)
        values.update(b.trailer)
        for sig in b.counters:
            c = values[sig]
            try:
                c = operator.index(c)
            except TypeError:
                raise FrameValueError(f"{b.name}.{sig} must be an integer 0..15; got {c!r}") from None
            if not 0 <= c < COUNTER_MODULO:
                raise FrameValueError(f"{b.name}.{sig} must be an integer 0..15; got {c!r}")
            values[sig] = c
        saturated = self.saturated
        for sig, lo, hi in b.limits:
            v = values[sig]
            if v < lo:
                values[sig] = lo
                saturated[sig] += 1
            elif v > hi:
                values[sig] = hi
                saturated[sig] += 1
            elif v != v:
                raise FrameValueError(f"{b.name}.{sig} must be a number; got {v!r}")
        c = self._compiled.get(b.name)
        data = c.encode(values) if c is not None else None
        if data is None:  # not compiled, or a value only cantools may judge
            data = b.msg.encode(values, scaling=True, padding=False, strict=False)
        data = bytearray(data)
        if b.ids is not None:
            data[0] = _crc(data, b.ids[data[1] & 0x0F], b.authentic)
        return data_frame(b.frame_id, data, b.is_fd)

    def decode(self, msg: can.Message) -> Decoded:
        """Decode a received CAN frame into a :class:`Decoded` (frame, crc_ok, protected, in_range).

        Never raises anything but :class:`FrameError`, whatever the ID and payload.

        Raises
        ------
        UnknownFrameError
            ``reason='unknown_id'``: extended, remote or error frame, or an ID not in the DBC.
        LengthError
            ``reason='bad_length'``: DLC differs from the DBC.
        FrameValueError
            ``reason='bad_value'``: a field has no typed value (an ``ECU_MODE`` outside the ``VAL_`` table).
        FrameError
            ``reason='malformed'``: cantools could not decode the payload.
        """
        frame_id = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            kind = "error" if msg.is_error_frame else "remote" if msg.is_remote_frame else "extended-ID"
            raise UnknownFrameError(f"unexpected {kind} frame 0x{frame_id:X}; expected 11-bit data frames {self._known_ids}")
        b = self._by_id.get(frame_id)
        if b is None:
            raise UnknownFrameError(f"unknown frame ID 0x{frame_id:03X}; expected one of {self._known_ids}")
        data = bytes(msg.data) if msg.data is not None else b""
        if bool(msg.is_fd) != b.is_fd:
            fmt = "CAN FD" if b.is_fd else "classical CAN"
            raise FrameError(f"{b.name} (0x{frame_id:03X}) is a {fmt} frame; got a{' CAN FD' if msg.is_fd else ' classical'} "
                             f"frame", "wrong_format")
        if len(data) != b.dlc or msg.dlc != b.dlc:
            raise LengthError(f"{b.name} (0x{frame_id:03X}) expects DLC {b.dlc}; got DLC {msg.dlc} with {len(data)} bytes")
        c = self._compiled.get(b.name)
        if c is not None:
            values, in_range = c.decode(data)
        else:
            try:
                values = b.msg.decode_simple(data, decode_choices=False, scaling=True)
            except Exception as exc:  # cantools raises DecodeError, ValueError, ...
                raise FrameError(f"cannot decode {b.name}: {_one_line(exc)}", "malformed") from exc
            in_range = True
            for sig, lo, hi in b.limits:
                v = values[sig]
                if v < lo or v > hi:
                    in_range = False
                    break
        ids = b.ids
        crc_ok = ids is None or data[0] == _crc(data, ids[data[1] & 0x0F], b.authentic)
        try:
            frame = b.from_values(values)
        except ValueError as exc:
            raise FrameValueError(f"cannot decode {b.name}: {_one_line(exc)}") from exc
        return Decoded(frame, crc_ok, ids is not None, in_range)
