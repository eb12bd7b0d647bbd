"""AUTOSAR E2E Profile 2: CRC8H2F over the payload plus a per-counter DataID, and a 4-bit alive counter.

Layout (fixed by the profile and checked against the DBC by the codec)::

    byte 0        CRC = CRC8H2F(payload[1:] + DataIDList[counter])
    byte 1 0..3   alive counter 0..15, +1 per frame, wraps 15 -> 0

CRC8H2F is polynomial 0x2F, initial value 0xFF, final XOR 0xFF, not reflected
(AUTOSAR CRC library check value: ``CRC8H2F(b"123456789") == 0xDF``). The CRC
itself is table-driven (:func:`crc8h2f_with_id`), tested equal to cantools' helper.

The receiver is the ``E2E_P02Check`` state machine of the AUTOSAR E2E library;
it is pure (no clock, no I/O): call :meth:`E2EReceiver.check` once per receive
cycle with the counter of the frame received (after the CRC check) or ``None``.

>>> tx = E2ESender(range(16))
>>> [tx.next_counter() for _ in range(3)]
[0, 1, 2]
>>> rx = E2EReceiver()
>>> rx.check(0, crc_ok=True).name, rx.check(1, crc_ok=True).name, rx.check(1, crc_ok=True).name
('INITIAL', 'OK', 'REPEATED')
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Sequence



from .errors import FrameValueError

__all__ = [
    "COUNTER_MODULO",
    "E2EStatus",
    "E2ESender",
    "E2EReceiver",
    "crc8h2f_function",
    "crc8h2f_source",
    "profile2_crc",
    "protect",
    "crc_ok",
]

COUNTER_MODULO = 16
"""The Profile 2 counter runs 0..15."""

_MAX_COUNTER_LIMIT = 15  # saturation of MaxDeltaCounter / NoNewOrRepeatedDataCounter


def _data_ids(data_id_list: Iterable[int]) -> tuple[int, ...]:
    ids = tuple(int(x) for x in data_id_list)
    if len(ids) != COUNTER_MODULO or any(not 0 <= x <= 0xFF for x in ids):
        raise ValueError(f"E2E Profile 2 DataIDList must be 16 byte values; got {ids!r}")
    return ids


def _crc8h2f_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x2F) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8H2F = _crc8h2f_table()


def crc8h2f_with_id(payload: bytes | bytearray, data_id: int, end: int | None = None) -> int:
    """CRC8H2F (poly 0x2F, init/xorout 0xFF) of ``payload[1:end] + bytes([data_id])`` (``end``: the
    authentic PDU's length in a longer frame, without a copy of it).

    The same value as cantools' ``compute_profile2_crc(payload, data_id)`` (tested
    against it and against the AUTOSAR check values), table-driven because it runs
    on every frame of the 1 kHz loop: about a microsecond instead of tens.
    """
    table = _CRC8H2F
    crc = 0xFF
    for b in memoryview(payload)[1:end]:
        crc = table[crc ^ b]
    crc = table[crc ^ data_id]
    return crc ^ 0xFF


#: the table with the initial value folded in (``_CRC8H2F[0xFF ^ b]``) and with the final XOR (``^ 0xFF``)
_CRC8H2F_FIRST = tuple(_CRC8H2F[0xFF ^ b] for b in range(256))
_CRC8H2F_LAST = tuple(c ^ 0xFF for c in _CRC8H2F)
_CRC_FUNCTIONS: dict[int, object] = {}


def crc8h2f_source(end: int, payload: str, data_id: str) -> tuple[str, dict[str, tuple[int, ...]]]:
    """:func:`crc8h2f_with_id` ``(payload, data_id, end)`` as one Python expression of table lookups, for
    generated code (the names ``payload`` and ``data_id`` are expressions of the caller's), and the
    namespace it reads (names starting ``_crc``): no loop and no call, on every frame of the 1 kHz path."""
    if not isinstance(end, int) or end < 2:
        raise ValueError(f"an unrolled CRC8H2F needs an end of 2 or more; got {end!r}")
    expr = f"_crc_first[{payload}[1]]"
    for i in range(2, end):
        expr = f"_crc_t[{expr} ^ {payload}[{i}]]"
    return f"_crc_last[{expr} ^ {data_id}]", {"_crc_t": _CRC8H2F, "_crc_first": _CRC8H2F_FIRST, "_crc_last": _CRC8H2F_LAST}


def crc8h2f_function(end: int):
    """``crc(payload, data_id)``: :func:`crc8h2f_with_id` ``(payload, data_id, end)`` for a fixed ``end``
    (2 or more), :func:`crc8h2f_source` compiled once per ``end`` (half the time of the loop).
    ``payload`` must have at least ``end`` bytes.

    >>> hex(crc8h2f_function(9)(bytes(1) + b"12345678", ord("9")))  # CRC8H2F(b"123456789"): AUTOSAR's check value
    '0xdf'
    """
    fn = _CRC_FUNCTIONS.get(end)
    if fn is None:
        expr, ns = crc8h2f_source(end, "p", "data_id")
        src = f"def crc(p, data_id):\n    return {expr}\n"
        exec(compile(src, f"<crc8h2f over bytes 1..{end - 1}>", "exec"), ns)  # noqa: S102 - our own source
        fn = _CRC_FUNCTIONS[end] = ns["crc"]
    return fn


def profile2_crc(payload: bytes | bytearray, data_id_list: Sequence[int]) -> int:
    """CRC byte of a Profile 2 frame: CRC8H2F(payload[1:] + DataIDList[payload[1] & 0x0F]).

    Parameters
    ----------
    payload
        The whole frame payload (at least 2 bytes); byte 0 is ignored.
    data_id_list
        The 16 DataIDs of the message (``E2EDataIDList`` in the DBC).
    """
    return crc8h2f_with_id(payload, data_id_list[payload[1] & 0x0F])


def protect(payload: bytes | bytearray, data_id_list: Sequence[int]) -> bytes:
    """Return ``payload`` with its Profile 2 CRC written into byte 0 (the counter must already be in byte 1)."""
    data = bytearray(payload)
    data[0] = profile2_crc(data, data_id_list)
    return bytes(data)


def crc_ok(payload: bytes | bytearray, data_id_list: Sequence[int]) -> bool:
    """True when byte 0 of ``payload`` is its correct Profile 2 CRC."""
    return len(payload) >= 2 and payload[0] == profile2_crc(payload, data_id_list)


class E2EStatus(enum.IntEnum):
    """Result of one :meth:`E2EReceiver.check` (values as ``E2E_P02CheckStatusType``)."""

    OK = 0x00
    NO_NEW_DATA = 0x01
    WRONG_CRC = 0x02
    SYNC = 0x03
    INITIAL = 0x04
    REPEATED = 0x08
    OK_SOME_LOST = 0x20
    WRONG_SEQUENCE = 0x40

    @property
    def usable(self) -> bool:
        """True when the checked data may be used: OK, OK_SOME_LOST or INITIAL."""
        return self in (E2EStatus.OK, E2EStatus.OK_SOME_LOST, E2EStatus.INITIAL)


class E2ESender:
    """Sender side: the alive counter, 0..15, +1 per frame, wrapping 15 -> 0.

    Parameters
    ----------
    data_id_list
        The 16 DataIDs of the message (``Contract.data_id_list(name)``).
    start
        Counter of the first frame.
    """

    __slots__ = ("_ids", "_counter")

    def __init__(self, data_id_list: Iterable[int], start: int = 0) -> None:
        self._ids = _data_ids(data_id_list)
        if not 0 <= start < COUNTER_MODULO:
            raise FrameValueError(f"E2E counter must be in 0..15; got {start}")
        self._counter = start

    @property
    def counter(self) -> int:
        """Counter the next frame will carry."""
        return self._counter

    def next_counter(self) -> int:
        """Return the counter for the frame being sent now and advance (for typed frames + Codec)."""
        c = self._counter
        self._counter = (c + 1) % COUNTER_MODULO
        return c

    def protect(self, payload: bytes | bytearray) -> bytes:
        """Write the next counter into the low nibble of byte 1 and the CRC into byte 0; advances the counter."""
        if len(payload) < 2:
            raise FrameValueError(f"E2E Profile 2 needs at least 2 bytes; got {len(payload)}")
        data = bytearray(payload)
        data[1] = (data[1] & 0xF0) | self.next_counter()
        data[0] = profile2_crc(data, self._ids)
        return bytes(data)


class E2EReceiver:
    """Receiver side: the AUTOSAR ``E2E_P02Check`` state machine.

    Each call to :meth:`check` is one receive cycle. ``MaxDeltaCounter`` grows by
    one per call (up to 15) and is reset to ``max_delta_counter`` on every
    accepted frame, so a receiver polled once per frame with
    ``max_delta_counter=1`` accepts a gap of one lost frame (delta 2 ->
    OK_SOME_LOST) and rejects delta 3 (WRONG_SEQUENCE); each cycle without new
    data widens the tolerance by one.

    Parameters
    ----------
    max_delta_counter
        ``MaxDeltaCounterInit``: allowed counter gap right after a valid frame, 1..15.
    max_no_new_or_repeated_data
        ``MaxNoNewOrRepeatedData``: cycles without new (or with repeated) data
        tolerated before the next valid frame needs resynchronisation.
    sync_counter_init
        ``SyncCounterInit``: valid frames reported as SYNC after a
        resynchronisation; 0 disables the SYNC status.

    Notes
    -----
    After WRONG_SEQUENCE with ``sync_counter_init == 0`` the last valid counter
    is kept (as in the specification), so the receiver relocks only when the
    growing tolerance covers the gap. With ``sync_counter_init > 0`` it relocks
    on the offending counter and reports the next ``sync_counter_init`` valid
    frames as SYNC.
    """

    __slots__ = (
        "_max_delta_init",
        "_max_no_new",
        "_sync_init",
        "_last",
        "_max_delta",
        "_waiting",
        "_no_new",
        "_sync",
        "lost_data",
        "status",
    )

    def __init__(
        self,
        max_delta_counter: int = 1,
        max_no_new_or_repeated_data: int = 14,
        sync_counter_init: int = 0,
    ) -> None:
        if not 1 <= max_delta_counter <= _MAX_COUNTER_LIMIT:
            raise ValueError(f"max_delta_counter must be in 1..15; got {max_delta_counter}")
        if not 0 <= max_no_new_or_repeated_data <= _MAX_COUNTER_LIMIT:
            raise ValueError(f"max_no_new_or_repeated_data must be in 0..15; got {max_no_new_or_repeated_data}")
        if not 0 <= sync_counter_init <= _MAX_COUNTER_LIMIT:
            raise ValueError(f"sync_counter_init must be in 0..15; got {sync_counter_init}")
        self._max_delta_init = max_delta_counter
        self._max_no_new = max_no_new_or_repeated_data
        self._sync_init = sync_counter_init
        self.reset()

    def reset(self) -> None:
        """Back to the initial state: the next valid frame is INITIAL (``E2E_P02CheckInit``)."""
        self._last = 0
        self._max_delta = 0
        self._waiting = True
        self._no_new = 0
        self._sync = 0
        self.lost_data = 0  # LostData: frames lost before the last accepted one
        self.status = E2EStatus.NO_NEW_DATA  # status of the last check

    @property
    def last_counter(self) -> int | None:
        """Counter of the last accepted frame, None before the first."""
        return None if self._waiting else self._last

    def check(self, counter: int | None, crc_ok: bool = True) -> E2EStatus:
        """Run one receive cycle.

        Parameters
        ----------
        counter
            Alive counter of the frame received in this cycle, or ``None`` when
            nothing arrived since the previous call.
        crc_ok
            Whether the frame's CRC matched (``Decoded.crc_ok``).
        """
        if counter is not None and crc_ok and not self._waiting and not self._sync:
            c = counter & 0x0F
            if (c - self._last) % COUNTER_MODULO == 1 and self._no_new <= self._max_no_new:
                # the usual frame: the next counter, no resynchronisation due (what _sequence does then)
                self._max_delta = self._max_delta_init
                self._last = c
                self.lost_data = 0
                self._no_new = 0
                self.status = E2EStatus.OK
                return E2EStatus.OK
        if self._max_delta < _MAX_COUNTER_LIMIT:
            self._max_delta += 1
        if counter is None:
            if self._no_new < _MAX_COUNTER_LIMIT - 1:
                self._no_new += 1
            status = E2EStatus.NO_NEW_DATA
        elif not crc_ok:
            status = E2EStatus.WRONG_CRC
        elif self._waiting:
            self._waiting = False
            self._max_delta = self._max_delta_init
            self._last = counter & 0x0F
            status = E2EStatus.INITIAL
        else:
            status = self._sequence(counter & 0x0F)
        self.status = status
        return status

    def _sequence(self, counter: int) -> E2EStatus:
        delta = (counter - self._last) % COUNTER_MODULO  # 0..15, wrap 15 -> 0 gives 1
        if delta == 0:
            if self._no_new < _MAX_COUNTER_LIMIT - 1:
                self._no_new += 1
            return E2EStatus.REPEATED
        if delta <= self._max_delta:
            self._max_delta = self._max_delta_init
            self._last = counter
            self.lost_data = delta - 1
            status = E2EStatus.OK if delta == 1 else E2EStatus.OK_SOME_LOST
            if self._no_new > self._max_no_new:
                self._sync = self._sync_init  # too long without new data: resynchronise
            self._no_new = 0
            if self._sync > 0:
                self._sync -= 1
                return E2EStatus.SYNC
            return status
        self._no_new = 0
        self._sync = self._sync_init
        if self._sync > 0:
            self._max_delta = self._max_delta_init
            self._last = counter
        return E2EStatus.WRONG_SEQUENCE
