"""Many frames at a time into python-can's candump ``.log`` writer, each line as the writer writes it.

:meth:`can.io.canutils.CanutilsLogWriter.on_message_received` builds and writes one line per frame
(some 5 µs a frame on this project's host, a lock-step run's ~3300 frames per simulated second).
:func:`write_candump` formats a batch of frames into the same lines and hands them to the writer's
file in one write: the ordinary frames (a data or remote frame, classical or FD, on a named channel,
stamped no earlier than the writer's first stamp) are formatted here exactly as python-can does; any
other frame (an error frame, no stamp, an earlier stamp, a numbered channel) goes through the writer
itself, after the lines before it, so the file is the same character for character.

>>> import io
>>> import can
>>> from can.io.canutils import CanutilsLogWriter
>>> frames = [can.Message(timestamp=1.5, arbitration_id=0x123, data=b"\\x01\\xab", is_extended_id=False,
...                       channel="vcan0", is_rx=True),
...           can.Message(timestamp=1.25, arbitration_id=0x1ABCDE, is_remote_frame=True, channel=0, is_rx=False)]
>>> ours, theirs = CanutilsLogWriter(io.StringIO()), CanutilsLogWriter(io.StringIO())
>>> write_candump(ours, frames)
>>> for m in frames:
...     theirs.on_message_received(m)
>>> ours.file.getvalue() == theirs.file.getvalue()
True
>>> print(ours.file.getvalue(), end="")
(1.500000) vcan0 123#01AB R
(1.500000) can0 001ABCDE#R T
"""

from __future__ import annotations

from collections.abc import Iterable

import can
from can.io.canutils import CANFD_BRS, CANFD_ESI, CanutilsLogWriter

__all__ = ["write_candump"]


#: the ID field of each 11-bit ID, formatted once
_STD_IDS = tuple(f"{i:03X}" for i in range(0x800))
#: the CAN FD flags digit by (bit-rate switch, error state indicator)
_FD_FLAGS = {(b, e): f"{(CANFD_BRS if b else 0) | (CANFD_ESI if e else 0):X}" for b in (False, True) for e in (False, True)}


def write_candump(writer: CanutilsLogWriter, msgs: Iterable[can.Message]) -> None:
    """Write ``msgs`` to ``writer`` (a candump ``.log`` writer) in order, as its
    ``on_message_received`` would one by one, with one write to its file for the ordinary frames.

    A line's head, ``(stamp) channel ``, is formatted once for the frames that share it (a lock-step
    log's frames of one step share their simulated stamp)."""
    lines: list[str] = []
    write = writer.file.write
    last = writer.last_timestamp
    head_ts = head_channel = None
    head = ""
    std_ids, fd_flags = _STD_IDS, _FD_FLAGS
    for msg in msgs:
        ts, channel = msg.timestamp, msg.channel
        if head_ts is None or ts != head_ts or channel is not head_channel:  # a new head (checked as it is made)
            if (last is None or ts is None or ts < last or type(channel) is not str or channel.isdigit()
                    or msg.is_error_frame):
                if lines:  # the writer's own line goes after the ones before it
                    write("".join(lines))
                    lines.clear()
                writer.on_message_received(msg)
                last = writer.last_timestamp
                head_ts = head_channel = None
                continue
            head, head_ts, head_channel = f"({ts:f}) {channel} ", ts, channel
        elif msg.is_error_frame:
            if lines:
                write("".join(lines))
                lines.clear()
            writer.on_message_received(msg)
            continue
        fid = msg.arbitration_id
        ident = f"{fid:08X}" if msg.is_extended_id else std_ids[fid] if 0 <= fid < 0x800 else f"{fid:03X}"
        eol = " R\n" if msg.is_rx else " T\n"
        if msg.is_remote_frame:
            lines.append(f"{head}{ident}#R{eol}")
        elif msg.is_fd:
            lines.append(f"{head}{ident}##{fd_flags[bool(msg.bitrate_switch), bool(msg.error_state_indicator)]}"
                         f"{msg.data.hex().upper()}{eol}")
        else:
            lines.append(f"{head}{ident}#{msg.data.hex().upper()}{eol}")
    if lines:
        write("".join(lines))
