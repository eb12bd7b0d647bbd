"""The ECU's UDS server (ISO 14229-1): the state machine, on udsoncan's Request/Response/service objects.

Pure: :meth:`UdsServer.handle` takes one request (the bytes ISO-TP delivered, whether it came
functionally addressed, the time in ns) and returns the response bytes or ``None``;
:meth:`UdsServer.tick` runs the session timer. No bus, no clock, no threads.

Request processing follows ISO 14229-1 7.5 (the general server response behaviour), in order:

1. service not supported -> 0x11; not in the active session -> 0x7F;
2. a service with a sub-function shorter than 2 bytes -> 0x13; sub-function not supported -> 0x12,
   not in the active session -> 0x7E;
3. the service's own checks: length 0x13, out of range 0x31, security 0x33, sequence 0x24,
   conditions 0x22, busy 0x21 (a self-test is running), wrong key 0x35, attempts 0x36, delay 0x37;
4. suppressPosRspMsgIndicationBit: a positive response is not sent; negative ones are;
5. functional addressing: 0x11, 0x12, 0x31, 0x7E and 0x7F are not sent (ISO 14229-1 7.5).

Sessions: default (0x01) and extended (0x03). Every DiagnosticSessionControl locks security; the
extended session ends after S3 without a request (back to default, locked).

=====================================  ==================  ==========================================
service                                sessions            notes
=====================================  ==================  ==========================================
0x10 DiagnosticSessionControl          both                sub-functions 0x01, 0x03
0x11 ECUReset                          both                0x01 hard, 0x03 soft: a new operation cycle
0x14 ClearDiagnosticInformation        both                group 0xFFFFFF or one DTC
0x19 ReadDTCInformation                both                0x01, 0x02, 0x04, 0x0A
0x22 ReadDataByIdentifier              both                one or more DIDs
0x27 SecurityAccess                    extended            level 1: 0x01 seed, 0x02 key
0x2E WriteDataByIdentifier             extended, unlocked  the gains DID; applied at a cycle boundary
0x31 RoutineControl                    extended            the self-test: start, stop, results
0x3E TesterPresent                     both                sub-function 0x00
=====================================  ==================  ==========================================
"""

from __future__ import annotations

import functools
import hashlib
import hmac
import os
from collections import Counter
from collections.abc import Callable
from typing import Any

from udsoncan import Request, Response, services
from udsoncan.BaseService import BaseService

from .data import EcuView, GainError
from .memory import AVAILABILITY, FaultMemory
from .spec import DiagSpec

__all__ = ["UdsServer", "DEFAULT", "EXTENDED", "SUPPRESSED_ON_FUNCTIONAL", "compute_key"]

DEFAULT, EXTENDED = 0x01, 0x03
C = Response.Code
#: NRCs not sent to a functionally addressed request (ISO 14229-1 7.5)
SUPPRESSED_ON_FUNCTIONAL = frozenset({C.ServiceNotSupported, C.SubFunctionNotSupported, C.RequestOutOfRange,
                                      C.SubFunctionNotSupportedInActiveSession, C.ServiceNotSupportedInActiveSession})
_BOTH, _EXT = frozenset({DEFAULT, EXTENDED}), frozenset({EXTENDED})

#: service -> (sessions, sub-function -> sessions, or None for a service without sub-function)
_SERVICES: dict[int, tuple[frozenset[int], dict[int, frozenset[int]] | None]] = {
    0x10: (_BOTH, {DEFAULT: _BOTH, EXTENDED: _BOTH}),
    0x11: (_BOTH, {0x01: _BOTH, 0x03: _BOTH}),
    0x14: (_BOTH, None),
    0x19: (_BOTH, {0x01: _BOTH, 0x02: _BOTH, 0x04: _BOTH, 0x0A: _BOTH}),
    0x22: (_BOTH, None),
    0x27: (_EXT, {0x01: _EXT, 0x02: _EXT}),
    0x2E: (_EXT, None),
    0x31: (_EXT, {0x01: _EXT, 0x02: _EXT, 0x03: _EXT}),
    0x3E: (_BOTH, {0x00: _BOTH}),
}
_SERVICE_OF = {s.request_id(): s for s in (
    services.DiagnosticSessionControl, services.ECUReset, services.ClearDiagnosticInformation,
    services.ReadDTCInformation, services.ReadDataByIdentifier, services.SecurityAccess,
    services.WriteDataByIdentifier, services.RoutineControl, services.TesterPresent)}


