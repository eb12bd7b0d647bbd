"""A CAN bus between processes of one host: AF_UNIX stream sockets in a directory (``hil-local``).

Where the kernel has no SocketCAN (no ``vcan0``, as in many containers), python-can's
``virtual`` bus only joins buses of one process, so a real-time run would put both nodes on one
GIL. :class:`LocalBus` joins separate processes instead: every member listens on its own stream
socket file in the channel's directory and keeps one connection to every other member (to itself
too with ``receive_own_messages=True``, as python-can's buses do); :meth:`~LocalBus.send` writes
one fixed-size record per frame to each connection, never waiting. A record is a 24-byte header
(the sender's monotonic send time in ns, its token, the arbitration ID, the flags: extended,
remote, error, FD, BRS, ESI; the DLC, the data length, and a per-receiver sequence number) and the
data, padded to 64 bytes.

Members: before each send a member looks at the directory's modification time (``fstat`` of
an open descriptor, no path lookup) and lists the directory again when it has changed, or changed
less than 50 ms ago (the file system stamps with a coarse clock: a member that joined within the
same tick as the last listing leaves the stamp as it was), and connects to the new members.

Receiving: the member accepts its incoming connections and reads all of them through one
``epoll`` (:meth:`~LocalBus.fileno` is its descriptor, readable whenever a frame or a new member
is waiting), each read taking what a connection holds (partial records kept for the next read).
Frames of one sender come in its order; when several connections held frames, they are merged by
their send times, so the frames of different senders come in the order they were sent. Each frame
is stamped with ``time.time()`` when :meth:`~can.BusABC.recv` takes it (a frame read with others
in one go, when it is taken; socketcan gives the kernel's receive stamp, on the same clock). Filters are python-can's, applied in software by
:meth:`can.BusABC.recv`. A member that vanished (its file gone, nothing listening on it, its
connection closed or reset: ``ENOENT``, ``ECONNREFUSED``, ``EPIPE``, ``ECONNRESET``) is dropped from
the sender's list, never an error.

Capacity: a stream socket holds frames up to its sender's send buffer (``SO_SNDBUF``, asked for
:data:`SEND_BUFFER_BYTES` and capped by the kernel at ``net.core.wmem_max``; each queued frame
costs the kernel about 768 bytes), not a count of datagrams (``net.unix.max_dgram_qlen``, 10 by
default, which lost frames of a reader 2 ms behind): :attr:`LocalBus.capacity` is the figure,
about 10 900 frames per sender with ``wmem_max`` at 4 MiB, 555 with the usual 208 KiB (vcan's
socket holds some hundreds). As on a CAN bus (and socketcan), a sender never waits for a slow
receiver: a receiver that far behind loses the frame (the sender counts it,
:attr:`LocalBus.undelivered`), sees the gap in its sequence numbers, counts it
(:attr:`LocalBus.dropped`) and says so in one ``warning:`` line on stderr when it shuts down, so a
lost frame is never silent.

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

import errno
import heapq
import os
import secrets
import select
import socket
import struct
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any

import can
from can.bus import BusABC, CanProtocol

__all__ = ["INTERFACE", "SEND_BUFFER_BYTES", "LocalBus", "channel_dir", "runtime_dir"]

#: the python-can interface name of :class:`LocalBus`
INTERFACE = "hil-local"

#: the send buffer asked for on each connection (the kernel caps it at ``net.core.wmem_max``)
SEND_BUFFER_BYTES = 4 << 20

#: a directory changed less than this long ago is listed again before each send
_SETTLE_NS = 50_000_000

# send time (ns, CLOCK_MONOTONIC), sender's token, arbitration ID, flags, DLC, data length; then the
# per-receiver sequence number (set for each receiver) and the data, padded to 64 bytes
_HEAD = struct.Struct("<QIIBBBx")
_HEADER = struct.Struct(_HEAD.format + "I")
_SEND_FLAGS = int(socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL)
_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
_RECORD = _HEADER.size + 64
_TRUESIZE = 768  # what the kernel counts against the send buffer for one queued record (6.x, measured)
_READ = 256 * _RECORD  # one read from one connection
_BACKLOG = 64
_VANISHED = (errno.ENOENT, errno.ECONNREFUSED, errno.EPIPE, errno.ECONNRESET)
_SUFFIX = ".sock"
_SUN_PATH_MAX = 107  # sizeof(sockaddr_un.sun_path) - 1 on Linux
_new = can.Message.__new__
_unpack = _HEADER.unpack_from


def _sent_ns(record: bytes) -> int:
    return int.from_bytes(record[:8], "little")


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
        self._peers: dict[str, socket.socket] = {}  # socket path -> our connection to it
        self._seq: dict[str, int] = {}  # the next sequence number to each member
        self._unsent: dict[str, bytes] = {}  # the rest of a record a write took only in part
        self._retry: set[str] = set()  # members whose backlog was full: connected at the next send
        self._dead: set[str] = set()
        self._conns: dict[int, socket.socket] = {}  # descriptor -> an accepted connection
        self._partial: dict[int, bytes] = {}  # descriptor -> the start of a record not yet complete
        self._queue: deque[bytes] = deque()  # records read and not yet taken
        self._last: dict[int, int] = {}  # the last sequence number from each sender (by token)
        self._mtime = -1
        self._dir_fd = -1
        self._epoll: Any = None
        self._waiting = -1  # an eventfd, readable while the queue holds frames: fileno() shows them too
        self._flagged = False
        #: frames sent to this member that it never got (its connection's buffer was full), from the gaps
        self.dropped = 0
        #: frames this member could not deliver to some receiver (that receiver counts them too)
        self.undelivered = 0
        try:
            self._dir.mkdir(mode=0o700, parents=True, exist_ok=True)
            self._dir_fd = os.open(self._dir, os.O_RDONLY | os.O_DIRECTORY)
            self._waiting = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
            self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        except OSError as exc:
            for fd in (self._dir_fd, self._waiting):
                if fd >= 0:
                    os.close(fd)
            raise can.CanInitializationError(f"cannot open hil-local channel {self._dir}: {exc}") from exc
        unready = self._own[:-len(_SUFFIX)] + ".new"  # not listed by the others until it listens
        try:
            self.socket.setblocking(False)
            self.socket.bind(unready)
            self.socket.listen(_BACKLOG)  # bound and not listening, it would refuse them: taken for dead
            os.rename(unready, self._own)
            self._listener = self.socket.fileno()
            self._epoll = select.epoll()
            self._epoll.register(self._listener, select.EPOLLIN)
            self._epoll.register(self._waiting, select.EPOLLIN)
        except OSError as exc:
            if self._epoll is not None:
                self._epoll.close()
            self.socket.close()
            _unlink(unready)
            _unlink(self._own)
            os.close(self._dir_fd)
            os.close(self._waiting)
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

    @property
    def capacity(self) -> int:
        """About how many frames one sender's connection to this member holds unread: the send
        buffer granted (``SO_SNDBUF`` as the kernel reports it) over what one queued record costs."""
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            return -(-probe.getsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF) // _TRUESIZE)  # below it: one more
        finally:
            probe.close()

    # -- members -----------------------------------------------------------------------------

    def _join(self, peer: str) -> None:
        """Connect to member ``peer`` (if it is still there)."""
        if peer in self._peers or peer in self._dead:
            return
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            sock.setblocking(False)
            sock.connect(peer)
        except BlockingIOError:  # its backlog is full (it has not accepted for a while): next time
            sock.close()
            self._retry.add(peer)
            return
        except OSError as exc:  # it left (ENOENT), or died without removing its file (ECONNREFUSED)
            sock.close()
            self._retry.discard(peer)
            self._dead.add(peer)
            if isinstance(exc, ConnectionRefusedError):
                _unlink(peer)  # nothing listens on it: a killed member's, never to be used again
            return
        self._retry.discard(peer)
        self._peers[peer] = sock
        self._seq[peer] = 0

    def _scan(self) -> None:
        """Join the members newly listed in the directory, when it may have changed."""
        mtime = os.fstat(self._dir_fd).st_mtime_ns
        if mtime == self._mtime and time.time_ns() - mtime >= _SETTLE_NS and not self._retry:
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
        """Forget member ``peer``, which vanished: closed its connection or died (a member closes
        its side only when it leaves, and a file name is never used twice, so its file goes too)."""
        self._dead.add(peer)
        self._peers.pop(peer).close()
        self._seq.pop(peer, None)
        self._unsent.pop(peer, None)
        if peer != self._own:
            _unlink(peer)

    def _vanished(self, peer: str, exc: OSError) -> None:
        if exc.errno not in _VANISHED:
            raise can.CanOperationError(f"hil-local send to {peer}: {exc}") from exc
        self._drop(peer)

    def _deliver_after_rest(self, peer: str, record: bytes) -> None:
        """``record`` to ``peer`` after the rest of a record a write took only in part (a stream must
        stay in step: never seen with records this small, but possible)."""
        data = self._unsent.pop(peer) + record
        try:
            sent = self._peers[peer].send(data, _SEND_FLAGS)
        except BlockingIOError:
            self._unsent[peer] = data[:-len(record)]
            self.undelivered += 1
            return
        except OSError as exc:
            self._vanished(peer, exc)
            return
        if sent < len(data):
            self._unsent[peer] = data[sent:]

    # -- frames ------------------------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every member now (never waits: ``timeout`` is not used)."""
        self._scan()
        flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
                 | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
                 | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator else 0))
        data = bytes(msg.data)
        head = _HEAD.pack(time.monotonic_ns(), self._token, msg.arbitration_id, flags, msg.dlc, len(data))
        body = data.ljust(64, b"\0")
        seq = self._seq
        for peer, sock in list(self._peers.items()):
            n = seq[peer]
            seq[peer] = (n + 1) & 0xFFFFFFFF
            record = head + n.to_bytes(4, "little") + body
            if self._unsent and peer in self._unsent:
                self._deliver_after_rest(peer, record)
                continue
            try:
                sent = sock.send(record, _SEND_FLAGS)
            except BlockingIOError:  # its buffer is full: it counts the gap
                self.undelivered += 1
                continue
            except OSError as exc:
                self._vanished(peer, exc)
                continue
            if sent < _RECORD:
                self._unsent[peer] = record[sent:]

    def _accept(self) -> list[int]:
        """Accept the waiting connections; return their descriptors."""
        fds = []
        while True:
            try:
                conn, _ = self.socket.accept()
            except (BlockingIOError, ConnectionAbortedError):
                return fds
            except OSError as exc:
                raise can.CanOperationError(f"hil-local accept on {self._own}: {exc}") from exc
            conn.setblocking(False)
            self._conns[conn.fileno()] = conn
            self._epoll.register(conn.fileno(), select.EPOLLIN)
            fds.append(conn.fileno())

    def _close(self, fd: int) -> None:
        self._epoll.unregister(fd)
        self._conns.pop(fd).close()
        self._partial.pop(fd, None)

    def _fill(self, timeout: float) -> None:
        """Read what is waiting (waiting up to ``timeout`` s, -1: for ever, for something to come)
        into the queue, the records of different senders merged by their send times."""
        events = self._epoll.poll(timeout)
        if not events:
            return
        listener = self._listener
        batches: list[Any] = []
        for fd, _ in events:
            if fd == listener:  # a new member's connection holds its first frames already
                for new in self._accept():
                    self._read(new, batches)
            elif fd != self._waiting:
                self._read(fd, batches)
        if len(batches) == 1:
            self._queue.extend(batches[0])
        elif batches:  # each in its sender's order: merged by send time
            self._queue.extend(heapq.merge(*batches, key=_sent_ns))

    def _read(self, fd: int, batches: list[Any]) -> None:
        """Add the complete records connection ``fd`` holds to ``batches`` (keep a partial one)."""
        conn = self._conns.get(fd)
        if conn is None:  # closed in this round
            return
        try:
            data = conn.recv(_READ)
        except BlockingIOError:
            return
        except ConnectionResetError:
            data = b""
        except OSError as exc:
            raise can.CanOperationError(f"hil-local receive on {self._own}: {exc}") from exc
        if not data:  # the sender left
            self._close(fd)
            return
        if self._partial and fd in self._partial:
            data = self._partial.pop(fd) + data
        size = len(data)
        if size == _RECORD:
            batches.append((data,))
            return
        whole = size - size % _RECORD
        if whole < size:
            self._partial[fd] = data[whole:]
        if whole:
            batches.append([data[i:i + _RECORD] for i in range(0, whole, _RECORD)])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        queue = self._queue
        if not queue:
            if timeout is None:
                while not queue:
                    self._fill(-1)
            else:
                self._fill(0)
                if not queue and timeout > 0:
                    deadline = time.monotonic() + timeout
                    while not queue:
                        left = deadline - time.monotonic()
                        if left <= 0:
                            return None, False
                        self._fill(left)
                if not queue:
                    return None, False
        record = queue.popleft()
        if queue:  # more read than taken: keep fileno() readable until they are taken
            if not self._flagged:
                os.eventfd_write(self._waiting, 1)
                self._flagged = True
        elif self._flagged:
            os.eventfd_read(self._waiting)
            self._flagged = False
        stamp = time.time()
        _, token, arb_id, flags, dlc, size, seq = _unpack(record)
        last = self._last.get(token, -1)
        if seq != (last + 1) & 0xFFFFFFFF:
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
        msg.data = bytearray(record[_HEADER.size:_HEADER.size + size])
        msg.channel = self.channel
        msg.is_rx = True
        return msg, False

    def fileno(self) -> int:
        """The ``epoll`` descriptor of the listening socket, every accepted connection and an eventfd
        set while frames already read wait in the bus's queue: readable whenever a frame (or a new
        member) waits, as a socketcan socket is (python-can's asyncio :class:`can.Notifier` takes one
        frame per readiness)."""
        return self._epoll.fileno()

    def shutdown(self) -> None:
        """Close the connections and the socket, remove this member's file, and a named channel's
        directory once it is empty."""
        if self._is_shutdown:
            return
        super().shutdown()
        _unlink(self._own)
        for sock in self._peers.values():
            sock.close()
        self._peers.clear()
        for conn in self._conns.values():
            conn.close()
        self._conns.clear()
        if self._epoll is not None:
            self._epoll.close()
        self.socket.close()
        os.close(self._dir_fd)
        os.close(self._waiting)
        if self.dropped:
            print(f"warning: hil-local {self.channel}: {self.dropped} frames sent to this member were lost "
                  "(it read too slowly: its connection's buffer was full)", file=sys.stderr)
        if self._named:
            try:
                self._dir.rmdir()
            except OSError:  # other members are still there
                pass

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []
