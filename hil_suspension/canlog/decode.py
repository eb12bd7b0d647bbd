"""A log's frames as DBC signals, for a table or CSV: ``hil decode``'s library.

:func:`decode_log` reads every format :func:`logio.read_log` reads (``.log`` candump ``-L``,
``.asc``, ``.blf``, ``.csv``, ``.trc``, ``.db``, and these gzip-compressed, ``.asc.gz``, ...), also
logs written by other tools, through a database in any format cantools reads (DBC, KCD, SYM,
ARXML). Signals are decoded generically with cantools, value tables as their names (as
``cantools decode``) unless ``decode_choices=False``; with this project's contract each protected
message also gets its E2E Profile 2 status per frame (one ``E2EReceiver`` per message, fed once
per frame): ``OK``, ``INITIAL``, ``REPEATED``, ``OK_SOME_LOST``, ``WRONG_SEQUENCE``, ``WRONG_CRC``.

Every frame is counted in the :class:`Summary`: shown, not selected, or of an ID the database does
not know (skipped, or kept with its raw bytes); error frames and remote requests are rows of
their own, a frame whose ID length or CAN FD-ness differs from its DBC message is not decoded as
it. :meth:`DecodedLog.table` and :meth:`DecodedLog.csv` give the lines and rows ``hil decode``
prints; :attr:`DecodedLog.notes` and :attr:`DecodedLog.warnings` what it says besides (a database
without messages or signals; a truncated log).
"""

from __future__ import annotations

import itertools
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_suspension.dbc.secoc import load_key
from hil_suspension.canlog.logio import (FD_UNRECORDED, Database, Decoder, DecodedFrame, LogFileError, format_value,
                                         load_database, log_format, read_log, select)

#: columns of ``--csv`` before the signals (``error``: why a frame was not decoded; ``error_frame``:
#: 1 for a CAN error frame)
CSV_FIXED = ("timestamp", "channel", "id", "extended", "fd", "remote", "error_frame", "message", "e2e", "error", "raw")


def format_id(can_id: int, extended: bool) -> str:
    """``0x123`` for an 11-bit ID, ``0x00000123`` (8 digits, as candump) for a 29-bit one."""
    return f"0x{can_id:08X}" if extended else f"0x{can_id:03X}"


def _hex(msg: Any, sep: str = " ") -> str:
    return bytes(msg.data or b"").hex(sep).upper() if sep else bytes(msg.data or b"").hex().upper()


class Summary:
    """Counts of one decode. Every frame is one of: shown, not selected (:attr:`filtered`), or of an
    ID not in the DBC and skipped; error frames, remote requests and mismatches are counted among those."""

    def __init__(self) -> None:
        self.frames = 0
        self.shown = 0
        self.filtered = 0
        self.unknown: Counter[tuple[int, bool]] = Counter()
        self.error_frames = 0
        self.remote = 0
        self.mismatch: Counter[str] = Counter()
        self.e2e: Counter[str] = Counter()
        self.secoc: Counter[str] = Counter()
        self.errors: Counter[str] = Counter()

    def line(self, unknown_shown: bool) -> str:
        parts = [f"{self.frames} frames, {self.shown} shown"
                 + (f", {self.filtered} not selected (--messages/--signals)" if self.filtered else "")]
        if self.unknown:
            ids = ", ".join(f"{format_id(*k)} x{n}" for k, n in sorted(self.unknown.items()))
            parts.append(f"{sum(self.unknown.values())} with IDs not in the DBC "
                         f"({'shown raw' if unknown_shown else 'skipped'}): {ids}")
        if self.error_frames:
            parts.append(f"{self.error_frames} error frame{'s' * (self.error_frames != 1)}")
        if self.remote:
            parts.append(f"{self.remote} remote request{'s' * (self.remote != 1)} (RTR)")
        if self.mismatch:
            parts.append("not decoded as their DBC message: " + ", ".join(f"{k} {v}" for k, v in sorted(self.mismatch.items())))
        if self.secoc:
            parts.append("SecOC " + ", ".join(f"{k} {v}" for k, v in sorted(self.secoc.items())))
        if self.e2e:
            parts.append("E2E " + ", ".join(f"{k} {v}" for k, v in sorted(self.e2e.items())))
        if self.errors:
            parts.append("not decoded: " + ", ".join(f"{k} {v}" for k, v in sorted(self.errors.items())))
        return "hil decode: " + "; ".join(parts)


