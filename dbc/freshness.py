"""The SecOC freshness store: the latest freshness value sent and accepted per DataID, kept in a file.

What lets a node restart without reusing a freshness value (sender side, reserved ahead and fsync'd)
or accepting a replayed one (receiver side, saved where the caller chooses); see
:class:`FreshnessStore`. The only I/O of the SecOC layer besides the key file.
"""

from __future__ import annotations

import json
import os
import secrets
import threading
from pathlib import Path

from .background import LatestWriter
from .secoc import FV_MAX, SecOcError, _int

__all__ = ["FreshnessFileError", "FreshnessStore"]


class FreshnessFileError(SecOcError):
    """A freshness store file that cannot be read or written."""



class FreshnessStore:
    """The latest full FV sent and accepted per DataID, in a small JSON file (one file per process).

    Sender side, reserve ahead: the file holds a bound that every FV sent is at most. When a sender
    needs an FV above it, the store first writes (atomically, fsync'd) a new bound ``fv + reserve - 1``
    and only then lets the frame out; on load a sender resumes at bound + 1. So no crash, anywhere,
    can make a sender reuse a value, and the store writes by itself once per ``reserve`` frames per
    DataID. With ``prefetch`` (the default) the next reservation (``bound + reserve``) is written in a
    background thread once half of the current one is used (one write extends every DataID, each to at
    most 1.5 ``reserve`` above its last FV sent), so a sender normally never waits for the
    disk (it blocks only if it reaches the bound before that write is done). The price: a restart
    skips up to ``reserve`` values (1.5 ``reserve`` with prefetch), which the receivers must be able
    to follow, so keep it below the receivers' ``window`` (default 255 > 192).

    Receiver side: the latest accepted FV is kept in memory and written by :meth:`save`, at the points
    the caller chooses; after a restart a receiver refuses everything up to what was saved. Frames
    accepted after the last save could be replayed once after a crash: save where that matters (for
    a command message, e.g. after every accept). Save at least every ``window - reserve`` frames, or
    after a restart the sender may be out of the receiver's reach.

    Parameters
    ----------
    path
        The store's file (need not exist yet), e.g. :meth:`beside` the key.
    reserve
        FVs reserved per write on the sender side, >= 1.
    """

    VERSION = 1

    def __init__(self, path: str | os.PathLike, *, reserve: int = 128, prefetch: bool = True) -> None:
        self.path = Path(path)
        self.reserve = _int(reserve, "freshness reserve", 1, 1 << 32)
        self._tx_bound: dict[int, int] = {}  # persisted: every FV sent <= this
        self._tx: dict[int, int] = {}        # last FV sent, in memory
        self._rx: dict[int, int] = {}        # latest accepted FV
        self.writes = 0                      # files written (reservations and saves)
        self.waits = 0                       # sends that waited for a reservation's write (blocking)
        #: reserve the next range in a background thread once half of the current one is used
        self.prefetch = prefetch
        self._lock = threading.Lock()
        # the background writer: one long-lived thread (started at the first prefetch) that only does
        # the file's system calls, which release the GIL; the text is made on the caller's thread.
        # A thread per reservation held the sender's thread for 0.5-0.7 ms each time (its start, and
        # the Python it ran before its first system call), an overrun of a 1 ms loop every 128 frames
        self._writer = LatestWriter(self._write_reservation, "secoc-freshness")
        # this store's temporary file (named once: an abandoned store of the same file, a crash in a
        # test, may still be writing its own)
        self._tmp = self.path.parent / f".{self.path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp"
        self._load()

    @classmethod
    def beside(cls, key_path: str | os.PathLike, role: str, **kwargs) -> FreshnessStore:
        """The store ``<key file>.<role>.fv`` next to the key (one role per process, e.g. ``'plant'``)."""
        key_path = Path(key_path)
        if not role or not role.replace("-", "").replace("_", "").isalnum():
            raise SecOcError(f"freshness store role must be a plain name, got {role!r}")
        return cls(key_path.with_name(f"{key_path.name}.{role}.fv"), **kwargs)

    def _load(self) -> None:
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return
        except OSError as exc:
            raise FreshnessFileError(f"freshness store {self.path}: {exc.strerror or exc}") from None
        try:
            doc = json.loads(text)
            if doc.get("version") != self.VERSION:
                raise ValueError
            tx = {int(k): v for k, v in doc["tx"].items()}
            rx = {int(k): v for k, v in doc["rx"].items()}
            if any(type(v) is not int or not (0 <= k <= 0xFFFF and 0 <= v <= FV_MAX)
                   for d in (tx, rx) for k, v in d.items()):
                raise ValueError
        except (ValueError, TypeError, KeyError, AttributeError):
            raise FreshnessFileError(f"freshness store {self.path} is malformed (expected version "
                                     f"{self.VERSION} JSON with 'tx' and 'rx' DataID -> FV)") from None
        self._tx_bound, self._tx, self._rx = tx, dict(tx), rx

    def sender_start(self, data_id: int) -> int:
        """The FV a sender of ``data_id`` resumes from (its next frame carries this + 1)."""
        return self._tx.get(data_id, 0)

    def receiver_start(self, data_id: int) -> int:
        """The latest FV a receiver of ``data_id`` accepted, as stored (0 for none)."""
        return self._rx.get(data_id, 0)

    def sent(self, data_id: int, fv: int) -> None:
        """Record that ``fv`` is about to be sent; persists a new reservation first if it is beyond the
        bound (blocking), and starts the next one in the background once half of it is used."""
        if fv <= self._tx.get(data_id, 0):
            raise SecOcError(f"SecOC DataID 0x{data_id:04X}: freshness value {fv} was already used from {self.path}")
        bound = self._tx_bound.get(data_id, 0)
        if fv > bound:
            self._join()  # a reservation under way may cover it
            bound = self._tx_bound.get(data_id, 0)
            if fv > bound:
                self.waits += 1
                self._reserve(data_id, min(fv + self.reserve - 1, FV_MAX))  # durable before the frame leaves
        elif (self.prefetch and fv > bound - self.reserve // 2 and bound < FV_MAX
              and self._writer.idle):
            # a finished writer is collected here (its error re-raised); waiting for the sender to
            # reach its bound to do that left every second reservation to a blocking write
            self._join()
            # ahead of time, off the caller's thread: a sender at 1 kHz never waits for the disk. One
            # write extends every DataID past half of its reservation, not just this one: senders of
            # several messages at the same rate reach that point together, and a second prefetch
            # would find this one's writer busy and its DataID would block at its bound
            # (each to at most 1.5 reserves above its last FV sent, so a restart still skips no more)
            self._tx[data_id] = fv
            ahead = self.reserve + self.reserve // 2
            grow = {d: min(self._tx_bound[d] + self.reserve, sent + ahead, FV_MAX)
                    for d, sent in self._tx.items() if d in self._tx_bound}
            grow = {d: b for d, b in grow.items() if b > self._tx_bound[d]}
            self._submit(grow)
        self._tx[data_id] = fv

    def _reserve(self, data_id: int, new_bound: int) -> None:
        self._reserve_many({data_id: new_bound})

    def _reservation(self, new_bounds: dict[int, int]) -> tuple[dict[int, int], str]:
        """The bounds raised to ``new_bounds`` (never lowered) and the file's text with them."""
        bound = dict(self._tx_bound)
        for data_id, new_bound in new_bounds.items():
            bound[data_id] = max(new_bound, bound.get(data_id, 0))
        return bound, self._text(bound, dict(self._rx))

    def _reserve_many(self, new_bounds: dict[int, int]) -> None:
        """A reservation written now, on the caller's thread (the background writer is idle)."""
        self._write_reservation(self._reservation(new_bounds))

    def _submit(self, new_bounds: dict[int, int]) -> None:
        """Hand a reservation to the background writer (the file's text made here)."""
        self._writer.put(self._reservation(new_bounds))

    def _write_reservation(self, item: tuple[dict[int, int], str]) -> None:
        bound, text = item
        with self._lock:
            self._write_text(text)
            self._tx_bound = bound

    def close(self) -> None:
        """End the background writer once its reservation is written (its error raised here); the
        store stays usable (a later prefetch starts a new one)."""
        self._writer.close()

    def _wait_idle(self) -> None:
        """Wait until the background writer has nothing pending or under way."""
        self._writer.wait_idle()

    def _join(self) -> None:
        """Wait until the background writer is idle; its error, if any, is raised here."""
        self._writer.flush()

    def accepted(self, data_id: int, fv: int) -> None:
        """Record the latest accepted FV of ``data_id`` (in memory until :meth:`save`)."""
        if fv > self._rx.get(data_id, 0):
            self._rx[data_id] = fv

    def save(self) -> None:
        """Write the file atomically (temporary file, fsync, ``os.replace``, fsync of the folder)."""
        self._join()
        with self._lock:
            self._write(self._tx_bound, dict(self._rx))

    def _text(self, tx: dict[int, int], rx: dict[int, int]) -> str:
        doc = {"version": self.VERSION, "tx": {str(k): v for k, v in sorted(tx.items())},
               "rx": {str(k): v for k, v in sorted(rx.items())}}
        return json.dumps(doc) + "\n"

    def _write(self, tx: dict[int, int], rx: dict[int, int]) -> None:
        self._write_text(self._text(tx, rx))

    def _write_text(self, text: str) -> None:
        """``text`` as the store's file: a temporary file of this process (mode 0600), fsync,
        ``os.replace``, fsync of the folder; system calls only, so another thread runs meanwhile."""
        folder = self.path.parent
        tmp = self._tmp
        try:
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
                try:
                    os.write(fd, text.encode())
                    os.fsync(fd)
                finally:
                    os.close(fd)
                os.replace(tmp, self.path)
            except BaseException:
                tmp.unlink(missing_ok=True)
                raise
            dfd = os.open(folder, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError as exc:
            raise FreshnessFileError(f"freshness store {self.path}: cannot write: {exc.strerror or exc}") from None
        self.writes += 1

    def __repr__(self) -> str:
        return f"FreshnessStore({str(self.path)!r}, reserve={self.reserve})"
