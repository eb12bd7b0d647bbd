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


def write_candump(writer: CanutilsLogWriter, msgs: Iterable[can.Message]) -> None:
    """Write ``msgs`` to ``writer`` (a candump ``.log`` writer) in order, as its
    ``on_message_received`` would one by one, with one write to its file for the ordinary frames."""
    lines: list[str] = []
    write = writer.file.write
    last = writer.last_timestamp
    for msg in msgs:
        ts, channel = msg.timestamp, msg.channel
        if (last is None or ts is None or ts < last or msg.is_error_frame or type(channel) is not str
                or channel.isdigit()):
            if lines:  # the writer's own line goes after the ones before it
                write("".join(lines))
                lines.clear()
            writer.on_message_received(msg)
            last = writer.last_timestamp
            continue
        ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        eol = " R\n" if msg.is_rx else " T\n"
        if msg.is_remote_frame:
            lines.append(f"({ts:f}) {channel} {ident}#R{eol}")
        elif msg.is_fd:
            flags = (CANFD_BRS if msg.bitrate_switch else 0) | (CANFD_ESI if msg.error_state_indicator else 0)
            lines.append(f"({ts:f}) {channel} {ident}##{flags:X}{msg.data.hex().upper()}{eol}")
        else:
            lines.append(f"({ts:f}) {channel} {ident}#{msg.data.hex().upper()}{eol}")
    if lines:
        write("".join(lines))
