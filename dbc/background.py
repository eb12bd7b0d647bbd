"""A thread that writes the latest of what it is handed: the file writes of a loop's thread, off it.

:class:`LatestWriter` calls ``write(item)`` on its own thread for the latest item :meth:`~LatestWriter.put`
(an item not yet written when the next comes is replaced by it); :meth:`~LatestWriter.flush` waits
until it is idle and raises a write's error on the caller's thread; :meth:`~LatestWriter.close` ends
the thread after its last write. The thread starts at the first item, so an owner that never writes
costs no thread. Used by the SecOC freshness store and the ECU's fault memory.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

__all__ = ["LatestWriter"]


class LatestWriter:
    """``write(item)`` for the latest item, on a thread named ``name``."""

    def __init__(self, write: Callable[[Any], None], name: str) -> None:
        self._write, self._name = write, name
        self._cond = threading.Condition()
        self._pending: Any = None
        self._has_pending = False
        self._busy = False
        self._closed = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None

    @property
    def idle(self) -> bool:
        """Nothing pending and nothing being written."""
        return not self._has_pending and not self._busy

    def put(self, item: Any) -> None:
        with self._cond:
            self._pending, self._has_pending = item, True
            if self._thread is None:
                self._closed = False
                self._thread = threading.Thread(target=self._loop, name=self._name, daemon=True)
                self._thread.start()
            self._cond.notify()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._has_pending and not self._closed:
                    self._cond.wait()
                if not self._has_pending:  # closed, nothing left to write
                    return
                item, self._pending, self._has_pending, self._busy = self._pending, None, False, True
            try:
                self._write(item)
            except BaseException as exc:  # raised on the owner's thread by the next flush
                self._error = exc
            with self._cond:
                self._busy = False
                self._cond.notify_all()

    def wait_idle(self) -> None:
        """Wait until nothing is pending or being written (a write's error stays for :meth:`flush`)."""
        with self._cond:
            while self._has_pending or self._busy:
                self._cond.wait()

    def flush(self) -> None:
        """:meth:`wait_idle`, then raise the error of a write that failed."""
        self.wait_idle()
        error, self._error = self._error, None
        if error is not None:
            raise error

    def close(self) -> None:
        """Write what is pending, then end the thread (a later :meth:`put` starts a new one);
        a write's error is raised here."""
        thread = self._thread
        if thread is not None:
            with self._cond:
                self._closed = True
                self._cond.notify_all()
            thread.join()
            self._thread = None
        self.flush()
