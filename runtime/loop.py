"""A periodic loop on absolute deadlines, counting skipped periods and overruns.

Semantics
---------
Deadlines are absolute and never drift: with ``t0`` the first deadline (by default
``clock.now_ns() + period_ns`` at :meth:`PeriodicLoop.start`, as cyclictest does),

    deadline(index) = t0 + index * period_ns

The next deadline is always the previous deadline plus the period, never "now + period"
(python-can's cyclic send task, cyclictest): wake-up jitter and work time do not
accumulate.

:meth:`PeriodicLoop.wait` serves one deadline per call. It sleeps until the pending deadline
``d`` (not at all if ``d`` has already passed) and returns a :class:`Tick` with
``lateness_ns = wake_ns - d`` measured against that deadline, honestly, however large.

**Missed periods (skipping, cyclictest style).** If at wake-up the loop is *more than one
period* late, the later deadlines that have also passed (``d + k*period < wake_ns``, k >= 1)
are not served by a burst of catch-up ticks: they are skipped. Their number is
``Tick.skipped`` of the tick being served, it is added to :attr:`PeriodicLoop.missed`, and
the next tick's index is ``index + 1 + skipped`` (the index always names the deadline, so
``deadline_ns == t0 + index * period_ns`` holds for every tick). A loop exactly one period
late (``wake_ns == d + period``) skips nothing: the next deadline is then due at once.

**Overruns.** A cycle overran when its work finished *after the next deadline the loop will
wait for* (strictly later). The work's end is the time of :meth:`PeriodicLoop.mark_done`,
or, if that was not called for the cycle, the time :meth:`PeriodicLoop.wait` is entered
next. Each cycle is counted at most once, in :attr:`PeriodicLoop.overruns`. An overrun
usually also makes the next tick late, and, if the work ran past further deadlines, makes
it skip them; a late *wake-up* alone (scheduler latency) counts as lateness and maybe as
missed periods, never as an overrun.

>>> from hil_suspension.runtime.clock import FakeClock
>>> clock = FakeClock()
>>> loop = PeriodicLoop(1_000_000, clock)            # 1 ms
>>> loop.wait()
Tick(index=0, deadline_ns=1000000, wake_ns=1000000, lateness_ns=0, skipped=0)
>>> clock.advance(3_500_000)                         # work took 3.5 ms
>>> loop.mark_done()                                 # finished after the next deadline (2 ms)
True
>>> loop.wait()                                      # serves 2 ms late, skips 3 ms and 4 ms
Tick(index=1, deadline_ns=2000000, wake_ns=4500000, lateness_ns=2500000, skipped=2)
>>> loop.wait().index, loop.missed, loop.overruns
(4, 2, 1)
"""

from __future__ import annotations

from dataclasses import dataclass

from .clock import Clock
from .errors import RuntimeConfigError
from .timing import TimingRecorder

__all__ = ["Tick", "PeriodicLoop"]


@dataclass(frozen=True, slots=True)
class Tick:
    """One served deadline of a :class:`PeriodicLoop`.

    Attributes
    ----------
    index
        Number of the deadline: ``deadline_ns == t0 + index * period_ns``; increases by
        ``1 + skipped`` from one tick to the next.
    deadline_ns
        The absolute deadline this tick serves.
    wake_ns
        Clock reading when :meth:`PeriodicLoop.wait` returned it.
    lateness_ns
        ``wake_ns - deadline_ns`` (>= 0 on a monotonic clock).
    skipped
        Later deadlines that had also passed at wake-up and will get no tick of their own.
    """

    index: int
    deadline_ns: int
    wake_ns: int
    lateness_ns: int
    skipped: int


