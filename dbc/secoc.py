"""AUTOSAR SecOC (Secure Onboard Communication): a truncated AES-128-CMAC and a freshness value per PDU.

E2E (:mod:`.e2e`) detects corruption; anyone who knows the DBC can compute its CRC. SecOC adds
authentication with a 128-bit key shared by the sender and the receivers of a message. Pure: no
bus, no clock, no thread; the only I/O is the key file. The freshness values a node sent and accepted
are kept across restarts by :class:`.freshness.FreshnessStore`.

Secured PDU (byte-aligned, AUTOSAR SecOC without the optional header)::

    Authentic PDU (payload) || truncated FV (ceil(fv_bits/8) bytes) || truncated MAC (mac_bits/8 bytes)

MAC = the ``mac_bits`` most significant bits of AES-128-CMAC (RFC 4493, from ``cryptography``) over
the DataToAuthenticator ``DataID (16 bit, big-endian) || Authentic PDU || full FV (64 bit, big-endian)``.
The FV on the wire is its ``fv_bits`` least significant bits, right-aligned in its bytes (the unused
high bits are 0; a frame with one set is rejected as BAD_MAC, so that no bit of a secured PDU can
be changed unnoticed). The default profile, 24-bit MAC and 8-bit FV, is AUTOSAR's SecOC profile 1
("24Bit-CMAC-8Bit-FV").

Freshness value construction on the receiver follows AUTOSAR SWS SecOC (document 654), R4.2.2
[SWS_SecOC_00094] (in R4.3 and later the same rule is the Freshness Value Manager's, SecOC profile 1):
if the received truncated FV is greater than the least significant bits of the latest accepted FV,
the FreshnessVerifyValue is the latest's most significant bits with the received bits; otherwise
the latest's most significant bits + 1 with the received bits. It is then accepted only when the
MAC verifies over it, it is newer than the latest and at most ``window`` above it.
Verification changes no state unless it returns OK: a forged frame cannot move the receiver.

With a truncated FV the reconstruction follows at most ``2**fv_bits - 1`` lost frames. After more (a
receiver that stalled, a bus that was down) a receiver built with ``verify_attempts`` N > 0 tries, once
the reconstructed value and the replay check have failed, the same truncated bits in each of the next N
FV ranges (``fv + k * 2**fv_bits``, k = 1..N), in the spirit of AUTOSAR's
``SecOCAuthenticationVerifyAttempts``: an authentic frame after up to ``(N + 1) * 2**fv_bits - 1``
lost ones is accepted again (OK, counted in :attr:`SecOcReceiver.resyncs`), as the sender's own
counter proves it fresh. The price: a forged frame costs N + 2 MACs instead of 2 (one more after
:meth:`SecOcReceiver.accept`, the usual frame's shortcut), and its chance of
passing grows from ``2**-mac_bits`` to ``(N + 1) * 2**-mac_bits`` (3e-7 for N = 4 with 24 bits). Beyond
that the message needs AUTOSAR's FV master sync, which this module does not provide.

>>> key = bytes(16)                                  # a test key; real ones come from generate_key_file
>>> tx = SecOcSender(key, 0x0123, SecOcProfile())
>>> rx = SecOcReceiver(key, 0x0123, SecOcProfile())
>>> pdu = tx.protect(b"\\x01\\x02\\x03\\x04")
>>> len(pdu), pdu[4]                                 # payload + 1 FV byte + 3 MAC bytes; FV 1
(8, 1)
>>> rx.verify(pdu)
(<SecOcStatus.OK: 0>, b'\\x01\\x02\\x03\\x04')
>>> rx.verify(pdu)[0].name                          # the same frame again
'REPLAYED'
"""

from __future__ import annotations

import enum
import hmac
import os
import secrets
import stat
from dataclasses import dataclass
from typing import Callable, Protocol
from pathlib import Path

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from .errors import HilError

__all__ = [
    "KEY_BYTES",
    "FV_MAX",
    "SecOcError",
    "KeyFileError",
    "SecOcProfile",
    "SecOcStatus",
    "SecOcKey",
    "cmac_aes128",
    "authenticator",
    "reconstruct_fv",
    "SecOcSender",
    "SecOcReceiver",
    "Freshness",
    "generate_key_file",
    "load_key",
]

KEY_BYTES = 16
"""AES-128: 16 key bytes, 32 hex digits in a key file."""

FV_MAX = (1 << 64) - 1
"""Largest freshness value (64 bits in the DataToAuthenticator)."""


class SecOcError(HilError, ValueError):
    """A SecOC value, key or freshness state that cannot be used."""


def _int(value: object, name: str, low: int, high: int | None = None) -> int:
    """``value`` as an exact int in ``low..high`` (no float on the way: FVs have 64 bits), or one SecOcError."""
    if isinstance(value, bool) or not hasattr(value, "__index__"):
        raise SecOcError(f"{name} must be a whole number, got {value!r}")
    n = value.__index__()
    if n < low or (high is not None and n > high):
        raise SecOcError(f"{name} must be in {low}..{'' if high is None else high}, got {n}")
    return n


class KeyFileError(SecOcError):
    """A key file that is missing, malformed, open to group or others, or already there (when creating)."""


@dataclass(frozen=True)
class SecOcProfile:
    """Lengths on the wire and the receiver's acceptance window.

    Parameters
    ----------
    mac_bits
        Truncated MAC length, 24..128 bits, a multiple of 8 (AUTOSAR profile 1: 24).
    fv_bits
        Truncated freshness value length, 8..64 bits (profile 1: 8); 64 sends the full FV.
    window
        A receiver accepts an FV at most this far above the latest accepted one,
        1..``2**fv_bits - 1`` (with a truncated FV nothing further can be reconstructed).
    """

    mac_bits: int = 24
    fv_bits: int = 8
    window: int = 255

    def __post_init__(self) -> None:
        _int(self.mac_bits, "SecOC mac_bits", 24, 128)
        if self.mac_bits % 8:
            raise SecOcError(f"SecOC mac_bits must be a multiple of 8, got {self.mac_bits}")
        _int(self.fv_bits, "SecOC fv_bits", 8, 64)
        _int(self.window, "SecOC window", 1, (1 << self.fv_bits) - 1)

    @property
    def fv_bytes(self) -> int:
        """Bytes of the truncated FV on the wire."""
        return (self.fv_bits + 7) // 8

    @property
    def mac_bytes(self) -> int:
        """Bytes of the truncated MAC on the wire."""
        return self.mac_bits // 8

    @property
    def trailer_bytes(self) -> int:
        """Bytes SecOC appends to the Authentic PDU."""
        return self.fv_bytes + self.mac_bytes

    def split(self, secured: bytes | bytearray) -> tuple[bytes, int, bytes]:
        """``(payload, truncated FV field, truncated MAC)`` of a secured PDU (unchecked; not its verification)."""
        if len(secured) < self.trailer_bytes:
            raise SecOcError(f"a secured PDU needs at least {self.trailer_bytes} bytes, got {len(secured)}")
        data = bytes(secured)
        end = len(data) - self.mac_bytes
        start = end - self.fv_bytes
        return data[:start], int.from_bytes(data[start:end], "big"), data[end:]


class SecOcStatus(enum.IntEnum):
    """Result of :meth:`SecOcReceiver.verify`."""

    OK = 0
    """Authentic and fresh: the payload may be used; its FV is now the latest."""
    BAD_MAC = 1
    """Not authentic (forged, corrupted, wrong key or DataID), or too many frames lost."""
    REPLAYED = 2
    """Authentic, but its FV is not newer than the latest accepted (a replay; also called stale)."""
    OUT_OF_WINDOW = 3
    """Authentic, but its FV is more than the window above the latest accepted."""
    BAD_LENGTH = 4
    """Shorter than the SecOC trailer, or not the receiver's expected length."""
    STALE = 2
    """Another name of REPLAYED."""

    @property
    def usable(self) -> bool:
        """True only for OK."""
        return self is SecOcStatus.OK


class SecOcKey:
    """A 128-bit key that never shows itself: ``repr``/``str`` print no key bytes."""

    __slots__ = ("_key", "source")

    def __init__(self, key: bytes | bytearray, source: str = "") -> None:
        if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
            raise SecOcError(f"a SecOC key is {KEY_BYTES} bytes (AES-128)")
        self._key = bytes(key)
        self.source = source  # where it came from (a path), for messages; never the key

    def cmac(self) -> cmac.CMAC:
        """A fresh AES-128-CMAC context keyed with this key."""
        return cmac.CMAC(algorithms.AES(self._key))

    def __repr__(self) -> str:
        return f"SecOcKey(<{KEY_BYTES * 8}-bit key{' from ' + self.source if self.source else ''}>)"

    __str__ = __repr__

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SecOcKey) and hmac.compare_digest(self._key, other._key)

    __hash__ = None  # equal by content, so not hashable by identity

    def __reduce__(self):  # no pickling a key into a file or a child by accident
        raise TypeError("a SecOcKey cannot be pickled; load it from its key file")


def _key(key: SecOcKey | bytes | bytearray) -> SecOcKey:
    return key if isinstance(key, SecOcKey) else SecOcKey(key)


