"""What ``hil log``, ``decode``, ``plot`` and ``replay`` share: log files by suffix, the DBC, decoding.

- :func:`open_writer` / :func:`read_log` (from :mod:`hil_suspension.canlog.logread`): python-can's
  writers and readers chosen by suffix, every failure as one :class:`LogFileError` line.
- :func:`load_database`: a DBC strictly through cantools; when it is this project's contract
  a :class:`dbc.Codec` comes with it (E2E Profile 2 checks), otherwise decoding is generic.
- :class:`Decoder`: per frame the DBC signals (cantools ``decode_message``) and, for
  protected messages, the E2E status from one :class:`dbc.E2EReceiver` per message.
- :func:`parse_ids`, :func:`select`: ``0x100,0x101`` lists and message/signal name lists.
- :func:`format_value`: a decoded value as the tools print it.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import can.io.blf
import can.io.logger
import can.io.player
import cantools

from hil_suspension.dbc import Codec, Contract, E2EReceiver, E2EStatus
from hil_suspension.dbc.contract import PACKAGED_DBC, read_dbc
from hil_suspension.dbc.errors import DbcError, FrameError, HilError
from hil_suspension.dbc.guard import check_frame, receiver_for
from hil_suspension.dbc.values import one_line as _one_line

from .logread import FD_UNRECORDED, FORMATS, LogFileError, log_format, read_log

__all__ = [
    "LogFileError",
    "SelectionError",
    "WRITE_SUFFIXES",
    "check_writable",
    "open_writer",
    "read_log",
    "log_format",
    "FORMATS",
    "FD_UNRECORDED",
    "load_database",
    "DATABASE_FORMATS",
    "Database",
    "DecodedFrame",
    "Decoder",
    "parse_ids",
    "id_filters",
    "select",
    "format_value",
]

#: formats ``hil log`` writes (python-can writers); ``.log`` is candump ``-L``
WRITE_SUFFIXES = (".log", ".asc", ".blf")




class SelectionError(HilError, ValueError):
    """An unknown message or signal name, or a malformed ID list."""


def _suffix(path: str | Path) -> str:
    return Path(path).suffix.lower()


def check_writable(path: str | Path) -> str:
    """The suffix of ``path`` when it is one :func:`open_writer` writes, else :class:`LogFileError`
    (nothing touched)."""
    suffix = _suffix(path)
    if suffix not in WRITE_SUFFIXES:
        raise LogFileError(f"cannot write {str(path)!r}: unknown log suffix {suffix!r}; choose from {list(WRITE_SUFFIXES)}")
    return suffix


def open_writer(path: str | Path) -> can.io.generic.MessageWriter:
    """A python-can writer for ``path`` (``.log``, ``.asc`` or ``.blf``), the file created now."""
    suffix = check_writable(path)
    try:
        if suffix == ".blf":
            return _BLFWriter(str(path))
        return can.Logger(str(path))
    except OSError as exc:
        raise LogFileError(f"cannot write {path}: {exc.strerror or _one_line(exc)}") from exc


class _BLFWriter(can.BLFWriter):
    """BLF stores the channel as a 16-bit number taken from the name's trailing digits
    (``can.util.channel2int``); a name such as ``hil-91827364`` would not fit and crash the writer,
    so such frames are written on the file's default channel instead."""

    def on_message_received(self, msg: can.Message) -> None:
        number = can.util.channel2int(msg.channel)
        if number is not None and not 0 <= number <= 0xFFFF:
            msg.channel = None
        super().on_message_received(msg)


@dataclass(frozen=True)
class Database:
    """A loaded DBC: the cantools database, and the codec when it is this project's contract."""

    db: cantools.database.can.Database
    codec: Codec | None
    source: str


#: database formats cantools reads besides DBC, by suffix (``.xml``: cantools tells ARXML from KCD)
DATABASE_FORMATS = {".kcd": "kcd", ".sym": "sym", ".arxml": "arxml", ".xml": None}


_SG_LINE = re.compile(r"^\s*SG_\s+(\w*)")


def _check_signal_lines(path: Path, db: cantools.database.can.Database) -> None:
    """cantools skips a ``SG_`` line it cannot parse, quietly, strict or not: such a DBC would
    decode without that signal. One :class:`DbcError` naming the line instead."""
    lines = path.read_text(encoding="cp1252", errors="replace").splitlines()
    sg, independent = [], False
    for n, line in enumerate(lines, 1):
        if line.startswith("BO_ "):  # Vector's pseudo message of signals sent in no message: cantools drops it
            independent = "VECTOR__INDEPENDENT_SIG_MSG" in line
        elif _SG_LINE.match(line) and not independent:
            sg.append((n, line))
    if len(sg) <= sum(len(m.signals) for m in db.messages):
        return
    known = {s.name for m in db.messages for s in m.signals}
    n, line = next(((n, line) for n, line in sg if _SG_LINE.match(line).group(1) not in known), sg[-1])  # type: ignore[union-attr]
    raise DbcError(f"malformed DBC {path}: line {n} is not a signal definition cantools can read: {line.strip()[:60]!r}")


def load_database(path: str | Path | None = None) -> Database:
    """Load ``path`` (the packaged contract when None) strictly, in any format cantools reads:
    ``.kcd``, ``.sym``, ``.arxml`` (``.xml``) by suffix, DBC otherwise.

    A DBC that cantools reads but that is not this project's contract (other messages) is
    decoded generically, without E2E checks; so is every other format. A database without
    messages or signals loads (its frames then decode as unknown IDs or without signals).

    Raises
    ------
    DbcError
        Missing file or malformed database, in one line naming the file and its format.
    """
    if path is None:
        contract = Contract.load()
        return Database(contract.database, Codec(contract), f"packaged {PACKAGED_DBC}")
    p = Path(path)
    suffix = _suffix(p)
    if suffix not in DATABASE_FORMATS:
        db = read_dbc(p)
        _check_signal_lines(p, db)
        try:
            codec: Codec | None = Codec(Contract(db, str(path)))
        except DbcError:
            codec = None
        return Database(db, codec, str(path))
    if not p.is_file():
        raise DbcError(f"cannot read {suffix[1:].upper()} database {path}: no such file")
    fmt = DATABASE_FORMATS[suffix] or ("arxml" if b"AUTOSAR" in p.read_bytes()[:4096] else "kcd")
    kind = fmt.upper()
    try:
        db = cantools.database.load_file(str(p), database_format=fmt, strict=True)
    except Exception as exc:  # cantools raises many types for bad syntax or layout
        raise DbcError(f"malformed {kind} database {path}: {_one_line(exc)}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise DbcError(f"malformed {kind} database {path}: not a CAN database")
    return Database(db, None, str(path))


def parse_ids(text: str | None) -> list[int] | None:
    """``'0x100,0x101'`` (or decimal) -> ``[256, 257]``; None stays None."""
    if text is None:
        return None
    ids = []
    for part in text.split(","):
        part = part.strip()
        try:
            value = int(part, 0)
        except ValueError:
            raise SelectionError(f"bad CAN ID {part!r} in {text!r}; expected e.g. 0x100,0x101") from None
        if not 0 <= value <= 0x1FFFFFFF:
            raise SelectionError(f"CAN ID {part} out of range 0..0x1FFFFFFF")
        ids.append(value)
    return ids


def id_filters(ids: Iterable[int] | None) -> list[dict[str, Any]] | None:
    """python-can filters passing exactly ``ids`` (11-bit when <= 0x7FF), None for all."""
    if ids is None:
        return None
    return [{"can_id": i, "can_mask": 0x7FF if i <= 0x7FF else 0x1FFFFFFF, "extended": i > 0x7FF} for i in ids]


def format_value(value: Any) -> str:
    """A decoded signal value as ``hil decode`` and ``hil log --decode`` print it (floats ``.6g``)."""
    return f"{value:.6g}" if isinstance(value, float) else str(value)


def _names(text: str | None) -> list[str]:
    return [n.strip() for n in (text or "").split(",") if n.strip()]


def select(db: cantools.database.can.Database, messages: str | None = None,
           signals: str | None = None, empty_ok: bool = False) -> dict[str, tuple[str, ...]]:
    """Which signals of which messages to show: ``{message: (signal, ...)}`` in DBC order.

    ``messages`` and ``signals`` are comma-separated names (None: all). A signal name selects
    the messages that carry it. With ``empty_ok`` (``hil decode``) a message without signals is
    kept (with no signal), and a database with no message or signal selects what it has
    (possibly nothing); only names given that match nothing are an error.

    Raises
    ------
    SelectionError
        A name not in the DBC, with the valid choices; or nothing to show.
    """
    by_name = {m.name: m for m in db.messages}
    wanted_msgs = _names(messages)
    wanted_sigs = _names(signals)
    for name in wanted_msgs:
        if name not in by_name:
            raise SelectionError(f"unknown message {name!r}; choose from {sorted(by_name)}")
    all_sigs = {s.name for m in db.messages for s in m.signals}
    for name in wanted_sigs:
        if name not in all_sigs:
            raise SelectionError(f"unknown signal {name!r}; choose from {sorted(all_sigs)}")
    out: dict[str, tuple[str, ...]] = {}
    for m in db.messages:
        if wanted_msgs and m.name not in wanted_msgs:
            continue
        sigs = tuple(s.name for s in m.signals if not wanted_sigs or s.name in wanted_sigs)
        if sigs or (empty_ok and not wanted_sigs):
            out[m.name] = sigs
    if not out and (wanted_sigs or not empty_ok):
        raise SelectionError(f"none of the signals {wanted_sigs} is in the messages {wanted_msgs}" if wanted_sigs
                             else "the DBC defines no signal in these messages")
    return out


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """One logged frame after :meth:`Decoder.decode`.

    Attributes
    ----------
    msg
        The frame as read.
    name
        DBC message name, None for an ID the DBC does not know.
    signals
        Physical values by signal name (empty when the payload did not decode).
    e2e
        Status from the message's :class:`E2EReceiver` (None when the message is unprotected
        or the DBC is not this project's contract).
    error
        Why the payload did not decode (e.g. a wrong DLC), else None.
    secoc
        The SecOC status of a secured message's frame when the decoder has the key (``'OK'``,
        ``'BAD_MAC'``, ``'REPLAYED'``, ...), else None. A frame that fails it gets no E2E status:
        as in the nodes, it never reaches the E2E check.
    kind
        ``'data'``; ``'error'`` for an error frame (``name`` None); ``'remote'`` for a remote
        request (RTR: ``name`` its message's when the DBC knows the ID, no signals); ``'mismatch'``
        for a frame whose ID length or CAN FD-ness differs from its DBC message (``name`` that
        message, ``error`` why, not decoded as it).
    """

    msg: can.Message
    name: str | None
    signals: dict[str, float | int | str]
    e2e: E2EStatus | None
    error: str | None = None
    secoc: str | None = None
    kind: str = "data"


class Decoder:
    """Decodes frames in log order: DBC signals, and E2E status per protected message.

    The receivers see one check per received frame (the log has no notion of a receive
    cycle without data), so a gap of one lost frame is ``OK_SOME_LOST``, a repeated
    counter ``REPEATED``, a bad CRC ``WRONG_CRC``.
    """

    def __init__(self, database: Database, decode_choices: bool = False, key: Any = None,
                 fd_known: bool = True) -> None:
        self.database = database
        self.decode_choices = decode_choices
        #: False for logs that do not record CAN FD (:data:`FD_UNRECORDED`): a frame of 8 bytes or
        #: less is then not taken for classic CAN (a classic frame of more is still a mismatch)
        self.fd_known = fd_known
        self._by_id = {(m.frame_id, bool(m.is_extended_frame)): m for m in database.db.messages}
        self._receivers: dict[str, E2EReceiver] = {}
        #: per secured message, a SecOC receiver from freshness 0 (the log's first frames onwards)
        self._secoc: dict[str, tuple[Any, Any]] = {}
        codec = database.codec
        if key is not None and codec is not None:
            for name in codec.contract.message_names:
                lay = codec.contract.secoc(name)
                if lay is not None:
                    self._secoc[name] = (lay, receiver_for(key, lay))

    def decode(self, msg: can.Message) -> DecodedFrame:
        if msg.is_error_frame:
            return DecodedFrame(msg, None, {}, None, kind="error")
        extended = bool(msg.is_extended_id)
        m = self._by_id.get((msg.arbitration_id, extended))
        if m is None:
            other = self._by_id.get((msg.arbitration_id, not extended))
            if other is not None:  # the same number as the other ID length: another ID on the bus
                why = (f"{'29' if extended else '11'}-bit ID, the DBC's {other.name} is "
                       f"{'11' if extended else '29'}-bit")
                return DecodedFrame(msg, other.name, {}, None, why, kind="mismatch")
            return DecodedFrame(msg, None, {}, None, kind="remote" if msg.is_remote_frame else "data")
        if msg.is_remote_frame:
            return DecodedFrame(msg, m.name, {}, None, "remote request (RTR): no data", kind="remote")
        fd = bool(msg.is_fd) or len(msg.data or b"") > 8  # more than 8 bytes: FD, whatever the format kept
        # a message longer than 8 bytes can only be CAN FD, whatever its database says (cantools' variable_dlc.dbc)
        db_fd = bool(m.is_fd) or m.length > 8
        if fd != db_fd and (self.fd_known or fd):
            why = "CAN FD frame, the DBC's message is classic CAN" if fd else \
                "classic CAN frame, the DBC's message is CAN FD"
            return DecodedFrame(msg, m.name, {}, None, why, kind="mismatch")
        data = bytes(msg.data or b"")
        e2e = None
        secoc = None
        if m.name in self._secoc:
            secoc = check_frame(*self._secoc[m.name], msg).name
        codec = self.database.codec
        if secoc not in (None, "OK"):
            return DecodedFrame(msg, m.name, self._values(m, data), None, None, secoc)
        if codec is not None and codec.contract.is_protected(m.name):
            rx = self._receivers.setdefault(m.name, E2EReceiver())
            try:
                d = codec.decode(msg)
            except FrameError as exc:
                return DecodedFrame(msg, m.name, {}, None, exc.reason, secoc)
            e2e = rx.check(getattr(d.frame, "counter"), crc_ok=d.crc_ok)
        try:
            values = m.decode(data, decode_choices=self.decode_choices, scaling=True)
        except Exception as exc:  # cantools raises DecodeError, ValueError, ...
            return DecodedFrame(msg, m.name, {}, e2e, _one_line(exc), secoc)
        return DecodedFrame(msg, m.name, {k: v if isinstance(v, (int, float)) else str(v)
                                          for k, v in values.items()}, e2e, None, secoc)

    def _values(self, m: Any, data: bytes) -> dict[str, Any]:
        try:
            values = m.decode(data, decode_choices=self.decode_choices, scaling=True)
        except Exception:  # cantools raises DecodeError, ValueError, ...
            return {}
        return {k: v if isinstance(v, (int, float)) else str(v) for k, v in values.items()}