def frames(path: Path, decoder: Decoder, selection: dict[str, tuple[str, ...]], raw_unknown: bool,
           summary: Summary, selective: bool = False, warnings: list[str] | None = None) -> Iterator[DecodedFrame]:
    """The decoded frames of the log that the selection keeps, counting into ``summary``; a
    truncated log's statement appended to ``warnings`` once read.

    Every frame of a protected message goes through its E2E receiver, also when it is not
    shown, so the statuses are those of the whole stream. Error frames are shown unless the
    selection is ``selective`` (names were given); frames of IDs not in the DBC when ``raw_unknown``.
    """
    for msg in read_log(path, None if warnings is None else warnings.append):
        summary.frames += 1
        d = decoder.decode(msg)
        if d.kind == "error":
            summary.error_frames += 1
            if selective:
                summary.filtered += 1
                continue
        elif d.name is None:
            summary.unknown[(msg.arbitration_id, bool(msg.is_extended_id))] += 1
            if not raw_unknown:
                continue
        elif d.name not in selection:
            summary.filtered += 1
            continue
        elif d.kind == "remote":
            summary.remote += 1
        elif d.kind == "mismatch":
            summary.mismatch[d.error or ""] += 1
        else:
            if d.secoc is not None:
                summary.secoc[d.secoc] += 1
            if d.e2e is not None:
                summary.e2e[d.e2e.name] += 1
            if d.error is not None:
                summary.errors[d.error] += 1
        summary.shown += 1
        yield d


def _text(d: DecodedFrame, selection: dict[str, tuple[str, ...]]) -> str:
    """The table's last column for one row."""
    msg = d.msg
    if d.kind == "error":
        return "error frame" + (f", data {_hex(msg)}" if msg.data else "")
    if d.kind == "remote":
        return "remote request (RTR)" + (f", DLC {msg.dlc}" if msg.dlc else "")  # candump -L keeps no DLC
    if d.name is None:
        return f"raw {_hex(msg)}"
    if d.error is not None:
        return f"not decoded: {d.error}"
    if not selection[d.name]:
        return f"raw {_hex(msg)} (no signal in the DBC)"
    return " ".join(f"{s}={format_value(d.signals[s])}" for s in selection[d.name] if s in d.signals)


def table(rows: Iterator[DecodedFrame], selection: dict[str, tuple[str, ...]], secoc: bool = False) -> Iterator[str]:
    """The lines of the table: a header, then one line per row (time since the first row); with
    ``secoc`` a SecOC status column before the E2E one. IDs in 10 columns: a 29-bit ID has 8 digits."""
    t0 = None
    width = max([14, *(len(n) + 1 for n in selection)])
    yield (f"{'t (s)':>10s} {'id':>10s} {'message':{width}s} " + (f"{'secoc':11s} " if secoc else "")
           + f"{'e2e':14s} signals")
    for d in rows:
        msg = d.msg
        t0 = msg.timestamp if t0 is None else t0
        fid = format_id(msg.arbitration_id, bool(msg.is_extended_id))
        name = "(error frame)" if d.kind == "error" else d.name or "?"
        e2e = d.e2e.name if d.e2e is not None else "-"
        sec = f"{d.secoc or '-':11s} " if secoc else ""
        yield f"{msg.timestamp - t0:10.6f} {fid:>10s} {name:{width}s} {sec}{e2e:14s} {_text(d, selection)}".rstrip()


