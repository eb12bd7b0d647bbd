"""Classical CAN (2.0A/2.0B) frame lengths in bits: worst-case and exact bit stuffing, bus load.

Pure: integers and bytes in, integers and floats out; no clock, no I/O.

Every length here **includes the 3-bit interframe space** (intermission), as in Davis, Burns,
Bril and Lukkien (2007), *Controller Area Network (CAN) schedulability analysis: refuted,
revisited and revised*, eq. (1), and as can-utils' ``canframelen.c`` counts it. A frame of
``n`` data bytes has, unstuffed, ``g + 8n + 13`` bits, with ``g = 34`` (standard 11-bit ID)
or ``54`` (extended 29-bit ID) bits subject to stuffing (SOF, arbitration, control, data,
CRC sequence) and 13 bits that are not (CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 IFS).

Worst case (a stuff bit after the first 5 bits, then after every 4)::

    standard: 47 + 8n + floor((34 + 8n - 1) / 4)   = 55 + 10n for n = 0..8
    extended: 67 + 8n + floor((54 + 8n - 1) / 4)   = 80 + 10n for n = 0..8

Exact: the real bit stream (SOF, ID, RTR, IDE, r0, DLC, data, CRC-15; extended: SOF, base ID,
SRR, IDE, ID extension, RTR, r1, r0, DLC, data, CRC-15) is built and stuffed: after five
equal bits a complementary bit is inserted, which itself starts the next run; a stuff bit
after the last CRC bit counts. This is can-utils' ``CFL_EXACT`` (``canbusload -e``) for data
frames, bit for bit. One difference: for a **remote** frame ISO 11898-1 sends no data field,
and so does this module; can-utils 2020.11 counts DLC data bytes for remote frames too.

>>> worst_case_bits(8), worst_case_bits(0), worst_case_bits(8, extended=True)
(135, 55, 160)
>>> exact_bits(0x100, bytes(6)) <= worst_case_bits(6)
True
>>> round(transmission_time_ns(135, 500_000))
270000
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal, Protocol

from .errors import RuntimeConfigError

__all__ = [
    "STUFFED_OVERHEAD_STD",
    "STUFFED_OVERHEAD_EXT",
    "TAIL_BITS",
    "Stuffing",
    "unstuffed_bits",
    "worst_case_bits",
    "crc15",
    "frame_bitstream",
    "stuff",
    "count_stuff_bits",
    "exact_bits",
    "frame_bits",
    "message_bits",
    "transmission_time_ns",
    "MessageLoad",
    "ScheduleLoad",
    "schedule_load",
    "check_schedule_fits",
    "bus_load_report",
    "format_bus_load",
]

#: bits subject to stuffing besides the data field: SOF, arbitration, control, CRC sequence
STUFFED_OVERHEAD_STD = 34
STUFFED_OVERHEAD_EXT = 54
#: bits never stuffed: CRC delimiter, ACK slot, ACK delimiter, 7 EOF, 3 IFS
TAIL_BITS = 13

_CRC15_POLY = 0x4599  # x^15 + x^14 + x^10 + x^8 + x^7 + x^4 + x^3 + 1
_STD_MAX, _EXT_MAX = 0x7FF, 0x1FFFFFFF

Stuffing = Literal["worst", "exact"]


def _check(dlc: int, extended: bool, arbitration_id: int | None = None) -> None:
    if not 0 <= int(dlc) <= 8:
        raise RuntimeConfigError(f"classical CAN carries 0..8 data bytes; got {dlc}")
    if arbitration_id is not None:
        limit = _EXT_MAX if extended else _STD_MAX
        if not 0 <= int(arbitration_id) <= limit:
            kind = "29-bit" if extended else "11-bit"
            raise RuntimeConfigError(f"CAN ID 0x{arbitration_id:X} does not fit in {kind}")


def unstuffed_bits(n_data: int, extended: bool = False) -> int:
    """Frame length without stuff bits, IFS included: ``47 + 8n`` or ``67 + 8n``."""
    _check(n_data, extended)
    return (STUFFED_OVERHEAD_EXT if extended else STUFFED_OVERHEAD_STD) + 8 * n_data + TAIL_BITS


def worst_case_bits(n_data: int, extended: bool = False) -> int:
    """Longest possible frame of ``n_data`` bytes, IFS included (Davis et al. 2007, eq. 1).

    ``g + 8n + 13 + floor((g + 8n - 1) / 4)``, ``g`` = 34 (standard) or 54 (extended).
    Pass ``n_data = 0`` for a remote frame.
    """
    _check(n_data, extended)
    g = STUFFED_OVERHEAD_EXT if extended else STUFFED_OVERHEAD_STD
    return g + 8 * n_data + TAIL_BITS + (g + 8 * n_data - 1) // 4


def crc15(bits: Iterable[int]) -> int:
    """CAN CRC-15 (polynomial 0x4599, initial value 0, no reflection, no final XOR) of a bit sequence."""
    crc = 0
    for b in bits:
        feedback = ((crc >> 14) & 1) ^ (b & 1)
        crc = (crc << 1) & 0x7FFF
        if feedback:
            crc ^= _CRC15_POLY
    return crc


def _bits(value: int, width: int) -> list[int]:
    return [(value >> i) & 1 for i in range(width - 1, -1, -1)]


def frame_bitstream(
    arbitration_id: int,
    data: bytes | Sequence[int] = b"",
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> list[int]:
    """The bits of a frame that are subject to stuffing, in wire order, before stuffing.

    SOF, arbitration field, control field, data field (none for a remote frame), CRC-15.
    ``dlc`` defaults to ``len(data)``; a remote frame sends its DLC but no data.
    """
    data = bytes(data)
    n = len(data) if dlc is None else int(dlc)
    _check(n, extended, arbitration_id)
    if not remote and len(data) != n:
        raise RuntimeConfigError(f"DLC {n} but {len(data)} data bytes")
    rtr = 1 if remote else 0
    bits = [0]  # SOF, dominant
    if extended:
        bits += _bits(arbitration_id >> 18, 11) + [1, 1]  # base ID, SRR, IDE (both recessive)
        bits += _bits(arbitration_id & 0x3FFFF, 18) + [rtr, 0, 0]  # ID extension, RTR, r1, r0
    else:
        bits += _bits(arbitration_id, 11) + [rtr, 0, 0]  # ID, RTR, IDE (dominant), r0
    bits += _bits(n, 4)
    if not remote:
        for byte in data:
            bits += _bits(byte, 8)
    bits += _bits(crc15(bits), 15)
    return bits


def stuff(bits: Sequence[int]) -> list[int]:
    """Insert a complementary bit after every five equal bits; the stuff bit starts the next run."""
    out: list[int] = []
    run_value, run = -1, 0
    for b in bits:
        out.append(b)
        if b == run_value:
            run += 1
        else:
            run_value, run = b, 1
        if run == 5:
            out.append(1 - b)
            run_value, run = 1 - b, 1
    return out


def count_stuff_bits(bits: Sequence[int]) -> int:
    """Number of stuff bits :func:`stuff` inserts into ``bits``."""
    return len(stuff(bits)) - len(bits)


def exact_bits(
    arbitration_id: int,
    data: bytes | Sequence[int] = b"",
    extended: bool = False,
    remote: bool = False,
    dlc: int | None = None,
) -> int:
    """Exact length on the wire of this frame, stuff bits and IFS included (can-utils ``CFL_EXACT``)."""
    return len(stuff(frame_bitstream(arbitration_id, data, extended, remote, dlc))) + TAIL_BITS


def frame_bits(
    arbitration_id: int,
    data: bytes | Sequence[int] = b"",
    extended: bool = False,
    remote: bool = False,
    stuffing: Stuffing = "exact",
    dlc: int | None = None,
) -> int:
    """:func:`exact_bits` or :func:`worst_case_bits` of one frame, chosen by ``stuffing``."""
    if stuffing == "exact":
        return exact_bits(arbitration_id, data, extended, remote, dlc)
    if stuffing == "worst":
        n = 0 if remote else (len(bytes(data)) if dlc is None else int(dlc))
        return worst_case_bits(n, extended)
    raise RuntimeConfigError(f"unknown stuffing {stuffing!r}; choose from ['exact', 'worst']")


def message_bits(msg: Any, stuffing: Stuffing = "exact") -> int:
    """Length of a :class:`can.Message` (classical CAN only; error and FD frames are refused)."""
    if getattr(msg, "is_error_frame", False) or getattr(msg, "is_fd", False):
        raise RuntimeConfigError("error frames and CAN FD frames have no classical frame length here")
    remote = bool(msg.is_remote_frame)
    data = b"" if remote else bytes(msg.data or b"")[: msg.dlc]
    return frame_bits(msg.arbitration_id, data, bool(msg.is_extended_id), remote, stuffing,
                      dlc=msg.dlc if remote else None)


def transmission_time_ns(bits: int, bitrate: int) -> float:
    """Time a frame of ``bits`` bits occupies the bus at ``bitrate`` bit/s, ns."""
    if int(bitrate) <= 0:
        raise RuntimeConfigError(f"bitrate must be > 0 bit/s; got {bitrate}")
    return bits * 1e9 / bitrate


# -- the schedule of a contract ---------------------------------------------------------------


class _Contract(Protocol):  # what schedule_load reads of dbc.Contract
    @property
    def message_names(self) -> tuple[str, ...]: ...
    def frame_id(self, name: str) -> int: ...
    def dlc(self, name: str) -> int: ...
    def cycle_time_s(self, name: str) -> float: ...
    def send_type(self, name: str) -> str: ...
    def message(self, name: str) -> Any: ...


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message of a schedule: worst-case bits per frame, period, share of the bus."""

    name: str
    frame_id: int
    dlc: int
    period_s: float
    send_type: str
    bits: int
    load: float  # fraction of the bit rate, bits / period / bitrate


