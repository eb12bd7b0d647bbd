"""Reading CAN logs: python-can's readers by suffix (also gzip-compressed), with every failure as
one :class:`LogFileError` line and a truncated file read up to its cut and said so (:func:`read_log`)."""

from __future__ import annotations

import gzip
import io
import sqlite3
import struct
import sys
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import can.io.blf
import can.io.player

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import one_line as _one_line

class LogFileError(HilError, ValueError):
    """A log file cannot be read or written: unknown suffix, missing, or malformed."""


#: what each suffix python-can reads holds, as the errors name it
FORMATS = {".log": "candump -L", ".asc": "Vector ASC", ".blf": "Vector BLF", ".csv": "python-can CSV",
           ".trc": "PEAK TRC", ".db": "python-can SQLite", ".mf4": "ASAM MF4"}
_TEXT = (".log", ".asc", ".csv", ".trc")
#: log formats whose frames do not say whether they were CAN FD (python-can writes no such column)
FD_UNRECORDED = (".csv", ".db")


def log_format(path: str | Path) -> tuple[str, bool]:
    """``(suffix, gzipped)`` of a log python-can reads: ``x.asc.gz`` is ``('.asc', True)``; ``'-'``
    (standard input) is candump ``-L`` text. Else :class:`LogFileError` with the choices."""
    if str(path) == "-":
        return ".log", False
    suffixes = [s.lower() for s in Path(path).suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    suffix = suffixes[-2] if gz and len(suffixes) >= 2 else ("" if gz else Path(path).suffix.lower())
    if suffix not in can.io.player.MESSAGE_READERS or (gz and suffix not in (*_TEXT, ".blf")):
        given = "".join(suffixes[-2:]) if gz else suffix
        raise LogFileError(f"cannot read {str(path)!r}: unknown log suffix {given!r}; choose from "
                           f"{sorted(can.io.player.MESSAGE_READERS)} or one of {[*_TEXT, '.blf']} + '.gz'")
    return suffix, gz


class _Gunzip(io.RawIOBase):
    """A ``.gz`` file's bytes, decompressed as read. A stream that ends before its end-of-stream
    marker (a cut file) ends there with :attr:`cut` set, so what it held is still read."""

    def __init__(self, path: Path) -> None:
        super().__init__()
        self._raw = path.open("rb")
        self._z = zlib.decompressobj(zlib.MAX_WBITS | 16)
        self._buf = b""
        self._started = False
        self.cut = False

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        while not self._buf:
            chunk = self._raw.read(1 << 16)
            if not chunk:
                self.cut = self._started and not self._z.eof
                return 0
            self._started = True
            while chunk:  # one member after the other (concatenated .gz files)
                if self._z.eof:
                    self._z = zlib.decompressobj(zlib.MAX_WBITS | 16)
                self._buf += self._z.decompress(chunk)
                chunk = self._z.unused_data if self._z.eof else b""
        n = min(len(b), len(self._buf))
        b[:n], self._buf = self._buf[:n], self._buf[n:]
        return n

    def close(self) -> None:
        self._raw.close()
        super().close()


class _Lines:
    """A text log line by line for python-can's readers: numbered (for the errors), binary bytes
    refused, for candump (``.log``) anything but ``-L`` lines refused. A candump last line without
    ``\\n`` (a recording by hil log or candump cut by a kill) is left out and noted in :attr:`cut`, so
    is an ASC file whose ``Begin Triggerblock`` has no ``End TriggerBlock``; other tools often end
    their file without a newline, so there the last line is read, and only noted when it does not
    give a frame (:meth:`end`, ``read_log``)."""

    def __init__(self, text: Any, name: str, suffix: str, own: bool) -> None:
        self._text, self._name, self._suffix, self._own = text, name, suffix, own
        self.number = 0
        self.last = ""
        self.cut: str | None = None
        self._blocks = 0
        self.unterminated = 0  # the number of a last line without newline that was passed on
        self.framed = 0  # the line number when the reader last gave a frame

    def __iter__(self) -> _Lines:
        return self

    def __next__(self) -> str:
        line = next(self._text)
        self.number += 1
        self.last = line
        if "\x00" in line or line.count("\ufffd") * 4 > len(line):
            raise LogFileError(f"malformed log {self._name}: line {self.number} holds binary bytes, not "
                               f"{FORMATS[self._suffix]} text")
        if not line.endswith(("\n", "\r")) and self._own:
            if self._suffix != ".log" and line.strip():
                self.unterminated = self.number
                line += "\n"
            else:
                if line.strip():
                    self.cut = f"its last line ({self.number}) ends without a newline, so it was left out"
                raise StopIteration
        if self._suffix == ".log" and line.strip() and not line.lstrip().startswith("("):
            raise LogFileError(f"malformed log {self._name}: line {self.number} is not a candump -L line "
                               f"('(time) channel ID#DATA'): {line.strip()[:60]!r}; record with candump -L or hil log")
        if self._suffix == ".asc":
            word = line.strip().lower()
            self._blocks += word.startswith("begin triggerblock") - word.startswith("end triggerblock")
        return line

    def end(self) -> str | None:
        """Why the text looks cut, or None."""
        if self.cut is None and self._blocks > 0:
            return "its Begin Triggerblock has no End TriggerBlock line (a recording that was not closed)"
        if self.cut is None and self.unterminated and self.framed != self.unterminated and self._suffix != ".asc":
            return f"its last line ({self.unterminated}) ends without a newline and gives no frame, so it was left out"
        return self.cut

    def close(self) -> None:
        if self._own:
            self._text.close()


class _Reads(io.RawIOBase):
    """A binary file whose short reads are counted: python-can's BLF reader stops quietly at a
    cut object, which shows here as a read that got less than it asked for before the end."""

    def __init__(self, raw: Any) -> None:
        super().__init__()
        self._raw = raw
        self.short: list[tuple[int, int]] = []

    def readable(self) -> bool:
        return True

    def read(self, n: int = -1) -> bytes:
        data = self._raw.read(n)
        if n > 0 and len(data) < n:
            self.short.append((n, len(data)))
        return data

    def cut(self) -> bool:
        """A short read with data, or more than the single empty one at the clean end."""
        return len(self.short) > 1 or any(got for _, got in self.short)

    def close(self) -> None:
        self._raw.close()
        super().close()


def _open_reader(p: Path | None, suffix: str, gz: bool) -> tuple[Any, Any, _Gunzip | None]:
    """``(reader, watch, gunzip)``: the python-can reader, the :class:`_Lines` or :class:`_Reads` it
    reads through (None for SQLite/MF4), the decompressor of a ``.gz``."""
    cls = can.io.player.MESSAGE_READERS[suffix]
    gunzip = _Gunzip(p) if gz and p is not None else None
    if suffix in _TEXT:
        if p is None:
            text: Any = sys.stdin
        elif gunzip is not None:
            text = io.TextIOWrapper(io.BufferedReader(gunzip), encoding="utf-8", errors="replace", newline="")
        else:
            text = p.open("r", encoding="utf-8", errors="replace", newline="")
        watch: Any = _Lines(text, "-" if p is None else str(p), suffix, p is not None)
        return cls(watch), watch, gunzip
    if suffix == ".blf":
        watch = _Reads(gunzip if gunzip is not None else p.open("rb"))  # type: ignore[union-attr]
        return cls(watch), watch, gunzip
    return cls(str(p)), None, None


def _cut(p: Path | None, reader: Any, watch: Any, gunzip: _Gunzip | None) -> str | None:
    """Why the file just read looks truncated, or None."""
    if gunzip is not None and gunzip.cut:
        return "its compressed data ends before the end-of-stream marker"
    if isinstance(watch, _Lines):
        return watch.end()
    if isinstance(watch, _Reads):
        size = p.stat().st_size if p is not None and gunzip is None else None
        if size is not None and getattr(reader, "file_size", 0) > size:
            return f"its header says {reader.file_size} bytes, the file has {size}"
        if watch.cut():
            return "its last object is cut off"
    return None


def read_log(path: str | Path, on_truncated: Callable[[str], None] | None = None) -> Iterator[can.Message]:
    """The frames of a log in file order, through python-can's readers (any suffix ``can.LogReader``
    reads, also gzip-compressed: ``.asc.gz``, ``.log.gz``, ...). ``'-'``: candump ``-L`` lines on
    standard input.

    A truncated file (a recording killed mid-write, a file cut in a copy: a text log's last line
    without newline, an ASC file without its ``End TriggerBlock``, a BLF file cut inside an object
    or shorter than its header says, a ``.gz`` cut before its end) is read up to the cut; then
    ``on_truncated`` gets one line saying so (when given; else the cut goes unsaid, as before).

    Raises
    ------
    LogFileError
        Unknown suffix, missing file, binary bytes in a text log, or a frame that does not parse
        (with its line or frame number); all in one line.
    """
    suffix, gz = log_format(path)
    p = None if str(path) == "-" else Path(path)
    if p is not None and not p.is_file():
        raise LogFileError(f"cannot read log {path}: no such file")
    fmt = FORMATS[suffix] + (" (gzip)" if gz else "")
    index = -1
    reader: Any = None
    watch: Any = None
    try:
        reader, watch, gunzip = _open_reader(p, suffix, gz)
        with reader:
            for index, msg in enumerate(reader):  # noqa: B007 - index used in the error
                if isinstance(watch, _Lines):
                    watch.framed = watch.number
                yield msg
            why = _cut(p, reader, watch, gunzip)
    except HilError:
        raise
    except (ValueError, IndexError, KeyError, can.CanError) as exc:
        if not (isinstance(watch, _Lines) and watch.unterminated and watch.number == watch.unterminated):
            raise _unreadable(path, fmt, watch, index, exc) from exc
        # the file's cut last line is what does not parse: a truncated log, read up to the cut
        why = f"its last line ({watch.number}) ends without a newline and does not parse, so it was left out"
    except (zlib.error, gzip.BadGzipFile) as exc:
        where = f" after frame {index + 1}" if index >= 0 else ""
        raise LogFileError(f"malformed log {path}: its gzip data is corrupt{where} (or it is not gzip-compressed)") from exc
    except sqlite3.Error as exc:
        raise LogFileError(f"malformed log {path}: not a {fmt} file ({_one_line(exc)})") from exc
    except (struct.error, EOFError, OSError, can.io.blf.BLFParseError, NotImplementedError, ImportError) as exc:
        raise _unreadable(path, fmt, watch, index, exc) from exc
    if index < 0 and p is not None and p.stat().st_size > 0:
        # the .asc and .trc readers skip what they cannot parse
        raise LogFileError(f"malformed log {path}: no CAN frame found in it "
                           + (f"({why})" if why else f"(is it a {fmt} file?)"))
    if why is not None and on_truncated is not None:
        on_truncated(f"log {path} is truncated: {why}; the {index + 1} frames before the cut were read")


def _unreadable(path: str | Path, fmt: str, watch: Any, index: int, exc: BaseException) -> LogFileError:
    """The one line for a frame the reader could not read: its line (a text log) or its number."""
    if isinstance(watch, _Lines) and watch.number:
        return LogFileError(f"malformed log {path}: line {watch.number} is not a {fmt} frame line: "
                            f"{watch.last.strip()[:60]!r}")
    what = _one_line(exc) if str(exc) else "corrupt data"
    return LogFileError(f"malformed log {path}: {fmt} frame {index + 2} unreadable: {what}")
