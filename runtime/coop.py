"""A cooperative lock-step scheduler: the nodes of one process stepped from one thread.

In lock-step every node only ever reacts to frames (the ECU answers a step's last sensor frame,
the plant waits for that answer), so the order in which each node takes its frames is fixed by
the contract, not by thread scheduling. Threads add nothing there but their hand-offs (a wake-up
through a condition per frame, tens of microseconds each on a busy host) and a fight for the
GIL. :func:`run_lockstep` replaces them by one loop over the same buses and the same node code:
the driver (the plant) sends its step, every follower (the ECU) takes what is queued for it and
answers on its bus, the driver takes what is queued for it until its step's answer, then ends the
step; ``after_step`` (the recorder's pump) runs once per step. Each node sees the same frames in
the same order as with threads, so the results are the same bit for bit.

Protocols (duck-typed): the driver has ``done`` (every step run), ``begin_step(bus) -> k``,
``take_frame(msg) -> bool`` (True for the step's answer) and ``end_step()``; a follower is a pair
``(bus, take)`` with ``take(bus, msg)`` for each frame it receives (an exception it raises comes out
as :class:`FollowerFailed`, naming the follower, its cause the exception). The buses' ``recv(0.0)`` must
return None only when nothing is queued for them (:class:`runtime.virtual.LocalVirtualBus`, what
:func:`runtime.bus.open_bus` opens for ``virtual``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

from .errors import LockstepStall

__all__ = ["run_lockstep", "LockstepStall", "FollowerFailed"]


class FollowerFailed(Exception):
    """A follower's ``take`` raised (the exception is ``__cause__``): ``index`` is the follower's
    place in ``followers``, so the caller can name the node that failed."""

    def __init__(self, index: int) -> None:
        super().__init__(f"follower {index} failed")
        self.index = index


def run_lockstep(driver: Any, driver_bus: Any, followers: Sequence[tuple[Any, Callable[[Any, Any], None]]],
                 stop: Any, after_step: Iterable[Callable[[], Any]] = ()) -> int:
    """Step ``driver`` and ``followers`` from this thread until the driver is done or ``stop``
    (anything true when set, e.g. :class:`~runtime.node.StopFlag`); return the steps run.

    Raises
    ------
    LockstepStall
        A step whose answer never comes: every bus is empty and nobody has anything left to do
        (in threads the driver would wait for it until its time-out).
    FollowerFailed
        A follower's ``take`` raised (the exception is its ``__cause__``).
    """
    pumps = tuple(after_step)
    # the followers' frames taken a queue at a time where the bus can (LocalVirtualBus.take_all: the
    # same frames in the same order as recv(0.0) until None, without a call per frame)
    follow = [(_taker(bus), bus, take, i) for i, (bus, take) in enumerate(followers)]
    recv, begin, take_frame, end = driver_bus.recv, driver.begin_step, driver.take_frame, driver.end_step
    steps = 0
    while not driver.done and not stop:
        k = begin(driver_bus)
        answered = False
        while not answered:
            moved = False
            for take_all, bus, take, i in follow:
                while batch := take_all():
                    moved = True
                    try:
                        for msg in batch:
                            take(bus, msg)
                    except Exception as exc:  # named here, so that a follower needs no wrapper per frame
                        raise FollowerFailed(i) from exc
            while (msg := recv(0.0)) is not None:
                moved = True
                if take_frame(msg):
                    answered = True
                    break
            if not answered and not moved:
                raise LockstepStall(f"lockstep: no answer to step {k}: every node has taken all its frames "
                                    f"and none answered")
        end()
        steps += 1
        for pump in pumps:
            pump()
    return steps


def _taker(bus: Any) -> Callable[[], list[Any]]:
    """What takes every frame queued for ``bus`` at once: its ``take_all``, else ``recv(0.0)`` until
    None (one call per frame) gathered into a list."""
    take_all = getattr(bus, "take_all", None)
    if take_all is not None:
        return take_all

    def gather() -> list[Any]:
        out = []
        while (msg := bus.recv(0.0)) is not None:
            out.append(msg)
        return out
    return gather
