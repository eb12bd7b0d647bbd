"""python-can's in-process ``virtual`` bus, with the per-frame cost of a lock-step run taken out.

:class:`can.interfaces.virtual.VirtualBus` copies every sent frame once per receiver with
``copy.deepcopy`` (about 12 µs a copy on this project's host, so a frame seen by the other node
and the recorder costs some 60 µs from send to both receives, more than a node's compute), and
every ``recv(timeout=0.0)`` goes through BusABC's receive loop (two clock reads and a log call
per frame) and a blocking ``queue.Queue.get``. :class:`LocalVirtualBus` is that class with its
sending, its non-waiting receive and its queue made cheap, nothing else: :meth:`send` makes the
same independent copy per receiver (own ``data`` bytearray, the send time as stamp, ``channel``
and ``is_rx`` set as python-can sets them) field by field, a receive that does not wait pops the
queue's items without a lock, skipping the ones its filters refuse (python-can's ``recv(0.0)``
returns None at the first refused frame even when matching ones are queued behind it: here None
means empty), :meth:`LocalVirtualBus.take_all` takes the whole queue in one call (a scheduler's or a
recorder's), and a put takes the lock but wakes a waiting thread only when there is one. It
joins python-can's own channel table, so a plain ``VirtualBus`` on the same
channel (a test's listener, a tool) sends to it and receives from it as before.

>>> a = LocalVirtualBus(channel="doc-local")
>>> b = can.Bus(interface="virtual", channel="doc-local", ignore_config=True)
>>> a.send(can.Message(arbitration_id=0x123, data=b"\\x01\\x02", is_extended_id=False))
>>> got = b.recv(0.0)
>>> hex(got.arbitration_id), bytes(got.data), got.is_rx
('0x123', b'\\x01\\x02', True)
>>> b.send(can.Message(arbitration_id=0x7, data=b"\\x05", is_extended_id=False))
>>> bytes(a.recv(0.0).data), a.recv(0.0)
(b'\\x05', None)
>>> a.shutdown(); b.shutdown()
"""

from __future__ import annotations

import queue
import time
from typing import Any

import can
from can.bus import BusABC, CanProtocol
from can.interfaces.virtual import VirtualBus, channels, channels_lock

__all__ = ["LocalVirtualBus", "copy_frame"]

_new = can.Message.__new__
_STD_MASK = 0x7FF


def copy_frame(msg: can.Message, timestamp: float, channel: Any, is_rx: bool) -> can.Message:
    """An independent copy of ``msg`` (its own ``data``) with the stamp, channel and direction a
    receiver sees: what ``VirtualBus.send`` makes with ``deepcopy``, without its generic machinery."""
    new = _new(can.Message)
    new.arbitration_id = msg.arbitration_id
    new.is_extended_id = msg.is_extended_id
    new.is_remote_frame = msg.is_remote_frame
    new.is_error_frame = msg.is_error_frame
    new.dlc = msg.dlc
    new.data = bytearray(msg.data)
    new.is_fd = msg.is_fd
    new.bitrate_switch = msg.bitrate_switch
    new.error_state_indicator = msg.error_state_indicator
    new.timestamp = timestamp
    new.channel = channel
    new.is_rx = is_rx
    return new


class _LocalQueue(queue.Queue):
    """An unbounded :class:`queue.Queue` with a receiver's taking without the waiting machinery:
    :meth:`put` appends under the queue's lock and wakes a waiter only when one waits (a blocking
    ``get`` of a thread, which it serves as ``queue.Queue`` does); :meth:`take` pops without a lock
    (one reader per queue; ``deque.popleft`` is atomic). A plain ``VirtualBus`` on the channel puts
    into it as into its own queues."""

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        with self.mutex:
            self.queue.append(item)
            self.unfinished_tasks += 1
            if self.not_empty._waiters:  # type: ignore[attr-defined]  # nobody waits in lock-step
                self.not_empty.notify()

    def take(self) -> can.Message | None:
        """The oldest queued frame, or None when the queue is empty; never waits."""
        try:
            return self.queue.popleft()
        except IndexError:
            return None