@dataclass(frozen=True, slots=True)
class ScheduleLoad:
    """Bus load of a whole schedule at one bit rate (worst-case stuffing, IFS included)."""

    bitrate: int
    messages: tuple[MessageLoad, ...]

    @property
    def load(self) -> float:
        """Sum of the messages' loads, a fraction (1.0 = the bus is full)."""
        return sum(m.load for m in self.messages)

    @property
    def bits_per_s(self) -> float:
        return sum(m.bits / m.period_s for m in self.messages)

    @property
    def fits(self) -> bool:
        return self.load <= 1.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "bitrate": self.bitrate, "stuffing": "worst", "load": self.load, "bits_per_s": self.bits_per_s,
            "fits": self.fits,
            "messages": {m.name: {"frame_id": m.frame_id, "dlc": m.dlc, "period_s": m.period_s,
                                  "send_type": m.send_type, "bits": m.bits, "load": m.load}
                         for m in self.messages},
        }


def schedule_load(contract: _Contract, bitrate: int) -> ScheduleLoad:
    """Worst-case bus load of every message with a ``GenMsgCycleTime`` at ``bitrate`` bit/s.

    Cyclic messages count at their cycle time; event messages (``OnEvent``, such as
    ``ACT_CMD``) at their nominal ``GenMsgCycleTime``. Messages without one are left out.
    """
    if int(bitrate) <= 0:
        raise RuntimeConfigError(f"bitrate must be > 0 bit/s; got {bitrate}")
    rows = []
    for name in contract.message_names:
        period = contract.cycle_time_s(name)
        if not period > 0:
            continue
        bits = worst_case_bits(contract.dlc(name), extended=bool(contract.message(name).is_extended_frame))
        rows.append(MessageLoad(name, contract.frame_id(name), contract.dlc(name), period,
                                contract.send_type(name), bits, bits / period / bitrate))
    return ScheduleLoad(int(bitrate), tuple(rows))


def check_schedule_fits(contract: _Contract, bitrate: int) -> ScheduleLoad:
    """:func:`schedule_load`, raising :class:`RuntimeConfigError` when the load exceeds 100 %."""
    sched = schedule_load(contract, bitrate)
    if not sched.fits:
        raise RuntimeConfigError(
            f"the DBC schedule needs {100 * sched.load:.1f} % of {bitrate} bit/s "
            f"({sched.bits_per_s:.0f} bit/s with worst-case stuffing): it does not fit; "
            f"use a bit rate of at least {int(-(-sched.bits_per_s // 1))} bit/s"
        )
    return sched


#: bit rates whose schedule load ``hil run`` always reports
REPORTED_BITRATES = (500_000, 1_000_000)


def bus_load_report(contract: _Contract, emulate_bitrate: int | None = None) -> dict[str, Any]:
    """Schedule load at 500 kbit/s, 1 Mbit/s and the emulated bit rate, for a run report.

    Raises :class:`RuntimeConfigError` when ``emulate_bitrate`` is given and the schedule
    does not fit in it.
    """
    if emulate_bitrate:
        check_schedule_fits(contract, emulate_bitrate)
    rates = sorted({*REPORTED_BITRATES, *([int(emulate_bitrate)] if emulate_bitrate else [])})
    return {"stuffing": "worst", "emulated_bitrate": emulate_bitrate,
            "load_pct": {str(r): 100.0 * schedule_load(contract, r).load for r in rates}}


def format_bus_load(report: dict[str, Any]) -> str:
    """One line: ``schedule bus load (worst-case stuffing): 79.4 % at 500000 bit/s, ...``."""
    parts = ", ".join(f"{v:.1f} % at {k} bit/s" for k, v in report["load_pct"].items())
    emu = report.get("emulated_bitrate")
    return (f"schedule bus load (worst-case stuffing, IFS included): {parts}"
            + (f"; emulating {emu} bit/s" if emu else "; bit rate not emulated"))