class PeriodicLoop:
    """Absolute-deadline periodic timing for a node's main loop (see the module docstring).

    Parameters
    ----------
    period_ns
        Period in ns (> 0); read it from the DBC's cycle time, never a constant.
    clock
        Where time comes from; :class:`~runtime.clock.FakeClock` in tests.
    lateness_recorder
        Optional :class:`~runtime.timing.TimingRecorder` that gets every tick's ``lateness_ns``.

    Attributes
    ----------
    cycles
        Ticks served so far.
    missed
        Deadlines skipped so far (sum of ``Tick.skipped``).
    overruns
        Cycles whose work finished after the following deadline.
    """

    def __init__(
        self,
        period_ns: int,
        clock: Clock,
        *,
        lateness_recorder: TimingRecorder | None = None,
    ) -> None:
        if int(period_ns) <= 0:
            raise RuntimeConfigError(f"period_ns must be > 0; got {period_ns}")
        self.period_ns = int(period_ns)
        self.clock = clock
        self.lateness_recorder = lateness_recorder
        self.cycles = 0
        self.missed = 0
        self.overruns = 0
        self._t0: int | None = None
        self._next_index = 0
        self._next_deadline = 0
        self._done_pending = False  # a tick was served and its work end not yet judged

    # -- life cycle ------------------------------------------------------------------

    def start(self, first_deadline_ns: int | None = None) -> None:
        """Anchor the schedule: ``t0 = first_deadline_ns`` or ``clock.now_ns() + period_ns``.

        Called implicitly by the first :meth:`wait`. Calling it again re-anchors the
        schedule (index restarts at 0); the counters are kept.
        """
        t0 = self.clock.now_ns() + self.period_ns if first_deadline_ns is None else int(first_deadline_ns)
        self._t0 = t0
        self._next_index = 0
        self._next_deadline = t0
        self._done_pending = False

    def start_in_phase(self, phase_ns: int = 0) -> None:
        """Anchor the schedule on the clock's period grid: the first deadline is the earliest
        ``t >= now + period`` with ``t % period == phase_ns % period``. Two loops of the same period
        on one clock (CLOCK_MONOTONIC is shared by every process of a host) started this way keep
        that phase between them whenever each started: the plant at phase 0, the ECU half a period
        later, so a sensor set sent at the plant's deadline is there when the ECU wakes, not racing
        it (two free-running loops at a random phase leave the ECU 0 or 2 sets a cycle when they
        wake together)."""
        period = self.period_ns
        earliest = self.clock.now_ns() + period
        self.start(earliest + (phase_ns - earliest) % period)

    @property
    def started(self) -> bool:
        return self._t0 is not None

    @property
    def next_deadline_ns(self) -> int | None:
        """The deadline the next :meth:`wait` serves (``None`` before the schedule is anchored)."""
        return self._next_deadline if self._t0 is not None else None

    # -- per cycle ---------------------------------------------------------------------

    def mark_done(self) -> bool:
        """Declare the current cycle's work finished; return whether it overran.

        Only the first call per tick counts; later calls (and calls before the first tick)
        return ``False`` and change nothing.
        """
        if not self._done_pending:
            return False
        self._done_pending = False
        if self.clock.now_ns() > self._next_deadline:
            self.overruns += 1
            return True
        return False

    def wait(self) -> Tick:
        """Sleep until the pending deadline and return its :class:`Tick` (see module docstring)."""
        if self._t0 is None:
            self.start()
        clock = self.clock
        deadline = self._next_deadline
        now = clock.now_ns()
        if self._done_pending:  # previous cycle's work ends now: judge it
            self._done_pending = False
            if now > deadline:
                self.overruns += 1
        if now < deadline:
            clock.sleep_until_ns(deadline)
            now = clock.now_ns()
        lateness = now - deadline
        period = self.period_ns
        # deadlines d + k*period (k >= 1) strictly before `now` are skipped
        skipped = (lateness - 1) // period if lateness > period else 0
        index = self._next_index
        self._next_index = index + 1 + skipped
        self._next_deadline = deadline + (1 + skipped) * period
        self.missed += skipped
        self.cycles += 1
        self._done_pending = True
        if self.lateness_recorder is not None:
            self.lateness_recorder.record(lateness)
        return Tick(index, deadline, now, lateness, skipped)

    def __repr__(self) -> str:
        return (
            f"PeriodicLoop(period_ns={self.period_ns}, cycles={self.cycles}, "
            f"missed={self.missed}, overruns={self.overruns})"
        )
