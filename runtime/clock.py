"""Monotonic nanosecond clocks: the only place the runtime reads or sleeps on time.

Everything that needs time takes a :class:`Clock` (time is injected, as simple-pid's
``time_fn``): nodes run on :class:`MonotonicClock`, unit tests on :class:`FakeClock`, which
never sleeps for real.

Both clocks count integer nanoseconds on a monotonic time base (``CLOCK_MONOTONIC`` for the
real one); wall-clock time (``time.time()``) is never used for timing.

>>> clock = FakeClock(start_ns=1_000)
>>> clock.sleep_until_ns(5_000)
>>> clock.now_ns()
5000
>>> clock.advance(250)
>>> clock.now_ns()
5250
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from .errors import RuntimeConfigError

__all__ = ["Clock", "MonotonicClock", "FakeClock", "DEFAULT_SPIN_NS"]

#: A sensible spin window for :class:`MonotonicClock` when sub-millisecond wake-up matters:
#: ``time.sleep`` typically overshoots by 50-150 us on a stock kernel.
DEFAULT_SPIN_NS = 200_000


@runtime_checkable
class Clock(Protocol):
    """What a periodic loop needs from a clock: read it, and sleep until an absolute time."""

    def now_ns(self) -> int:
        """Current time in integer nanoseconds on a monotonic time base."""
        ...

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Return no earlier than ``deadline_ns`` (immediately if it has already passed)."""
        ...


class MonotonicClock:
    """The real clock: ``time.monotonic_ns`` and ``time.sleep`` on the remaining time.

    Parameters
    ----------
    spin_ns
        If positive, sleep only until ``deadline - spin_ns`` and busy-wait the rest
        (trades up to ``spin_ns`` of CPU per wake-up for less wake-up latency).
        ``0`` (default) never spins: the wake-up is then as late as the kernel's timer
        slack and scheduler make it (about 50-150 us on a stock kernel).

    Notes
    -----
    CPython's ``time.sleep`` resumes after a signal handler returns (PEP 475), so a
    SIGINT that only sets a stop flag does not cut the sleep short; the stop is seen
    at the next tick, at most one period later.
    """

    __slots__ = ("spin_ns",)

    def __init__(self, spin_ns: int = 0) -> None:
        if spin_ns < 0:
            raise RuntimeConfigError(f"spin_ns must be >= 0; got {spin_ns}")
        self.spin_ns = int(spin_ns)

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        now = time.monotonic_ns
        remaining = deadline_ns - now()
        # time.sleep never returns early on Linux (absolute clock_nanosleep inside),
        # but loop anyway: rounding to float seconds may lose a few ns.
        while remaining > self.spin_ns:
            time.sleep((remaining - self.spin_ns) * 1e-9)
            remaining = deadline_ns - now()
        if self.spin_ns:
            while now() < deadline_ns:
                pass

    def __repr__(self) -> str:
        return f"MonotonicClock(spin_ns={self.spin_ns})"


class FakeClock:
    """A manual clock for tests: time moves only by :meth:`advance` and :meth:`sleep_until_ns`.

    Parameters
    ----------
    start_ns
        Initial reading.
    lateness
        Optional function ``lateness(deadline_ns) -> int`` giving extra nanoseconds (>= 0)
        added after every sleep, to simulate wake-up latency and overruns. Called once per
        :meth:`sleep_until_ns` call, with the deadline asked for.

    Attributes
    ----------
    sleeps
        Number of :meth:`sleep_until_ns` calls so far.
    """

    __slots__ = ("_now", "_lateness", "sleeps")

    def __init__(self, start_ns: int = 0, lateness: Callable[[int], int] | None = None) -> None:
        self._now = int(start_ns)
        self._lateness = lateness
        self.sleeps = 0

    def now_ns(self) -> int:
        return self._now

    def advance(self, ns: int) -> None:
        """Move time forward by ``ns`` >= 0 nanoseconds (e.g. to stand for work done)."""
        if ns < 0:
            raise RuntimeConfigError(f"a monotonic clock cannot go back; advance({ns}) asked")
        self._now += int(ns)

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Jump to ``max(now, deadline_ns)``, then add the injected lateness, if any."""
        self.sleeps += 1
        if deadline_ns > self._now:
            self._now = int(deadline_ns)
        if self._lateness is not None:
            extra = int(self._lateness(deadline_ns))
            if extra < 0:
                raise RuntimeConfigError(f"injected lateness must be >= 0 ns; got {extra}")
            self._now += extra

    def __repr__(self) -> str:
        return f"FakeClock(now_ns={self._now})"