def csv_rows(rows: Iterator[DecodedFrame], selection: dict[str, tuple[str, ...]],
             secoc: bool = False) -> Iterator[list[Any]]:
    """The rows of the CSV: the header (:data:`CSV_FIXED` and the selected signals), then one per row
    (floats as ``repr``, so they read back exactly; flags 0/1; ``raw`` the data bytes of a row
    without decoded signals); with ``secoc`` a last ``secoc`` column."""
    signals = list(dict.fromkeys(s for sigs in selection.values() for s in sigs))
    yield [*CSV_FIXED, *signals, *(["secoc"] if secoc else [])]
    for d in rows:
        msg = d.msg
        raw = _hex(msg, "") if not d.signals else ""
        values = [d.signals.get(s, "") if d.name is not None and s in selection.get(d.name, ()) else "" for s in signals]
        flags = [int(bool(f)) for f in (msg.is_extended_id, msg.is_fd, msg.is_remote_frame, msg.is_error_frame)]
        yield [repr(msg.timestamp), msg.channel if msg.channel is not None else "",
               format_id(msg.arbitration_id, bool(msg.is_extended_id)), *flags,
               "" if d.kind == "error" else d.name or "", d.e2e.name if d.e2e is not None else "",
               "" if d.kind == "remote" else d.error or "", raw,
               *[repr(v) if isinstance(v, float) else v for v in values], *([d.secoc or ""] if secoc else [])]


@dataclass
class DecodedLog:
    """A log being decoded (:func:`decode_log`): its rows are read as they are iterated, once.

    Attributes
    ----------
    path, database
        The log and the database.
    selection
        ``{message: (signal, ...)}`` shown.
    raw_unknown
        Whether frames of IDs not in the DBC are rows (raw), or only counted.
    summary
        The counts so far; complete once the rows are exhausted.
    rows
        The decoded frames shown, in log order.
    notes
        What to know before the rows: a database without messages or signals.
    warnings
        Filled while reading: the log is truncated (what was before the cut is in the rows).
    """

    path: Path
    database: Database
    selection: dict[str, tuple[str, ...]]
    raw_unknown: bool
    summary: Summary
    rows: Iterator[DecodedFrame]
    secoc: bool = False
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def __iter__(self) -> Iterator[DecodedFrame]:
        return self.rows

    def table(self) -> Iterator[str]:
        """The rows as the lines of ``hil decode``'s table."""
        return table(self.rows, self.selection, self.secoc)

    def csv(self) -> Iterator[list[Any]]:
        """The rows as the rows of ``hil decode --csv`` (for :func:`csv.writer`)."""
        return csv_rows(self.rows, self.selection, self.secoc)

    def summary_line(self) -> str:
        """``hil decode: N frames, M shown; ...`` (complete once the rows are exhausted)."""
        return self.summary.line(self.raw_unknown)


def _notes(database: Database, raw_unknown: bool) -> list[str]:
    db = database.db
    if not db.messages:
        return [f"the database {database.source} defines no message: every frame is an ID not in it"
                + ("" if raw_unknown else " (--unknown raw shows them)")]
    if not any(m.signals for m in db.messages):
        return [f"the database {database.source} defines no signal: its messages' frames are shown raw"]
    return []


def decode_log(path: str | Path, dbc: str | Path | None = None, messages: str | None = None,
               signals: str | None = None, raw_unknown: bool = False, key: str | Path | None = None,
               decode_choices: bool = True) -> DecodedLog:
    """Decode the log at ``path`` through ``dbc`` (the packaged contract when None; any format
    :func:`logio.load_database` reads), keeping the comma-separated ``messages`` and ``signals``
    (None: all; see :func:`logio.select`); value tables as their names unless not ``decode_choices``.

    The database, the selection and the log's first frame are read now, so that a bad name, a
    missing or malformed file fails here, before anything is shown; a frame further on that does
    not parse fails while iterating. A database without messages or signals is no error (a note).

    Raises
    ------
    DbcError, SelectionError, LogFileError
    """
    path = Path(path)
    suffix, _ = log_format(path)
    database = load_database(dbc)
    selection = select(database.db, messages, signals, empty_ok=True)
    summary = Summary()
    secret = load_key(key) if key is not None else None
    decoder = Decoder(database, decode_choices=decode_choices, key=secret, fd_known=suffix not in FD_UNRECORDED)
    warnings: list[str] = []
    rows = frames(path, decoder, selection, raw_unknown, summary, bool(messages or signals), warnings)
    first = next(rows, None)
    if first is None and summary.frames == 0:
        raise LogFileError(warnings[0] if warnings else f"log {path} holds no CAN frames")
    rows = itertools.chain([] if first is None else [first], rows)
    return DecodedLog(path, database, selection, raw_unknown, summary, rows, secret is not None,
                      _notes(database, raw_unknown), warnings)
