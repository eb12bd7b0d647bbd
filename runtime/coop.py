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
``(bus, take)`` with ``take(bus, msg)`` for each frame it receives. The buses' ``recv(0.0)`` must
return None only when nothing is queued for them (:class:`runtime.virtual.LocalVirtualBus`, what
:func:`runtime.bus.open_bus` opens for ``virtual``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

from .errors import LockstepStall

__all__ = ["run_lockstep", "LockstepStall"]


def run_lockstep(driver: Any, driver_bus: Any, followers: Sequence[tuple[Any, Callable[[Any, Any], None]]],
                 stop: Any, after_step: Iterable[Callable[[], Any]] = ()) -> int:
    """Step ``driver`` and ``followers`` from this thread until the driver is done or ``stop``
    (anything true when set, e.g. :class:`~runtime.node.StopFlag`); return the steps run.

    Raises
    ------
    LockstepStall
        A step whose answer never comes: every bus is empty and nobody has anything left to do
        (in threads the driver would wait for it until its time-out).
    """
    pumps = tuple(after_step)
    steps = 0
    while not driver.done and not stop:
        k = driver.begin_step(driver_bus)
        answered = False
        while not answered:
            moved = False
            for bus, take in followers:
                while (msg := bus.recv(0.0)) is not None:
                    take(bus, msg)
                    moved = True
            while (msg := driver_bus.recv(0.0)) is not None:
                moved = True
                if driver.take_frame(msg):
                    answered = True
                    break
            if not answered and not moved:
                raise LockstepStall(f"lockstep: no answer to step {k}: every node has taken all its frames "
                                    f"and none answered")
        driver.end_step()
        steps += 1
        for pump in pumps:
            pump()
    return steps
