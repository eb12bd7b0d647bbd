"""The life cycle both nodes share: a stop flag, signal handlers, and a start/shutdown base.

>>> class Echo(Node):
...     def _start(self):
...         self.log = ["start"]
...     def _shutdown(self):
...         self.log.append("stop")
>>> with Echo() as node:
...     node.running
True
>>> node.shutdown()          # idempotent: nothing happens the second time
>>> node.log
['start', 'stop']
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import signal
import sys
import threading
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from .bus import open_bus
from .clock import Clock, MonotonicClock
from .errors import NodeStateError
from .rt import RtConfig, apply_rt, restore_scheduling, saved_scheduling

__all__ = ["StopFlag", "install_signal_handlers", "Node", "BusNode", "STATUS_INTERVAL_NS", "status_path", "recent_p99_us"]


class StopFlag:
    """A one-way "please stop" flag, like :class:`threading.Event`, safe to set from a signal handler.

    ``threading.Event`` guards its state with a non-reentrant lock: a signal handler that calls
    ``Event.set()`` while the main thread is inside ``Event.wait()`` of the same event can
    deadlock. This flag keeps its state in a plain attribute (set first, read without a lock)
    and wakes waiters through a condition on a *reentrant* lock, so a handler interrupting the
    main thread anywhere in :meth:`wait` or :meth:`set` cannot block.

    Attributes
    ----------
    reason
        Why it was set (``'SIGTERM'``, ``'requested'``, ...), ``None`` while not set.
    """

    __slots__ = ("_flag", "_cond", "reason")

    def __init__(self) -> None:
        self._flag = False
        self._cond = threading.Condition(threading.RLock())
        self.reason: str | None = None

    def set(self, reason: str = "requested") -> None:
        """Raise the flag and wake every waiter; later calls keep the first reason."""
        if self._flag:
            return
        self.reason = reason
        self._flag = True
        with self._cond:
            self._cond.notify_all()

    def is_set(self) -> bool:
        return self._flag

    def __bool__(self) -> bool:
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the flag is set or ``timeout`` seconds pass; return whether it is set."""
        if self._flag:
            return True
        with self._cond:
            return self._cond.wait_for(lambda: self._flag, timeout)

    def __repr__(self) -> str:
        return f"StopFlag(set={self._flag}, reason={self.reason!r})"


