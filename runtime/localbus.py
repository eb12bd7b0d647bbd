"""A CAN bus between processes of one host: AF_UNIX datagram sockets in a directory (``hil-local``).

Where the kernel has no SocketCAN (no ``vcan0``, as in many containers), python-can's
``virtual`` bus only joins buses of one process, so a real-time run would put both nodes on one
GIL. :class:`LocalBus` joins separate processes instead: every member binds its own datagram
socket file in the channel's directory, and :meth:`~LocalBus.send` delivers one datagram per
frame to every other member (its own too with ``receive_own_messages=True``, as python-can's
buses do), each through a socket connected to that member (no path lookup per frame). A datagram
is a 14-byte header (a per-receiver sequence number, the sender's token, the arbitration ID, the
flags: extended, remote, error, FD, BRS, ESI; the DLC) and the data.

Members: before each send a member looks at the directory's modification time (``fstat`` of
an open descriptor, no path lookup) and lists the directory again when it has changed, or changed
less than 50 ms ago (the file system stamps with a coarse clock: a member that joined within the
same tick as the last listing leaves the stamp as it was).

The receiver stamps each frame with ``time.time()`` when it takes it from its socket (socketcan
gives the kernel's receive stamp, on the same clock). Filters are python-can's, applied in
software by :meth:`can.BusABC.recv`. A member that vanished (its file gone, or no socket bound
to it: ``ENOENT``, ``ECONNREFUSED``) is dropped from the sender's list, never an error.

A receiver's queue holds ``net.unix.max_dgram_qlen`` datagrams (10 by default). As on a CAN bus
(and socketcan), a sender never waits for a slow receiver: a receiver that far behind loses the
frame, sees the gap in its sequence numbers, counts it (:attr:`LocalBus.dropped`) and says so in
one ``warning:`` line on stderr when it shuts down, so a lost frame is never silent.

Channels: a path with a ``/`` is the directory itself (created, mode 0700); any other name is
a directory under :func:`runtime_dir` (``$XDG_RUNTIME_DIR`` or the temporary folder). The last
member to leave a named channel removes its directory.

Registered as python-can interface ``hil-local`` (entry point group ``can.interface``):

>>> import can
>>> a = can.Bus(interface="hil-local", channel="doc-localbus", ignore_config=True)
>>> b = LocalBus(channel="doc-localbus")
>>> a.send(can.Message(arbitration_id=0x123, data=b"\\x01\\x02", is_extended_id=False))
>>> got = b.recv(1.0)
>>> hex(got.arbitration_id), bytes(got.data), got.is_rx, a.recv(0.0)
('0x123', b'\\x01\\x02', True, None)
>>> a.shutdown(); b.shutdown()
"""

from __future__ import annotations

import os
import secrets
import select
import socket
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can
from can.bus import BusABC, CanProtocol

__all__ = ["INTERFACE", "LocalBus", "channel_dir", "runtime_dir"]

#: the python-can interface name of :class:`LocalBus`
INTERFACE = "hil-local"

#: a directory changed less than this long ago is listed again before each send
_SETTLE_NS = 50_000_000

_HEADER = struct.Struct("<IIIBB")  # sequence number, sender's token, arbitration ID, flags, DLC
_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_MAX_DATAGRAM = _HEADER.size + 64
_SUFFIX = ".sock"
_SUN_PATH_MAX = 107  # sizeof(sockaddr_un.sun_path) - 1 on Linux
_new = can.Message.__new__


def runtime_dir() -> Path:
    """The folder of named channels: ``$XDG_RUNTIME_DIR/hil-local``, else ``hil-local-UID`` in
    the temporary folder."""
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg and Path(xdg).is_dir():
        return Path(xdg) / "hil-local"
    return Path(tempfile.gettempdir()) / f"hil-local-{os.getuid()}"


def channel_dir(channel: str) -> Path:
    """The directory of ``channel``: itself when it is a path (has a ``/``), else one under
    :func:`runtime_dir`."""
    channel = str(channel)
    if not channel or channel in (".", ".."):
        raise can.CanInitializationError(f"hil-local channel {channel!r} is not a name or a directory")
    return Path(channel) if "/" in channel else runtime_dir() / channel


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


class LocalBus(BusABC):
    """One member of a ``hil-local`` channel (see the module docstring).

    Parameters
    ----------
    channel
        A name (a directory under :func:`runtime_dir`) or a directory path.
    can_filters
        python-can filter dicts, applied in software.
    receive_own_messages
        Whether this bus also receives the frames it sends.
    **kwargs
        Given to :class:`can.BusABC` (``bitrate`` is accepted and ignored: no bit rate of its
        own; wrap it in :class:`runtime.bitrate.BitrateBus` to emulate one).
    """

    def __init__(self, channel: str = "hil", can_filters: Any = None, receive_own_messages: bool = False,
                 **kwargs: Any) -> None:
        self._dir = channel_dir(channel)
        self._named = "/" not in str(channel)
        self._own = str(self._dir / f"{os.getpid()}-{secrets.token_hex(4)}{_SUFFIX}")
        if len(self._own.encode()) > _SUN_PATH_MAX:
            raise can.CanInitializationError(
                f"hil-local channel directory {self._dir} is too long for a socket path "
                f"({len(self._own.encode())} > {_SUN_PATH_MAX} bytes); use a shorter one")
        self.receive_own_messages = bool(receive_own_messages)
        self.channel_info = f"{INTERFACE} {self._dir}"
        self.channel = str(channel)
        self._token = secrets.randbits(32)
        self._peers: dict[str, socket.socket] = {}  # socket path -> a socket connected to it
        self._seq: dict[str, int] = {}  # the next sequence number to each member
        self._last: dict[int, int] = {}  # the last sequence number from each sender (by token)
        self._dead: set[str] = set()
        self._mtime = -1
        self._dir_fd = -1
        #: frames sent to this member that it never got (its queue was full), from the gaps
        self.dropped = 0
        #: frames this member could not deliver to some receiver (that receiver counts them too)
        self.undelivered = 0
        try:
            self._dir.mkdir(mode=0o700, parents=True, exist_ok=True)
            self._dir_fd = os.open(self._dir, os.O_RDONLY | os.O_DIRECTORY)
            self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        except OSError as exc:
            if self._dir_fd >= 0:
                os.close(self._dir_fd)
            raise can.CanInitializationError(f"cannot open hil-local channel {self._dir}: {exc}") from exc
        try:
            self.socket.bind(self._own)
        except OSError as exc:
            self.socket.close()
            os.close(self._dir_fd)
            raise can.CanInitializationError(f"cannot open hil-local channel {self._dir}: {exc}") from exc
        self._can_protocol = CanProtocol.CAN_FD
        try:
            super().__init__(channel=channel, can_filters=can_filters, **kwargs)
            if self.receive_own_messages:
                self._join(self._own)
        except BaseException:
            self._is_shutdown = False
            self.shutdown()
            raise

    # -- members -----------------------------------------------------------------------------

    def _join(self, peer: str) -> None:
        """Connect a socket to member ``peer`` (if it is still there)."""
        if peer in self._peers or peer in self._dead:
            return
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.connect(peer)
        except OSError as exc:  # it left (ENOENT), or died without removing its file (ECONNREFUSED)
            sock.close()
            self._dead.add(peer)
            if isinstance(exc, ConnectionRefusedError):
                _unlink(peer)  # nothing is bound to it: a killed member's, never to be used again
            return
        self._peers[peer] = sock

    def _scan(self) -> None:
        """Join the members newly listed in the directory, when it may have changed."""
        mtime = os.fstat(self._dir_fd).st_mtime_ns
        if mtime == self._mtime and time.time_ns() - mtime >= _SETTLE_NS:
            return
        self._mtime = mtime
        try:
            names = [e.path for e in os.scandir(self._dir) if e.name.endswith(_SUFFIX)]
        except FileNotFoundError:
            return
        for peer in names:
            if peer != self._own and peer not in self._peers:
                self._join(peer)

    def _drop(self, peer: str) -> None:
        self._dead.add(peer)
        self._peers.pop(peer).close()
        self._seq.pop(peer, None)

    def _deliver(self, peer: str, tail: bytes) -> None:
        """One datagram (its sequence number, then ``tail``) to ``peer``, never waiting."""
        n = self._seq.get(peer, 0)
        self._seq[peer] = (n + 1) & 0xFFFFFFFF
        try:
            self._peers[peer].send(n.to_bytes(4, "little") + tail, socket.MSG_DONTWAIT)
        except BlockingIOError:  # its queue is full: it counts the gap
            self.undelivered += 1
        except (ConnectionRefusedError, FileNotFoundError):  # it left (or was killed: its file goes too)
            self._drop(peer)
            _unlink(peer)
        except OSError as exc:
            raise can.CanOperationError(f"hil-local send to {peer}: {exc}") from exc

    # -- frames ------------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every member now (never waits: ``timeout`` is not used)."""
        self._scan()
        flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
                 | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
                 | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
        tail = _HEADER.pack(0, self._token, msg.arbitration_id, flags, msg.dlc)[4:] + bytes(msg.data)
        for peer in list(self._peers):
            self._deliver(peer, tail)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        sock = self.socket
        try:
            if timeout is not None and timeout > 0 and not select.select([sock], [], [], timeout)[0]:
                return None, False
            data = sock.recv(_MAX_DATAGRAM, 0 if timeout is None else socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None, False
        except OSError as exc:
            raise can.CanOperationError(f"hil-local receive on {self._own}: {exc}") from exc
        stamp = time.time()
        seq, token, arb_id, flags, dlc = _HEADER.unpack_from(data)
        last = self._last.get(token)
        if last is not None and seq != (last + 1) & 0xFFFFFFFF:
            self.dropped += (seq - last - 1) & 0xFFFFFFFF
        self._last[token] = seq
        msg = _new(can.Message)
        msg.timestamp = stamp
        msg.arbitration_id = arb_id
        msg.is_extended_id = bool(flags & _EXTENDED)
        msg.is_remote_frame = bool(flags & _REMOTE)
        msg.is_error_frame = bool(flags & _ERROR)
        msg.is_fd = bool(flags & _FD)
        msg.bitrate_switch = bool(flags & _BRS)
        msg.error_state_indicator = bool(flags & _ESI)
        msg.dlc = dlc
        msg.data = bytearray(data[_HEADER.size:])
        msg.channel = self.channel
        msg.is_rx = True
        return msg, False

    def fileno(self) -> int:
        return self.socket.fileno()

    def shutdown(self) -> None:
        """Close the sockets, remove this member's file, and a named channel's directory once it is empty."""
        if self._is_shutdown:
            return
        super().shutdown()
        for sock in self._peers.values():
            sock.close()
        self._peers.clear()
        self.socket.close()
        os.close(self._dir_fd)
        if self.dropped:
            print(f"warning: hil-local {self.channel}: {self.dropped} frames sent to this member were lost "
                  "(it read too slowly: its queue was full)", file=sys.stderr)
        _unlink(self._own)
        if self._named:
            try:
                self._dir.rmdir()
            except OSError:  # other members are still there
                pass

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []
