"""python-can's in-process ``virtual`` bus, with the per-frame cost of a lock-step run taken out.

:class:`can.interfaces.virtual.VirtualBus` copies every sent frame once per receiver with
``copy.deepcopy`` (about 12 µs a copy on this project's host, so a frame seen by the other node
and the recorder costs some 60 µs from send to both receives, more than a node's compute), and
every ``recv(timeout=0.0)`` goes through a blocking ``queue.Queue.get``. :class:`LocalVirtualBus`
is that class with two methods replaced, nothing else: :meth:`send` makes the same independent
copy per receiver (own ``data`` bytearray, the send time as stamp, ``channel`` and ``is_rx`` set
as python-can sets them) field by field, and a receive that does not wait takes the queue's items
without blocking, skipping the ones its filters refuse (python-can's ``recv(0.0)`` returns None at
the first refused frame even when matching ones are queued behind it: here None means empty). It joins python-can's own channel table, so a plain ``VirtualBus`` on the same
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
from can.interfaces.virtual import VirtualBus

__all__ = ["LocalVirtualBus", "copy_frame"]

_new = can.Message.__new__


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


class LocalVirtualBus(VirtualBus):
    """A :class:`~can.interfaces.virtual.VirtualBus` whose sends copy each frame cheaply and whose
    non-waiting receives do not block (see the module docstring); same channels, same semantics."""

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if timeout is not None and timeout <= 0.0:
            # python-can's recv(0.0) gives None at the first queued frame its filters refuse, with
            # more frames behind it; here None means the queue is empty (a scheduler relies on it)
            self._check_if_open()
            get, matches = self.queue.get_nowait, self._matches_filters
            try:
                while not matches(msg := get()):
                    pass
            except queue.Empty:
                return None, True
            return msg, True
        return super()._recv_internal(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        own, channel = self.queue, self.channel_id
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is own and not self.receive_own_messages:
                continue
            try:
                bus_queue.put(copy_frame(msg, timestamp, channel, bus_queue is not own), block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")
