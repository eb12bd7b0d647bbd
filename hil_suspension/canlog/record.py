"""Recording a bus to a candump ``.log``, an ``.asc`` or a ``.blf`` (by suffix): ``hil log``'s library.

- :func:`record`: one recording, from opening the bus to closing the file, until a stop flag,
  a duration or a frame count; returns a :class:`Recording` (frames, reason, kernel drops).
- :class:`Recorder`: the loop itself on a bus and a writer the caller owns.
- :class:`BackgroundRecorder`: the same recorder in a thread, or pumped by the caller (``hil run``'s ``run.log``).
- :class:`LiveView`: the latest decoded value of each message, shown from its own thread.
- :class:`SimulatedStamps` (from :mod:`~hil_suspension.canlog.stamps`): stamps a lock-step run's frames
  with simulated time (``hil log --sim-time``, ``hil run``'s lock-step ``run.log``), so the log shows
  the run's real rhythm.

The file is flushed to the kernel after every batch read from the bus (what is queued, at
most 256 frames): a ``.log`` survives SIGKILL up to its last complete line (an ``.asc`` lacks
its closing line, a ``.blf`` loses its open container). A stop (the caller's signal handlers
set the flag) still writes the frames already queued, then closes the file.

Dropped frames are the ones the kernel counted while recording (:class:`Drops`): on
``socketcan`` the socket's receive-queue drops (``SO_MEMINFO``, the counter ``SO_RXQ_OVFL``
reports; python-can reads neither) and the interface's ``rx_dropped``; on ``hil-local`` the bus's
own count (its sequence gaps). Others report none.
"""

from __future__ import annotations

import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import can
from can.io.canutils import CanutilsLogWriter

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import check_int, check_number, one_line
from hil_suspension.runtime import BusConfig, Clock, MonotonicClock, Node, StopFlag, open_bus
from hil_suspension.runtime.localbus import INTERFACE as LOCAL_INTERFACE
from hil_suspension.runtime.localbus import LocalBus
from hil_suspension.runtime.process import Stall

from hil_suspension.canlog.candump import write_candump
from hil_suspension.canlog.stamps import SimulatedStamps  # noqa: F401  (exported here, as before)
from hil_suspension.canlog.logio import (Database, Decoder, check_writable, format_value, id_filters, open_writer,
                                         select)

#: most frames written between two flushes
MAX_BATCH = 256

#: steps between two writes of a recorder pumped by a cooperative lock-step run (:meth:`BackgroundRecorder.pump`)
PUMP_EVERY = 32

#: seconds a blocking ``recv`` waits before the stop flag and the deadline are looked at again
POLL_S = 0.1

#: least seconds between two calls of a recorder's ``progress``
PROGRESS_S = 0.25

#: receive buffer a recorder asks for: the contract's ~3000 frames/s for several seconds of a stalled
#: reader (a frame costs about 1 KiB of socket memory), so a busy machine does not overflow it
RECEIVE_BUFFER_BYTES = 16 << 20
#: largest receive buffer one can ask for (the kernel doubles it into an int)
MAX_RECEIVE_BUFFER_BYTES = (1 << 30) - 1

_SO_RCVBUFFORCE = 33  # linux/asm-generic/socket.h; as root, past net.core.rmem_max
_SO_MEMINFO = 55  # linux/socket.h; getsockopt gives u32 sk_meminfo[SK_MEMINFO_VARS]
_SK_MEMINFO_DROPS = 8
_SK_MEMINFO_VARS = 9


class RecordError(HilError, OSError):
    """The bus failed while recording (what was recorded is kept and closed)."""


# -- dropped frames ------------------------------------------------------------------------


def _socket_of(bus: can.BusABC) -> socket.socket | None:
    sock = getattr(bus, "socket", None)
    if sock is None:  # a wrapper such as runtime.bitrate.BitrateBus (--emulate-bitrate)
        sock = getattr(getattr(bus, "bus", None), "socket", None)
    return sock if isinstance(sock, socket.socket) else None


