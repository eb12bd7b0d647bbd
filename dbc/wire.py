"""The data frame as python-can's :class:`can.Message`, made in one place for every sender of the contract.

:func:`data_frame` is what ``can.Message(arbitration_id=..., is_extended_id=False, data=data,
is_fd=is_fd, bitrate_switch=is_fd)`` makes, its fields set one by one (the constructor's keyword
handling is a good part of a frame's cost at 1 kHz); the codec's encoders and the SecOC signer
(:meth:`~hil_suspension.dbc.guard.SecOcGuard.sign`) make their frames with it. Generated encoders that
make the frame inline (one call less on the ECU's hot path) splice :func:`message_lines`, the same
lines :func:`data_frame` is compiled from.
"""

from __future__ import annotations

from typing import Any

import can

__all__ = ["MESSAGE_NS", "data_frame", "message_lines"]

#: the names :func:`message_lines` reads (a generated function's namespace takes them in)
MESSAGE_NS: dict[str, Any] = {"_w_new": can.Message.__new__, "_w_message": can.Message}


def message_lines(frame_id: str, data: str, is_fd: str, dlc: str, bitrate_switch: str) -> list[str]:
    """The body lines (indented 4 spaces) that bind ``msg`` to a data frame; the arguments are Python
    expressions of the caller's (``data`` is kept, not copied), evaluated once each, in this order."""
    return ["    msg = _w_new(_w_message)",
            "    msg.timestamp = 0.0",
            f"    msg.arbitration_id = {frame_id}",
            "    msg.is_extended_id = msg.is_remote_frame = msg.is_error_frame = msg.error_state_indicator = False",
            "    msg.channel = None",
            f"    msg.data = {data}",
            f"    msg.is_fd = {is_fd}",
            f"    msg.dlc = {dlc}",
            f"    msg.bitrate_switch = {bitrate_switch}",
            "    msg.is_rx = True"]


def _compile() -> Any:
    ns = dict(MESSAGE_NS)
    src = "\n".join(["def data_frame(frame_id, data, is_fd, dlc=None, bitrate_switch=None):",
                     *message_lines("frame_id", "data", "is_fd", "len(data) if dlc is None else dlc",
                                    "is_fd if bitrate_switch is None else bitrate_switch"),
                     "    return msg"])
    exec(compile(src, "<hil_suspension.dbc.wire.data_frame>", "exec"), ns)  # noqa: S102 - our own source
    return ns["data_frame"]


#: ``data_frame(frame_id, data, is_fd, dlc=None, bitrate_switch=None) -> can.Message``: an 11-bit data
#: frame carrying ``data`` (kept, not copied), DLC its length unless given, CAN FD when ``is_fd``,
#: bit-rate switch as ``is_fd`` unless given
data_frame = _compile()