def cmac_aes128(key: SecOcKey | bytes | bytearray, data: bytes | bytearray) -> bytes:
    """The full 16-byte AES-128-CMAC (RFC 4493) of ``data``."""
    c = _key(key).cmac()
    c.update(bytes(data))
    return c.finalize()


def _data_to_authenticator(data_id: int, payload: bytes | bytearray, fv: int) -> bytes:
    return data_id.to_bytes(2, "big") + bytes(payload) + fv.to_bytes(8, "big")


def _check_data_id(data_id: int) -> int:
    return _int(data_id, "SecOC DataID", 0, 0xFFFF)


def authenticator(key: SecOcKey | bytes | bytearray, data_id: int, payload: bytes | bytearray, fv: int,
                  mac_bits: int = 24) -> bytes:
    """The truncated MAC: the ``mac_bits`` most significant bits of CMAC(DataID || payload || FV)."""
    _check_data_id(data_id)
    if not 0 <= fv <= FV_MAX:
        raise SecOcError(f"a freshness value is 0..2**64-1, got {fv}")
    return cmac_aes128(key, _data_to_authenticator(data_id, payload, fv))[: mac_bits // 8]


def reconstruct_fv(latest: int, received: int, fv_bits: int) -> int:
    """The FreshnessVerifyValue from the latest accepted FV and the received truncated bits
    ([SWS_SecOC_00094]): always in ``latest + 1 .. latest + 2**fv_bits`` for a truncated FV; the
    received value itself when the full 64 bits are sent. May exceed :data:`FV_MAX` at the very end."""
    if fv_bits >= 64:
        return received
    mask = (1 << fv_bits) - 1
    msb = latest >> fv_bits
    if received > latest & mask:
        return (msb << fv_bits) | received
    return ((msb + 1) << fv_bits) | received


class _Mac:
    """A keyed CMAC context copied per frame (five times faster than keying a new one)."""

    __slots__ = ("_base", "_id", "_bytes")

    def __init__(self, key: SecOcKey | bytes | bytearray, data_id: int, mac_bytes: int) -> None:
        self._base = _key(key).cmac()
        self._id = _check_data_id(data_id).to_bytes(2, "big")
        self._bytes = mac_bytes

    def __call__(self, payload: bytes, fv: int) -> bytes:
        c = self._base.copy()
        c.update(self._id + payload + fv.to_bytes(8, "big"))
        return c.finalize()[: self._bytes]


class Freshness(Protocol):
    """What a sender and a receiver need of a store of freshness values across restarts
    (:class:`.freshness.FreshnessStore` is the project's, a file per process)."""

    def sender_start(self, data_id: int) -> int: ...
    def receiver_start(self, data_id: int) -> int: ...
    def sent(self, data_id: int, fv: int) -> None: ...
    def accepted(self, data_id: int, fv: int) -> None: ...


def _start(freshness: Freshness | int, data_id: int, side: str) -> tuple[Freshness | None, int]:
    if hasattr(freshness, "sender_start"):
        return freshness, (freshness.sender_start(data_id) if side == "tx" else freshness.receiver_start(data_id))
    return None, _int(freshness, "SecOC freshness value", 0, FV_MAX)


class SecOcSender:
    """Sender side: appends the truncated FV and MAC; one FV per frame, +1 each.

    Parameters
    ----------
    key
        The message's key (:func:`load_key`), or its 16 bytes.
    data_id
        The 16-bit DataID of the message (in the MAC, not on the wire).
    profile
        MAC and FV lengths.
    freshness
        The last FV used (the first frame carries this + 1; default 0, so FVs start at 1), or a
        :class:`~.freshness.FreshnessStore` that resumes above everything this DataID ever sent from it.
    """

    __slots__ = ("data_id", "profile", "trailer_bytes", "_mac", "_fv", "_store", "_fv_mask", "_fv_bytes")

    def __init__(self, key: SecOcKey | bytes | bytearray, data_id: int, profile: SecOcProfile | None = None,
                 freshness: Freshness | int = 0) -> None:
        self.profile = profile or SecOcProfile()
        self.data_id = _check_data_id(data_id)
        self._mac = _Mac(key, data_id, self.profile.mac_bytes)
        self._store, self._fv = _start(freshness, self.data_id, "tx")
        #: bytes :meth:`trailer` returns (the profile's, resolved once: it is asked per frame)
        self.trailer_bytes = self.profile.trailer_bytes
        self._fv_mask, self._fv_bytes = (1 << self.profile.fv_bits) - 1, self.profile.fv_bytes

    @property
    def freshness(self) -> int:
        """The last FV sent (or resumed from)."""
        return self._fv

    def protect(self, payload: bytes | bytearray) -> bytes:
        """``payload || truncated FV || truncated MAC`` with the next FV; advances it (and records it
        in the store, which persists a new reservation first when the last one is used up)."""
        data = bytes(payload)
        return data + self.trailer(data)

    def trailer(self, payload: bytes | bytearray) -> bytes:
        """``truncated FV || truncated MAC`` of ``payload`` with the next FV (what :meth:`protect`
        appends; advances the FV the same way)."""
        fv = self._fv + 1
        if fv > FV_MAX:
            raise SecOcError(f"SecOC DataID 0x{self.data_id:04X}: freshness values exhausted; use a new key")
        if self._store is not None:
            self._store.sent(self.data_id, fv)
        self._fv = fv
        return (fv & self._fv_mask).to_bytes(self._fv_bytes, "big") + self._mac(bytes(payload), fv)

    def __repr__(self) -> str:
        return f"SecOcSender(data_id=0x{self.data_id:04X}, {self.profile!r}, freshness={self._fv})"


class SecOcReceiver:
    """Receiver side: reconstructs the FV, verifies the MAC, refuses replays.

    Parameters
    ----------
    key, data_id, profile
        As the sender's.
    freshness
        The latest accepted FV (only newer ones are accepted; default 0), or a
        :class:`~.freshness.FreshnessStore` holding it from before a restart.
    payload_length
        If given, a secured PDU of any other length than ``payload_length + profile.trailer_bytes``
        is BAD_LENGTH.
    verify_attempts
        FV ranges beyond the reconstructed one tried after it failed (module docstring; 0: none, the
        plain [SWS_SecOC_00094] rule). Only for a truncated FV.

    Attributes
    ----------
    resyncs
        Frames accepted by one of the ``verify_attempts`` (more than ``2**fv_bits - 1`` lost before each).
    """

    __slots__ = ("data_id", "profile", "payload_length", "_mac", "_latest", "_store", "status", "_sizes",
                 "verify_attempts", "resyncs", "accept")

    def __init__(self, key: SecOcKey | bytes | bytearray, data_id: int, profile: SecOcProfile | None = None,
                 freshness: Freshness | int = 0, *, payload_length: int | None = None,
                 verify_attempts: int = 0) -> None:
        self.profile = profile or SecOcProfile()
        self.data_id = _check_data_id(data_id)
        self.payload_length = (None if payload_length is None else
                               _int(payload_length, "SecOC payload_length", 0))
        self._mac = _Mac(key, data_id, self.profile.mac_bytes)
        self._store, self._latest = _start(freshness, self.data_id, "rx")
        self.status: SecOcStatus | None = None  # of the last verify
        p = self.profile  # its lengths, resolved once (they are asked per frame)
        self._sizes = (p.trailer_bytes, p.fv_bytes, p.mac_bytes, p.fv_bits, p.window)
        self.verify_attempts = _int(verify_attempts, "SecOC verify_attempts", 0, 64) if p.fv_bits < 64 else 0
        self.resyncs = 0
        self.accept = self._acceptor()

    def _acceptor(self) -> Callable[[bytes], bool]:
        """``accept(secured) -> bool``: the usual frame at one MAC and no other call, for a receiver's hot
        path. True when :meth:`verify` would say OK with the reconstructed FV itself (the length of
        ``payload_length``, the MAC right, the FV within the window), with what :meth:`verify` does then
        done (latest FV, store, status); False, nothing changed, for anything else (:meth:`verify` then
        judges it, a second MAC for a refused frame). A receiver without ``payload_length`` or with the
        full 64-bit FV has none: always False."""
        trailer, fv_bytes, mac_bytes, fv_bits, window = self._sizes
        if self.payload_length is None or fv_bits >= 64:
            return lambda secured: False
        n, mask, step = self.payload_length + trailer, (1 << fv_bits) - 1, 1 << fv_bits
        end = n - mac_bytes
        start = end - fv_bytes
        mac, store, data_id, rx, ok, digest_eq = self._mac, self._store, self.data_id, self, SecOcStatus.OK, hmac.compare_digest

        def accept(secured: bytes) -> bool:
            if len(secured) != n:
                return False
            received = int.from_bytes(secured[start:end], "big")
            latest = rx._latest
            low = latest & mask
            fv = (latest - low if received > low else latest - low + step) | received  # reconstruct_fv
            if (received > mask or fv > FV_MAX or fv - latest > window  # fv > latest: so it is built
                    or not digest_eq(mac(secured[:start], fv), secured[end:])):
                return False
            rx._latest = fv
            if store is not None:
                store.accepted(data_id, fv)
            rx.status = ok
            return True

        return accept

    @property
    def latest(self) -> int:
        """The latest accepted FV (the one resumed from before the first accept)."""
        return self._latest

    def verify(self, secured: bytes | bytearray) -> tuple[SecOcStatus, bytes | None]:
        """``(status, payload)``; the payload only when the status is OK (else None).

        Only OK changes the receiver: its FV becomes the latest (and the store's, in memory until
        :meth:`~.freshness.FreshnessStore.save`).
        """
        status, payload, fv = self._check(bytes(secured))
        if status is SecOcStatus.OK:
            self._latest = fv
            if self._store is not None:
                self._store.accepted(self.data_id, fv)
        self.status = status
        return status, payload if status is SecOcStatus.OK else None

    def _check(self, data: bytes) -> tuple[SecOcStatus, bytes, int]:
        trailer, fv_bytes, mac_bytes, fv_bits, window = self._sizes
        n = len(data)
        if n < trailer or (self.payload_length is not None and n != self.payload_length + trailer):
            return SecOcStatus.BAD_LENGTH, b"", 0
        end = n - mac_bytes  # as SecOcProfile.split
        payload, received, mac = data[:end - fv_bytes], int.from_bytes(data[end - fv_bytes:end], "big"), data[end:]
        if received >> fv_bits:  # a padding bit set: not what a sender of this profile sends
            return SecOcStatus.BAD_MAC, b"", 0
        latest = self._latest
        fv = reconstruct_fv(latest, received, fv_bits)
        if latest < fv <= FV_MAX and hmac.compare_digest(self._mac(payload, fv), mac):
            return (SecOcStatus.OK if fv - latest <= window else SecOcStatus.OUT_OF_WINDOW), payload, fv
        # not fresh-and-authentic: is it a genuine frame already seen (the newest FV with these bits)?
        old = fv if fv <= latest else fv - (1 << fv_bits)
        if 0 <= old <= latest and hmac.compare_digest(self._mac(payload, old), mac):
            return SecOcStatus.REPLAYED, payload, old
        for k in range(1, self.verify_attempts + 1):  # more than 2**fv_bits - 1 frames lost?
            later = fv + (k << fv_bits)
            if later > FV_MAX:
                break
            if hmac.compare_digest(self._mac(payload, later), mac):
                self.resyncs += 1
                return SecOcStatus.OK, payload, later
        return SecOcStatus.BAD_MAC, payload, fv

    def __repr__(self) -> str:
        return f"SecOcReceiver(data_id=0x{self.data_id:04X}, {self.profile!r}, latest={self._latest})"


def generate_key_file(path: str | os.PathLike) -> Path:
    """Write a new random AES-128 key (``secrets``, 32 hex digits) to ``path`` with mode 0600.

    Refuses to overwrite anything (:class:`KeyFileError`); returns the path.
    """
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except FileExistsError:
        raise KeyFileError(f"key file {path} already exists; refusing to overwrite it") from None
    except OSError as exc:
        raise KeyFileError(f"key file {path}: cannot create: {exc.strerror or exc}") from None
    try:
        os.fchmod(fd, 0o600)  # whatever the umask
        os.write(fd, (secrets.token_bytes(KEY_BYTES).hex() + "\n").encode("ascii"))
        os.fsync(fd)
    finally:
        os.close(fd)
    return path


def load_key(path: str | os.PathLike) -> SecOcKey:
    """The key in ``path``: 32 hex digits (surrounding whitespace allowed), a regular file that
    group and others can neither read, write nor execute (as ssh requires of a private key).
    Anything else is one :class:`KeyFileError` line, which never contains the file's content."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise KeyFileError(f"key file {path} not found (create one with: hil keys new {path})") from None
    except OSError as exc:
        raise KeyFileError(f"key file {path}: cannot open: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise KeyFileError(f"key file {path} is not a regular file")
        mode = stat.S_IMODE(st.st_mode)
        if mode & 0o077:
            raise KeyFileError(f"key file {path}: permissions {mode:04o} are too open (group or others have "
                               f"access); it must be readable by its owner only: chmod 600 {path}")
        raw = os.read(fd, 256)
    finally:
        os.close(fd)
    text = raw.decode("ascii", errors="replace").strip()
    if len(text) != 2 * KEY_BYTES or any(c not in "0123456789abcdefABCDEF" for c in text):
        raise KeyFileError(f"key file {path} is malformed: expected {2 * KEY_BYTES} hex digits (AES-128) "
                           "and nothing else")
    return SecOcKey(bytes.fromhex(text), source=str(path))