class LocalVirtualBus(VirtualBus):
    """A :class:`~can.interfaces.virtual.VirtualBus` whose sends copy each frame cheaply and whose
    non-waiting receives do not block (see the module docstring); same channels, same semantics."""

    def __init__(self, channel: Any = "channel-0", receive_own_messages: bool = False,
                 preserve_timestamps: bool = False, **kwargs: Any) -> None:
        # VirtualBus.__init__ with its queue replaced by a _LocalQueue before it joins the channel
        # (swapping it afterwards could lose a frame sent meanwhile)
        BusABC.__init__(self, channel=channel, receive_own_messages=receive_own_messages, **kwargs)
        self.channel_id = channel
        self._can_protocol = kwargs.get("protocol", CanProtocol.CAN_20)
        self.channel_info = f"Virtual bus channel {channel}"
        self.receive_own_messages = receive_own_messages
        self.preserve_timestamps = preserve_timestamps
        self._open = True
        with channels_lock:
            self.channel = channels.setdefault(channel, [])
            self.queue: _LocalQueue = _LocalQueue()
            self.channel.append(self.queue)

    def _apply_filters(self, filters: Any) -> None:
        """Filters that each take one 11-bit ID (the contract's: ``extended`` False, the full mask)
        become a set of IDs, so a receive tests a frame with one lookup; python-can's own test
        (:meth:`~can.BusABC._matches_filters`) stays for any other filters."""
        plain = filters is not None and all(
            f.get("extended") is False and f.get("can_mask") == _STD_MASK for f in filters)
        self._std_ids = frozenset(f["can_id"] & _STD_MASK for f in filters) if plain else None

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """python-can's ``recv``; one that does not wait (``timeout <= 0``) takes the queued frames
        until one passes the filters, without BusABC's per-frame clock reads and log call, and gives
        None only when nothing that passes is queued (python-can's gives None at the first refused
        frame even when matching ones are queued behind it; a scheduler relies on None meaning empty)."""
        if timeout is None or timeout > 0.0:
            return super().recv(timeout)
        if not self._open:
            self._check_if_open()
        take = self.queue.take
        if self._filters is None:
            return take()
        ids = self._std_ids
        if ids is not None:  # what _matches_filters says of these filters: standard, ID in the set
            while (msg := take()) is not None and (msg.is_extended_id or (msg.arbitration_id & _STD_MASK) not in ids):
                pass
            return msg
        matches = self._matches_filters
        while (msg := take()) is not None and not matches(msg):
            pass
        return msg

    def take_all(self) -> list[can.Message]:
        """Every frame queued for this bus now that passes its filters, oldest first (an empty list
        when none), without waiting: what :meth:`recv` with ``timeout=0.0`` would give call after call
        until None, taken at once (one reader per bus: a recorder or a scheduler draining a queue)."""
        if not self._open:
            self._check_if_open()
        q = self.queue
        if not q.queue:
            return []
        with q.mutex:  # every put appends under it: nothing is put while the queue is copied
            got = list(q.queue)
            q.queue.clear()
        if self._filters is None:
            return got
        ids = self._std_ids
        if ids is not None:
            return [m for m in got if not m.is_extended_id and (m.arbitration_id & _STD_MASK) in ids]
        matches = self._matches_filters
        return [m for m in got if matches(m)]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        own, channel = self.queue, self.channel_id
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            copy = copy_frame(msg, timestamp, channel, bus_queue is not own)
            if type(bus_queue) is _LocalQueue:  # _LocalQueue.put, inlined (a frame's hot path)
                with bus_queue.mutex:
                    bus_queue.queue.append(copy)
                    bus_queue.unfinished_tasks += 1
                    if bus_queue.not_empty._waiters:  # type: ignore[attr-defined]
                        bus_queue.not_empty.notify()
                continue
            try:
                bus_queue.put(copy, True, timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