def socket_drops(bus: can.BusABC) -> int | None:
    """The kernel's drop counter of the bus's socket (``SO_MEMINFO``), None when it has none."""
    sock = _socket_of(bus)
    if sock is None:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, _SO_MEMINFO, 4 * _SK_MEMINFO_VARS)
    except OSError:
        return None
    return struct.unpack(f"{len(raw) // 4}I", raw)[_SK_MEMINFO_DROPS] if len(raw) >= 4 * _SK_MEMINFO_VARS else None


def size_receive_buffer(bus: can.BusABC, nbytes: int) -> int | None:
    """Ask for an ``nbytes`` receive buffer on the bus's socket (SO_RCVBUFFORCE where allowed,
    else SO_RCVBUF, which the kernel caps at net.core.rmem_max); return what the kernel granted
    (it reports twice the request, its bookkeeping included), None when the bus has no socket."""
    sock = _socket_of(bus)
    if sock is None:
        return None
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_RCVBUFFORCE, nbytes)
    except OSError:  # not permitted: the capped request
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
        except OSError:
            pass
    return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)


def buffer_note(granted: int | None, asked: int) -> str:
    """``''``, or a note that the kernel granted less receive buffer than asked (the kernel reports
    twice what it grants)."""
    if granted is None or granted >= 2 * asked:
        return ""
    return (f"; receive buffer {granted // 2} bytes, not the {asked} asked (capped at net.core.rmem_max: "
            "run as root or raise it), so a slow reader drops sooner")


def interface_drops(channel: str, sys_net: Path = Path("/sys/class/net")) -> int | None:
    """``rx_dropped`` of network interface ``channel``, None when there is no such file."""
    try:
        return int((sys_net / channel / "statistics" / "rx_dropped").read_text().strip())
    except (OSError, ValueError):
        return None


@dataclass(frozen=True, slots=True)
class Drops:
    """Drop counters at one moment (None: not reported): on socketcan the kernel's, on ``hil-local``
    the bus's own count of the frames sent to it that it never got (:attr:`runtime.localbus.LocalBus.dropped`,
    from the gaps in each sender's sequence numbers) as the socket figure. python-can's virtual bus
    queues without limit: nothing to report."""

    socket: int | None
    interface: int | None
    source: str = "in the socket queue (SO_MEMINFO)"  #: where ``socket`` counts

    @classmethod
    def read(cls, bus: can.BusABC, config: BusConfig) -> Drops:
        if config.interface == LOCAL_INTERFACE:
            local = bus if isinstance(bus, LocalBus) else getattr(bus, "bus", None)  # BitrateBus wraps it
            dropped = local.dropped if isinstance(local, LocalBus) else None
            return cls(dropped, None, "in its hil-local connections (sequence gaps)")
        if config.interface != "socketcan":
            return cls(None, None)
        return cls(socket_drops(bus), interface_drops(config.channel))

    def since(self, before: Drops) -> Drops:
        def diff(a: int | None, b: int | None) -> int | None:
            return None if a is None or b is None else (a - b) % (1 << 32)  # u32 counters wrap
        return Drops(diff(self.socket, before.socket), diff(self.interface, before.interface), self.source)

    def describe(self, channel: str) -> str:
        parts = []
        if self.socket is not None:
            parts.append(f"{self.socket} {self.source}")
        if self.interface is not None:
            parts.append(f"{self.interface} by {channel} (rx_dropped)")
        return "dropped " + (", ".join(parts) if parts else "not reported by this interface")


# -- the live view -------------------------------------------------------------------------