@contextlib.contextmanager
def install_signal_handlers(
    stop: StopFlag,
    signals: Iterable[signal.Signals] = (signal.SIGINT, signal.SIGTERM),
) -> Iterator[StopFlag]:
    """Within the block, SIGINT and SIGTERM set ``stop`` instead of killing the process.

    The previous handlers are restored on exit, also when the block raises. A *second*
    SIGINT while the flag is already set raises :class:`KeyboardInterrupt`, so a shutdown
    that hangs can still be broken with Ctrl-C. Python only lets the main thread install
    signal handlers; from any other thread this is a no-op that yields ``stop`` unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def _handler(signum: int, frame: FrameType | None) -> None:
        if signum == signal.SIGINT and stop.is_set():
            raise KeyboardInterrupt
        stop.set(signal.Signals(signum).name)

    previous: dict[signal.Signals, Any] = {}
    try:
        for sig in signals:
            previous[sig] = signal.signal(sig, _handler)
        yield stop
    finally:
        for sig, old in previous.items():
            # None: the old handler was not installed from Python; the default is the best guess
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


_NEW, _RUNNING, _STOPPED = "new", "running", "stopped"


class Node:
    """Base of everything that owns a bus, a thread or a process.

    Subclasses implement :meth:`_start` (open the bus, start threads) and :meth:`_shutdown`
    (stop and join them, close the bus). The base keeps the invariants:

    - nothing starts in the constructor; :meth:`start` (or ``with node:``) starts once;
    - :meth:`shutdown` is idempotent and thread-safe: only the first call runs
      :meth:`_shutdown`; a never-started node shuts down without calling it;
    - if :meth:`_start` raises, :meth:`_shutdown` is called to undo a partial start (so it
      must cope with half-built state) and the error propagates;
    - a background thread reports its exception with :meth:`report_error`; :meth:`check`
      re-raises the first one on the caller, and leaving the ``with`` block does too
      (after shutdown, unless another exception is already propagating).

    Subclasses that define ``__init__`` must call ``super().__init__()``.
    """

    #: Used in error messages; subclasses set e.g. ``'plant'`` or ``'ecu'``.
    name = "node"

    def __init__(self) -> None:
        self._state = _NEW
        self._state_lock = threading.Lock()
        self._error: BaseException | None = None

    # -- life cycle ----------------------------------------------------------------------

    def start(self) -> Node:
        """Start the node (once); return it."""
        with self._state_lock:
            if self._state == _RUNNING:
                raise NodeStateError(f"{self.name} is already running")
            if self._state == _STOPPED:
                raise NodeStateError(f"{self.name} was shut down and cannot be restarted; create a new one")
            self._state = _RUNNING
        try:
            self._start()
        except BaseException:
            self.shutdown()
            raise
        return self

    def shutdown(self) -> None:
        """Stop the node; only the first call does anything."""
        with self._state_lock:
            was = self._state
            self._state = _STOPPED
        if was == _RUNNING:
            self._shutdown()

    @property
    def running(self) -> bool:
        return self._state == _RUNNING

    @property
    def stopped(self) -> bool:
        return self._state == _STOPPED

    def __enter__(self) -> Node:
        return self.start()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.shutdown()
            self.check()
            return
        try:
            self.shutdown()
        except Exception as late:  # the block's own error is the cause: it propagates, this one is a note
            if isinstance(exc, BaseException):
                exc.add_note(f"{self.name}: shutting down after it also failed: {late}")

    # -- background errors -------------------------------------------------------------------

    def report_error(self, exc: BaseException) -> None:
        """Record an exception from a background thread (the first one is kept)."""
        with self._state_lock:
            if self._error is None:
                self._error = exc

    def check(self) -> None:
        """Re-raise the first exception reported by a background thread, if any."""
        if self._error is not None:
            raise self._error

    # -- for subclasses ------------------------------------------------------------------------

    def _start(self) -> None:
        """Acquire resources and start threads. Override."""

    def _shutdown(self) -> None:
        """Release everything :meth:`_start` acquired, even partially. Override."""

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} {self._state}>"


_gc_lock = threading.Lock()
_gc_users = 0


def _gc_freeze() -> int:
    """Freeze the collector's objects for a node loop; nodes in one process share the freeze
    (counted), so the first to finish does not unfreeze under the other. Returns the frozen count."""
    global _gc_users
    with _gc_lock:
        _gc_users += 1
        gc.freeze()
        return gc.get_freeze_count()


def _gc_unfreeze() -> None:
    global _gc_users
    with _gc_lock:
        _gc_users -= 1
        if _gc_users == 0:
            gc.unfreeze()


#: how often (wall time, on the node's clock) a node rewrites its status file: 4 times a second
STATUS_INTERVAL_NS = 250_000_000

#: samples the status's lateness p99 is taken over (the latest ones): a bounded cost per status
STATUS_WINDOW = 1024


def status_path(result: str | Path) -> Path:
    """The status file of the node whose result file is ``result``: ``plant.npz`` ->
    ``plant.status.json`` beside it (``hil run --live`` reads both nodes')."""
    result = Path(result)
    return result.with_name(f"{result.stem}.status.json")


def recent_p99_us(recorder: Any, window: int = STATUS_WINDOW) -> float | None:
    """p99 in microseconds of the latest ``window`` samples of a
    :class:`~runtime.timing.TimingRecorder` (None without samples; the sample at the 99 % rank,
    no interpolation): a status's figure, whose cost does not grow with the run."""
    n = recorder.count
    if not n:
        return None
    x = recorder._buf[max(0, n - window):n]
    k = min(len(x) - 1, int(0.99 * len(x)))
    return float(np.partition(x, k)[k]) / 1e3


#: the GIL switch interval (s) while a node's real-time loop runs (CPython's default is 5 ms): a
#: writer thread of the node (its status, the SecOC freshness store, the fault memory) that wants the
#: GIL when the loop wakes holds the loop for at most about this long
REALTIME_SWITCH_S = 1e-4


@contextlib.contextmanager
def realtime_switch_interval(seconds: float = REALTIME_SWITCH_S) -> Iterator[None]:
    """Within the block the process's GIL switch interval is ``seconds`` (:data:`REALTIME_SWITCH_S`).
    Nodes in one process share it (counted, as :func:`_gc_freeze`): the first sets it, the last to
    leave restores the interval from before the first, whichever order they leave in (two real-time
    nodes in threads left it at 0.1 ms when the plant left first)."""
    global _switch_users, _switch_before
    with _switch_lock:
        if _switch_users == 0:
            _switch_before = sys.getswitchinterval()
        _switch_users += 1
        sys.setswitchinterval(seconds)
    try:
        yield
    finally:
        with _switch_lock:
            _switch_users -= 1
            if _switch_users == 0:
                sys.setswitchinterval(_switch_before)


_switch_lock = threading.Lock()
_switch_users = 0
_switch_before = 0.005


def write_text_atomically(path: Path, text: str) -> None:
    """``text`` at ``path``, never half-written: a temporary file beside it (named by this process,
    so writers in several processes never share one), then ``os.replace``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_json_atomically(path: Path, data: Any, indent: int | None = None) -> None:
    """``data`` as JSON at ``path``, never half-written (:func:`write_text_atomically`)."""
    write_text_atomically(path, json.dumps(data, indent=indent) + ("" if indent is None else "\n"))


class _StatusWriter:
    """Writes the statuses a node loop hands it from its own thread, so the file system's time
    (hundreds of microseconds on a busy machine) is not the loop's; a status not yet written when
    the next comes is replaced by it."""

    def __init__(self, node: BusNode) -> None:
        self._node = node
        self._cond = threading.Condition()
        self._pending: dict[str, Any] | None = None
        self._closed = False
        self._thread = threading.Thread(target=self._loop, name=f"{node.name}-status", daemon=True)
        self._thread.start()

    def put(self, data: dict[str, Any]) -> None:
        with self._cond:
            self._pending = data
            self._cond.notify()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._pending is None and not self._closed:
                    self._cond.wait()
                data, self._pending = self._pending, None
                if data is None:
                    return
            self._node._write_status_file(data)

    def close(self) -> None:
        """Write what is pending, then stop."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._thread.join(10.0)


class BusNode(Node):
    """A node on one CAN bus: opens it at start (with its kernel filters) unless one was
    lent to it, closes what it opened at shutdown, then writes its result file.

    Subclasses implement :meth:`_serve` and :meth:`write_result`, and may set :attr:`rt`
    (the real-time options requested for the loop thread) before :meth:`run`, and :attr:`guard`
    (their SecOC layer, :class:`~hil_suspension.dbc.guard.SecOcGuard`), whose freshness values
    are saved at shutdown, so they survive a restart.

    A node with a result file also keeps a status file beside it (:func:`status_path`): what
    :meth:`status` returns, with ``node``, ``wall_ns`` (the node's clock), ``slot``, ``since_s``
    (seconds since the loop began) and ``done``,
    written atomically (a temporary file, then ``os.replace``; by a thread of its own while
    :meth:`run` runs) when the loop calls :meth:`tick_status` after each cycle and
    ``STATUS_INTERVAL_NS`` has passed on :attr:`clock`.
    Due times are whole multiples of the interval on the clock, so two nodes on one host's
    monotonic clock write in the same ``slot`` within a cycle of each other (their states can be
    compared: the ECU's estimate against the plant's truth). The check per cycle is one clock
    read and one comparison; taking a status, some tens of microseconds. A status that cannot be written stops the status, never the node
    (:attr:`status_error` says why).
    """

    guard: Any = None

    def __init__(self, bus_config: Any, bus: Any = None, filters: list[dict[str, Any]] | None = None,
                 result: str | None = None, rt: RtConfig | None = None, clock: Clock | None = None) -> None:
        super().__init__()
        #: the clock the status is timed on (injected in tests)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.status_file: Path | None = status_path(result) if result else None
        self.status_interval_ns = STATUS_INTERVAL_NS
        self.status_error: str | None = None
        self._status_due = 0
        self._status_start: int | None = None
        self._status_writer: _StatusWriter | None = None
        self.bus_config = bus_config
        self._bus = bus
        self._own_bus = bus is None
        self._filters = filters
        self._result = result
        self.rt = rt or RtConfig()
        #: what :func:`runtime.rt.apply_rt` reported (requested, granted, notes), plus the gc state
        self.rt_report: dict[str, Any] | None = None

    def _start(self) -> None:
        if self._bus is None:
            # a node that has a DBC contract refuses a schedule that does not fit an emulated bit rate
            self._bus = open_bus(self.bus_config, filters=self._filters, contract=getattr(self, "contract", None))

    def _shutdown(self) -> None:
        if self._own_bus and self._bus is not None:
            self._bus.shutdown()
        if self.guard is not None:
            self.guard.close()  # saves, and ends the freshness store's writer thread
        if self._result:
            self.write_result(self._result)

    def run(self, stop: StopFlag, ready: Any = None) -> None:
        """Start if needed, apply the real-time options to this thread, call ``ready()`` once
        listening, then :meth:`_serve` until done or ``stop`` (all of it :meth:`serving`)."""
        with self.serving(ready) as bus:
            self._serve(bus, stop)

    @contextlib.contextmanager
    def serving(self, ready: Any = None) -> Iterator[Any]:
        """Within the block the node serves its bus (yielded) from the calling thread: started if
        needed, the real-time options applied to this thread, ``ready()`` called once listening, the
        garbage collector's existing objects frozen (no long collections of start-up garbage in the
        loop), the status written by its thread; afterwards the thread goes back to normal
        scheduling and the final status is written. :meth:`run` serves its own loop in it; a
        cooperative scheduler (:mod:`runtime.coop`) steps several nodes inside theirs."""
        if not self.running:
            self.start()
        before = saved_scheduling()
        self.rt_report = apply_rt(self.rt)
        if ready is not None:
            ready()
        self.rt_report["gc_frozen_objects"] = _gc_freeze()
        self.write_status()
        self._status_writer = _StatusWriter(self) if self.status_file is not None else None
        try:
            yield self._bus
        finally:
            _gc_unfreeze()
            restore_scheduling(before)
            if self._status_writer is not None:
                self._status_writer.close()
                self._status_writer = None
            self.write_status(done=True)

    # -- status ------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """What the node is doing now, JSON-ready (small: it is written 4 times a second). Override."""
        return {}

    def tick_status(self) -> None:
        """Call once per cycle: when the status is due, takes it (:meth:`status`) and hands it to
        the writer thread while :meth:`run` runs (at once otherwise); else one clock read."""
        if self.clock.now_ns() >= self._status_due:
            self.write_status(background=self._status_writer is not None)

    def write_status(self, done: bool = False, background: bool = False) -> None:
        """Take the status now and write it (atomically; ``background``: by the writer thread);
        set the next due time."""
        if self.status_file is None:
            return
        now = self.clock.now_ns()
        if self._status_start is None:
            self._status_start = now
        interval = self.status_interval_ns
        slot = now // interval
        self._status_due = (slot + 1) * interval
        data = {"node": self.name, "wall_ns": now, "slot": slot, "since_s": (now - self._status_start) / 1e9,
                "done": done, **self.status()}
        if background and self._status_writer is not None:
            self._status_writer.put(data)
        else:
            self._write_status_file(data)

    def _write_status_file(self, data: dict[str, Any]) -> None:
        path = self.status_file
        if path is None:
            return
        try:
            write_json_atomically(path, data)
        except (OSError, TypeError, ValueError) as exc:
            self.status_error = f"{path}: {exc}"
            self.status_file = None  # the node goes on without a status

    def _serve(self, bus: Any, stop: StopFlag) -> None:
        raise NotImplementedError

    def write_result(self, path: str) -> None:
        raise NotImplementedError