class _Nrc(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


def compute_key(secret: str, seed: bytes, key_bytes: int) -> bytes:
    """The SecurityAccess key of a seed: the first ``key_bytes`` of HMAC-SHA256(secret, seed)."""
    return hmac.new(secret.encode(), seed, hashlib.sha256).digest()[:key_bytes]


@functools.lru_cache(maxsize=None)
def _service_of(sid: int) -> type[BaseService] | None:
    """udsoncan's service class of ``sid``, looked up once (``BaseService.from_request_id`` walks
    every subclass with ``inspect``: a quarter of a millisecond per request)."""
    return BaseService.from_request_id(sid)


def request_of(payload: bytes) -> Request:
    """``Request.from_payload(payload)`` (udsoncan's parse, the same fields) on the cached service class."""
    req = Request()
    if payload:
        req.service = service = _service_of(payload[0])
        if service is not None:
            offset = 1 if service.use_subfunction() else 0
            if offset and len(payload) >= 2:
                req.subfunction = payload[1] & 0x7F
                req.suppress_positive_response = bool(payload[1] & 0x80)
            if len(payload) > offset + 1:
                req.data = payload[offset + 1:]
    return req


def response_payload(service: type[BaseService], code: int, data: bytes = b"") -> bytes:
    """``Response(service, code, data).get_payload()``: udsoncan's Response, its code set after
    construction as ``__init__`` sets it, without ``__init__``'s look-up of the code's name (through
    ``inspect.getmembers``: a quarter of a millisecond a response)."""
    resp = Response(service, data=data)
    resp.code, resp.positive = code, not Response.Code.is_negative(code)
    resp.valid, resp.invalid_reason = True, ""
    return resp.get_payload()


class UdsServer:
    """The state machine: sessions, security, the services, the self-test.

    Parameters
    ----------
    spec, view, memory
        The diagnostics contract, the ECU's data and its fault memory.
    random_bytes
        Source of seeds (``os.urandom``; a test gives its own).
    now_ns
        The time at power-up (the security delay at power-up counts from it).
    """

    def __init__(self, spec: DiagSpec, view: EcuView, memory: FaultMemory,
                 random_bytes: Callable[[int], bytes] = os.urandom, now_ns: int = 0) -> None:
        self.spec, self.view, self.memory = spec, view, memory
        self._random = random_bytes
        sec = spec.security
        self._level = int(sec["level"])
        self._secret, self._seed_bytes, self._key_bytes = str(sec["secret"]), int(sec["seed_bytes"]), int(sec["key_bytes"])
        self._max_attempts, self._delay_ns = int(sec["max_attempts"]), int(sec["delay_ms"]) * 1_000_000
        self._s3_ns = spec.timing["s3_server_ms"] * 1_000_000
        self.session = DEFAULT
        self.unlocked = False
        self._seed: bytes | None = None
        self._attempts = 0
        self._delay_until = now_ns + int(sec["power_up_delay_ms"]) * 1_000_000
        self._last_request = now_ns
        #: the self-test: cycles left (None: not running), flags seen, cycles watched, has it run
        self._test_left: int | None = None
        self._test_flags = 0
        self._test_cycles = 0
        self._test_done = False
        #: an ECUReset answered and not yet carried out (the transport does it after the response)
        self.reset_pending: int | None = None
        self.requests: Counter[str] = Counter()  # answered requests by outcome ("positive", "nrc_0x31", ...)

    # ------------------------------------------------------------------ entry points
    def handle(self, payload: bytes, functional: bool, now_ns: int) -> bytes | None:
        """The response to ``payload`` (``None``: no response, as the standard prescribes)."""
        self._last_request = now_ns
        if not payload:
            return None
        sid = payload[0]
        service = _SERVICE_OF.get(sid)
        try:
            if service is None:
                raise _Nrc(C.ServiceNotSupported)
            data, suppress = self._dispatch(sid, payload, now_ns)
        except _Nrc as nrc:
            self.requests[f"nrc_0x{nrc.code:02X}"] += 1
            if functional and nrc.code in SUPPRESSED_ON_FUNCTIONAL:
                return None
            if service is None:
                return bytes((0x7F, sid, nrc.code))
            return response_payload(service, nrc.code)
        self.requests["positive"] += 1
        if suppress:
            return None
        return response_payload(service, C.PositiveResponse, data)

    def tick(self, now_ns: int) -> None:
        """The session timer: the extended session ends after S3 without a request."""
        if self.session != DEFAULT and now_ns - self._last_request > self._s3_ns:
            self._enter(DEFAULT)

    def cycle(self) -> None:
        """Once per control cycle, at its boundary: staged gains applied, the self-test advanced."""
        self.view.apply_staged()
        if self._test_left is not None:
            self._test_flags |= int(self.view.core.faults)
            if not self.view.core.estimator.finite():
                self._test_flags |= 1 << 15
            self._test_cycles += 1
            self._test_left -= 1
            if self._test_left <= 0:
                self._test_left = None
                self._test_done = True

    def reset(self, now_ns: int) -> None:
        """Carry out an ECUReset: the operation cycle ends and a new one starts; default session, locked."""
        self.reset_pending = None
        self.memory.end_cycle()
        self.memory.start_cycle()
        self._enter(DEFAULT)
        self._test_left, self._test_done, self._attempts = None, False, 0
        self._delay_until = now_ns + int(self.spec.security["power_up_delay_ms"]) * 1_000_000

    # ------------------------------------------------------------------ dispatch
    def _enter(self, session: int) -> None:
        self.session = session
        self.unlocked = False
        self._seed = None
        if self._test_left is not None and session == DEFAULT:
            self._test_left = None  # the routine needs the extended session: aborted

    def _dispatch(self, sid: int, payload: bytes, now_ns: int) -> tuple[bytes, bool]:
        sessions, subfunctions = _SERVICES[sid]
        if self.session not in sessions:
            raise _Nrc(C.ServiceNotSupportedInActiveSession)
        req = request_of(payload)  # udsoncan's Request: sub-function, suppress bit and data
        sub = req.subfunction
        if subfunctions is not None:
            if sub is None:
                raise _Nrc(C.IncorrectMessageLengthOrInvalidFormat)
            if sub not in subfunctions:
                raise _Nrc(C.SubFunctionNotSupported)
            if self.session not in subfunctions[sub]:
                raise _Nrc(C.SubFunctionNotSupportedInActiveSession)
        if self._test_left is not None and sid not in (0x3E, 0x10, 0x31):
            raise _Nrc(C.BusyRepeatRequest)  # the self-test holds the ECU
        suppress = bool(req.suppress_positive_response) and subfunctions is not None
        rest = bytes(req.data or b"")
        handler = getattr(self, f"_sid_{sid:02x}")
        return handler(sub, rest, now_ns), suppress

    @staticmethod
    def _length(rest: bytes, n: int) -> None:
        if len(rest) != n:
            raise _Nrc(C.IncorrectMessageLengthOrInvalidFormat)

    # ------------------------------------------------------------------ services
    def _sid_10(self, sub: int, rest: bytes, now_ns: int) -> bytes:
        self._length(rest, 0)
        self._enter(sub)
        self._last_request = now_ns
        t = self.spec.timing
        p2, p2star = t["p2_server_ms"], t["p2_star_server_ms"] // 10
        return bytes((sub, p2 >> 8, p2 & 0xFF, p2star >> 8, p2star & 0xFF))

    def _sid_3e(self, sub: int, rest: bytes, now_ns: int) -> bytes:
        self._length(rest, 0)
        return bytes((sub,))

    def _sid_11(self, sub: int, rest: bytes, now_ns: int) -> bytes:
        self._length(rest, 0)
        self.reset_pending = sub
        return bytes((sub,))

    def _sid_14(self, sub: None, rest: bytes, now_ns: int) -> bytes:
        self._length(rest, 3)
        if not self.memory.clear(int.from_bytes(rest, "big")):
            raise _Nrc(C.RequestOutOfRange)
        return b""

    def _sid_22(self, sub: None, rest: bytes, now_ns: int) -> bytes:
        if len(rest) < 2 or len(rest) % 2:
            raise _Nrc(C.IncorrectMessageLengthOrInvalidFormat)
        out = bytearray()
        for i in range(0, len(rest), 2):
            did = self.spec.dids.get(int.from_bytes(rest[i:i + 2], "big"))
            if did is None:
                raise _Nrc(C.RequestOutOfRange)
            out += rest[i:i + 2] + self.view.read(did)
        if len(out) + 1 > int(self.spec.transport["max_request"]):
            raise _Nrc(C.ResponseTooLong)
        return bytes(out)

    def _sid_2e(self, sub: None, rest: bytes, now_ns: int) -> bytes:
        if len(rest) < 3:
            raise _Nrc(C.IncorrectMessageLengthOrInvalidFormat)
        did = self.spec.dids.get(int.from_bytes(rest[:2], "big"))
        if did is None or not did.write:
            raise _Nrc(C.RequestOutOfRange)
        if not self.unlocked:
            raise _Nrc(C.SecurityAccessDenied)
        if did.size is not None and len(rest) - 2 != did.size:
            raise _Nrc(C.IncorrectMessageLengthOrInvalidFormat)
        if not self.view.tunable:
            raise _Nrc(C.ConditionsNotCorrect)  # a firmware or user law: its gains are not ours to write
        try:
            self.view.stage_gains(rest[2:].decode("ascii"))
        except (GainError, UnicodeDecodeError):
            raise _Nrc(C.RequestOutOfRange) from None
        return rest[:2]

    def _sid_27(self, sub: int, rest: bytes, now_ns: int) -> bytes:
        if sub == self._level:  # requestSeed
            self._length(rest, 0)
            if now_ns < self._delay_until:
                raise _Nrc(C.RequiredTimeDelayNotExpired)
            if self.unlocked:
                return bytes((sub,)) + bytes(self._seed_bytes)  # already unlocked: a zero seed
            self._seed = self._random(self._seed_bytes)
            return bytes((sub,)) + self._seed
        seed, self._seed = self._seed, None  # sendKey: a seed is good for one key only
        if seed is None:
            raise _Nrc(C.RequestSequenceError)
        self._length(rest, self._key_bytes)
        if not hmac.compare_digest(rest, compute_key(self._secret, seed, self._key_bytes)):
            self._attempts += 1
            if self._attempts >= self._max_attempts:
                self._attempts = 0
                self._delay_until = now_ns + self._delay_ns
                raise _Nrc(C.ExceedNumberOfAttempts)
            raise _Nrc(C.InvalidKey)
        self._attempts = 0
        self.unlocked = True
        return bytes((sub,))

    def _sid_31(self, sub: int, rest: bytes, now_ns: int) -> bytes:
        if len(rest) < 2:
            raise _Nrc(C.IncorrectMessageLengthOrInvalidFormat)
        if int.from_bytes(rest[:2], "big") != self.spec.self_test:
            raise _Nrc(C.RequestOutOfRange)
        self._length(rest, 2)  # the self-test takes no option record
        head = bytes((sub,)) + rest[:2]
        if sub == 0x01:
            if self._test_left is not None:
                raise _Nrc(C.BusyRepeatRequest)
            self._test_left, self._test_flags, self._test_cycles = self.spec.self_test_cycles, 0, 0
            self._test_done = False
            return head
        if sub == 0x02:
            if self._test_left is None:
                raise _Nrc(C.RequestSequenceError)
            self._test_left, self._test_done = None, True
            return head
        if self._test_left is not None:
            raise _Nrc(C.BusyRepeatRequest)
        if not self._test_done:
            raise _Nrc(C.RequestSequenceError)
        passed = self._test_flags == 0 and self._test_cycles >= self.spec.self_test_cycles
        return head + bytes((0x00 if passed else 0x01,)) + self._test_flags.to_bytes(2, "big") + \
            min(self._test_cycles, 0xFFFF).to_bytes(2, "big")

    def _sid_19(self, sub: int, rest: bytes, now_ns: int) -> bytes:
        mem = self.memory
        if sub in (0x01, 0x02):
            self._length(rest, 1)
            found = mem.matching(rest[0])
            if sub == 0x01:
                return bytes((sub, AVAILABILITY, 0x01)) + len(found).to_bytes(2, "big")
            return bytes((sub, AVAILABILITY)) + b"".join(r.spec.number.to_bytes(3, "big") + bytes((r.status,))
                                                          for r in found)
        if sub == 0x0A:
            self._length(rest, 0)
            return bytes((sub, AVAILABILITY)) + b"".join(r.spec.number.to_bytes(3, "big") + bytes((r.status,))
                                                          for r in mem.records.values())
        self._length(rest, 4)  # 0x04: DTC, record number
        rec = mem.records.get(int.from_bytes(rest[:3], "big"))
        number = rest[3]
        known = (self.spec.snapshot_record, self.spec.latest_record)
        if rec is None or (number != 0xFF and number not in known):
            raise _Nrc(C.RequestOutOfRange)
        out = bytearray((sub,)) + rest[:3] + bytes((rec.status,))
        for r in (known if number == 0xFF else (number,)):
            snap = rec.snapshots.get(r)
            if snap is None:
                continue
            out += bytes((r, len(snap)))
            for did, value in snap.items():
                out += did.to_bytes(2, "big") + value
        return bytes(out)

    def describe(self) -> dict[str, Any]:
        """For the run report: session, requests by outcome, gain writes applied."""
        return {"session": "extended" if self.session == EXTENDED else "default", "unlocked": self.unlocked,
                "requests": dict(self.requests),
                "gain_writes": [dict(w) for w in self.view.applied]}