class LiveView(Node):
    """Prints the latest frame of each selected message every ``interval_s`` from its own thread.

    The recorder only stores a reference per ID (:meth:`offer`); decoding and printing happen
    here, so a slow terminal never holds up the recording.
    """

    name = "live view"

    def __init__(self, database: Database, selection: dict[str, tuple[str, ...]], interval_s: float = 0.5,
                 out: TextIO | None = None) -> None:
        super().__init__()
        self._decoder = Decoder(Database(database.db, None, database.source), decode_choices=True)
        self._selection = selection
        self._interval = interval_s
        self._out = out if out is not None else sys.stdout
        self._latest: dict[int, can.Message] = {}
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.t0: float | None = None

    def offer(self, msg: can.Message) -> None:
        if self.t0 is None:
            self.t0 = msg.timestamp  # the view's times count from the first frame recorded
        self._latest[msg.arbitration_id] = msg

    def _start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="hil-log-view", daemon=True)
        self._thread.start()

    def _shutdown(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _loop(self) -> None:
        try:
            while not self._done.wait(self._interval):
                self.show()
        except BaseException as exc:  # re-raised on the caller by check()
            self.report_error(exc)

    def show(self) -> None:
        """Print one line per selected message seen since the start (latest value)."""
        latest = dict(self._latest)  # a snapshot; the recorder keeps writing into the original
        for fid in sorted(latest):
            d = self._decoder.decode(latest[fid])
            if d.name not in self._selection:
                continue
            values = " ".join(f"{s}={format_value(d.signals[s])}" for s in self._selection[d.name] if s in d.signals)
            print(f"{d.msg.timestamp - (self.t0 or 0.0):10.3f} {d.name:14s} {values or d.error}", file=self._out, flush=True)


def view_selection(database: Database, names: str) -> dict[str, tuple[str, ...]]:
    """What a :class:`LiveView` shows for comma-separated ``names`` (``''``: every message): a
    message name selects the whole message, a signal name that signal.

    Raises
    ------
    SelectionError
        A name that is neither a message nor a signal of the DBC.
    """
    wanted = [n.strip() for n in names.split(",") if n.strip()]
    msgs = {m.name for m in database.db.messages}
    messages = [n for n in wanted if n in msgs]
    signals = [n for n in wanted if n not in msgs]
    if signals:
        sel = select(database.db, None, ",".join(signals))  # raises on an unknown name
        for name in messages:
            sel[name] = select(database.db, name)[name]
        return sel
    return select(database.db, ",".join(messages) or None)


# -- recording -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class RecordStats:
    """What :meth:`Recorder.run` did."""

    frames: int
    duration_s: float
    flushes: int
    reason: str


class Recorder:
    """Reads ``bus`` and writes every frame to ``writer``, flushing after each batch.

    Parameters
    ----------
    bus, writer
        Owned by the caller (closed by the caller, also on error).
    clock
        For ``duration_s`` (a :class:`runtime.Clock`).
    view
        Optional :class:`LiveView` offered every frame.
    max_batch
        Most frames written between two flushes.
    stamps
        Optional: each frame goes through it before it is written (and offered to ``view``), e.g.
        :class:`SimulatedStamps`; None keeps the bus's wall-clock stamps.
    progress
        Optional: called with the frames written so far, at most every :data:`PROGRESS_S` seconds
        while recording and once at the end (e.g. to update a progress bar).
    """

    def __init__(self, bus: can.BusABC, writer: can.io.generic.MessageWriter, clock: Clock | None = None,
                 view: LiveView | None = None, max_batch: int = MAX_BATCH,
                 stamps: Callable[[can.Message], can.Message] | None = None,
                 progress: Callable[[int], None] | None = None) -> None:
        self.bus = bus
        self.stamps = stamps
        self.progress = progress
        self.writer = writer
        self.clock = clock if clock is not None else MonotonicClock()
        self.view = view
        self.max_batch = max_batch
        self.frames = 0
        self.flushes = 0
        self._unflushed = 0  # frames written by drain() since the last flush
        file = getattr(writer, "file", None)
        # text writers: flush the Python buffer to the kernel; BLF keeps its own containers
        self._flush = file.flush if isinstance(writer, can.io.generic.TextIOMessageWriter) and file else None

    def _write(self, msg: can.Message) -> None:
        if self.stamps is not None:
            msg = self.stamps(msg)
        self.writer.on_message_received(msg)
        self.frames += 1
        if self.view is not None:
            self.view.offer(msg)

    def flush(self) -> None:
        self._unflushed = 0
        if self._flush is not None:
            self._flush()
            self.flushes += 1

    def run(self, stop: StopFlag, duration_s: float | None = None, count: int | None = None) -> RecordStats:
        """Record until ``stop``, ``duration_s`` seconds or ``count`` frames, whichever comes first.

        On ``stop`` the frames already queued on the bus are still written (up to ``count``).
        """
        recv, write = self.bus.recv, self._write
        start = self.clock.now_ns()
        deadline = None if duration_s is None else start + int(duration_s * 1e9)
        reason = "stopped"
        left = count if count is not None else -1
        shown = start
        while True:
            if stop:
                reason = stop.reason or "stopped"
                break
            now = self.clock.now_ns()
            if deadline is not None and now >= deadline:
                reason = "duration"
                break
            timeout = POLL_S if deadline is None else min(POLL_S, (deadline - now) * 1e-9)
            msg = recv(timeout)
            if msg is None:
                continue
            write(msg)
            left -= 1
            batch = 1
            while batch < self.max_batch and left != 0:
                msg = recv(0.0)
                if msg is None:
                    break
                write(msg)
                left -= 1
                batch += 1
            self.flush()
            if self.progress is not None and self.clock.now_ns() - shown >= PROGRESS_S * 1e9:
                shown = self.clock.now_ns()
                self.progress(self.frames)
            if left == 0:
                reason = "count"
                break
        if reason not in ("count", "duration"):
            # what was queued before the stop (frames are stamped on the wall clock as they arrive):
            # on a bus that never goes quiet, draining "until empty" would never end
            stopped_at = time.time()
            while left != 0 and (msg := recv(0.0)) is not None and msg.timestamp <= stopped_at:
                write(msg)
                left -= 1
        self.flush()
        if self.progress is not None:
            self.progress(self.frames)
        return RecordStats(self.frames, (self.clock.now_ns() - start) * 1e-9, self.flushes, reason)

    def drain(self) -> int:
        """Write every frame queued on the bus now; return how many (no wait: for a caller that
        records from its own loop, e.g. a cooperative lock-step run every few steps). Flushed once
        ``max_batch`` frames are unflushed, as :meth:`run` flushes each batch of at most that many.

        On a bus that gives its queue at once (``take_all``: :class:`runtime.virtual.LocalVirtualBus`)
        into a candump ``.log`` without a live view, the frames are stamped and written a queue at a
        time (:func:`~hil_suspension.canlog.candump.write_candump`): the same lines, in the same order."""
        take_all = getattr(self.bus, "take_all", None)
        if take_all is None or self.view is not None or type(self.writer) is not CanutilsLogWriter:
            recv, write, n = self.bus.recv, self._write, 0
            while (msg := recv(0.0)) is not None:
                write(msg)
                n += 1
        else:
            stamps, n = self.stamps, 0
            restamp = getattr(stamps, "restamp", None)  # SimulatedStamps: a whole queue in one call
            while batch := take_all():
                if restamp is not None:
                    batch = restamp(batch)
                elif stamps is not None:
                    batch = [stamps(msg) for msg in batch]
                write_candump(self.writer, batch)
                n += len(batch)
            self.frames += n
        self._unflushed += n
        if self._unflushed >= self.max_batch:
            self.flush()
        return n


# -- one recording ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Recording:
    """What :func:`record` did.

    Attributes
    ----------
    path, bus
        The file written and the bus it was recorded from.
    stats
        The recorder's frames, duration, flushes and why it ended (``'count'``, ``'duration'``,
        or the stop flag's reason, e.g. ``'SIGTERM'``).
    drops
        The kernel's drop counts while recording (:meth:`Drops.describe`).
    receive_buffer, receive_buffer_asked
        The receive buffer the kernel granted (None: the bus has no socket) and the one asked
        for (:func:`buffer_note`).
    """

    path: Path
    bus: BusConfig
    stats: RecordStats
    drops: Drops
    receive_buffer: int | None
    receive_buffer_asked: int


def _open_recording_bus(config: BusConfig, receive_buffer: int,
                        ids: list[int] | None = None) -> tuple[can.BusABC, int | None, Drops]:
    """The bus opened to record (only ``ids`` when given), its receive buffer asked for, and the
    drop counters at the start; the buffer granted is returned."""
    bus = open_bus(config, filters=id_filters(ids))
    try:
        return bus, size_receive_buffer(bus, receive_buffer), Drops.read(bus, config)
    except BaseException:
        bus.shutdown()
        raise


def record(bus_config: BusConfig, path: str | Path, *, stop: StopFlag | None = None, duration_s: float | None = None,
           count: int | None = None, ids: list[int] | None = None, receive_buffer: int = RECEIVE_BUFFER_BYTES,
           view: LiveView | None = None, clock: Clock | None = None,
           stamps: Callable[[can.Message], can.Message] | None = None,
           progress: Callable[[int], None] | None = None) -> Recording:
    """Record ``bus_config``'s bus to ``path`` until ``stop`` is set, ``duration_s`` seconds or
    ``count`` frames, whichever comes first (none of them: until ``stop``).

    ``path``'s suffix picks the format (:data:`logio.WRITE_SUFFIXES`); it is checked before the bus
    is opened, and the file is created only once the bus is. ``ids`` records only those IDs (a
    kernel filter); ``receive_buffer`` is the socket receive buffer asked for; ``view`` (not started)
    is started for the recording, offered every frame and stopped after it; ``stamps`` (e.g.
    :class:`SimulatedStamps`) restamps every frame before it is written; ``progress`` is the
    :class:`Recorder`'s (frames written so far, now and then). Install the signal
    handlers that set ``stop`` before calling, so that a signal during the start also stops cleanly.

    Raises
    ------
    LogFileError
        An unknown suffix, or a file that cannot be created.
    RecordError
        The bus failed while recording; what was recorded is kept and the file closed.
    """
    path = Path(path)
    check_writable(path)  # before the bus: a bad name touches nothing
    if duration_s is not None:
        check_number(duration_s, "duration_s", unit="s", positive=True)
    if count is not None:
        check_int(count, "count", low=1)
    check_int(receive_buffer, "receive_buffer", low=1, high=MAX_RECEIVE_BUFFER_BYTES)
    stop = stop if stop is not None else StopFlag()
    bus, granted, before = _open_recording_bus(bus_config, receive_buffer, ids)
    try:
        writer = open_writer(path)
        recorder = Recorder(bus, writer, clock=clock, view=view, stamps=stamps, progress=progress)
        try:
            if view is not None:
                view.start()
            try:
                stats = recorder.run(stop, duration_s, count)
            except can.CanError as exc:
                raise RecordError(f"recording stopped by a bus error after {recorder.frames} frames "
                                  f"(kept in {path}): {one_line(exc)}") from exc
        finally:
            if view is not None:
                view.shutdown()
            writer.stop()
        drops = Drops.read(bus, bus_config).since(before)
    finally:
        bus.shutdown()
    if view is not None:
        view.check()
    return Recording(path, bus_config, stats, drops, granted, receive_buffer)


# -- in a thread -----------------------------------------------------------------------------


class BackgroundRecorder:
    """Records every frame on the bus to a candump ``.log`` (python-can's writer), in a thread, with
    ``hil log``'s recorder: flushed after every batch, so even a killed run keeps its log up to the
    last complete line. On socketcan its receive buffer is sized for the traffic
    (:data:`RECEIVE_BUFFER_BYTES`) and the kernel's drop counters are read before and
    after, so a frame lost by the recorder is counted in the report, never silent.

    ``stamps`` restamps every frame before it is written: :class:`SimulatedStamps` for a lock-step
    run (None: the wall-clock stamps of the bus).

    ``threaded=False`` starts no thread: the caller calls :meth:`pump` from its own loop (a
    cooperative lock-step run, once per step), which writes what is queued every ``pump_every``-th
    call (the frames, their stamps and their order do not depend on it: a lock-step run's
    ~3.3 frames a step then go to the file some hundred at a time, and the file is flushed every
    :data:`MAX_BATCH` frames, as in a thread), and :meth:`close` writes the rest."""

    def __init__(self, bus_config: BusConfig, path: Path, stall_s: float = 120.0,
                 stamps: Callable[[can.Message], can.Message] | None = None, *, threaded: bool = True,
                 pump_every: int = PUMP_EVERY) -> None:
        self.pump_every = check_int(pump_every, "pump_every", low=1)
        self._pumps = 0
        self._config = BusConfig(bus_config.interface, bus_config.channel, bus_config.bitrate)  # no emulation
        self.bus, self.receive_buffer, self._drops_before = _open_recording_bus(self._config, RECEIVE_BUFFER_BYTES)
        try:
            self.writer = can.Logger(str(path))
        except BaseException:
            self.bus.shutdown()
            raise
        self._stop = StopFlag()
        self._recorder = Recorder(self.bus, self.writer, stamps=stamps)
        self.stall_s = stall_s
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._record, name="recorder", daemon=True)
            self._thread.start()

    @property
    def frames(self) -> int:
        """Frames written so far."""
        return self._recorder.frames

    def _record(self) -> None:
        try:
            self._recorder.run(self._stop)
        except BaseException as exc:  # re-raised by close(): a truncated log is never silent
            self._error = exc

    def pump(self) -> int:
        """Without a thread: every ``pump_every``-th call, write what is queued now
        (:meth:`Recorder.drain`); return how many were written (0 on the other calls)."""
        self._pumps += 1
        if self._pumps < self.pump_every:
            return 0
        self._pumps = 0
        return self._drain()

    def _drain(self) -> int:
        try:
            return self._recorder.drain()
        except Exception as exc:  # re-raised by close(), as the thread's would be
            self._error = self._error or exc
            return 0

    def close(self) -> dict[str, Any]:
        """Write what is still queued, close the log and the bus; raise what the recorder hit.

        Returns what was recorded: frames, the kernel's drop counts while recording (None where
        the interface reports none: python-can's virtual bus queues without limit), the
        receive buffer granted and what the stamps are (``"simulated"`` or ``"wall"``)."""
        self._stop.set()
        # it writes what was queued before the stop (seconds of traffic on a slow machine): waited
        # for as long as it writes, given up after stall_s without a frame written
        if self._thread is None and self._error is None:
            self._drain()
            self._recorder.flush()
        written, stall = self._recorder.frames, Stall(self.stall_s)
        while self._thread is not None and self._thread.is_alive():
            self._thread.join(0.5)
            moved, written = self._recorder.frames != written, self._recorder.frames
            if stall.check(moved):
                raise RecordError(f"the CAN recorder wrote nothing for {self.stall_s:g} s after the stop; "
                               "run.log may be incomplete")
        drops = Drops.read(self.bus, self._config).since(self._drops_before)
        self.writer.stop()
        self.bus.shutdown()
        if self._error is not None:
            raise RecordError(f"recording run.log failed: {self._error}") from self._error
        return {"frames": self._recorder.frames, "dropped_socket": drops.socket,
                "dropped_interface": drops.interface, "receive_buffer_bytes": self.receive_buffer,
                "receive_buffer_asked_bytes": RECEIVE_BUFFER_BYTES,
                "stamps": "wall" if self._recorder.stamps is None else "simulated"}
