"""``hil bench uds-fuzz``: random UDS requests against the ECU's diagnostics, over ISO-TP on python-can's
``virtual`` bus, while its control loop runs; every answer checked against ISO 14229-1's rules.

Requests: random service IDs (supported and not), random lengths and sub-functions (with and
without suppressPosRspMsgIndicationBit), functionally addressed single frames, and multi-frame
requests up to 4095 bytes (ISO-TP first and consecutive frames, flow control from the ECU). Each
request is sent by a tester ISO-TP link and the ECU is stepped (one control cycle per step, a
sensor set each) until the answer is complete or the bus has been quiet for two cycles.

The rules checked for each answer (a violation is counted with the request):

* a response is positive (SID + 0x40), negative (0x7F, SID, NRC: 3 bytes) or absent;
* an unsupported service gets NRC 0x11, physically; nothing, functionally;
* a negative code is one ISO 14229-1 lists for that service, or a general one (0x11, 0x13, 0x21,
  0x7E, 0x7F); functionally addressed requests never get 0x11, 0x12, 0x31, 0x7E or 0x7F;
* a service that needs the extended session (0x27, 0x2E, 0x31) gets 0x7F in the default one (the
  session the request meets: after the S3 time-out and an answered ECUReset);
* a sub-function service without its sub-function byte, and the fixed-length services
  (0x10, 0x11, 0x3E: 2 bytes; 0x14: 4; 0x22: an odd length of at least 3) at another length, get 0x13;
* a positive answer to a request with the suppress bit is a violation (none may be sent).

The loop: a second ECU core fed the same sensor frames without any diagnostics gives the same
force commands bit for bit at every cycle (compared, counted). Speed: the diagnostics' time per
control cycle with no request pending, against the core's own cycle, in the same run.
"""

from __future__ import annotations

import random
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from hil_suspension.dbc import Axle, Codec, Contract, SensorFrame
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.diag.ecu import EcuDiagnostics
from hil_suspension.ecu.diag.server import DEFAULT
from hil_suspension.ecu.diag.transport import ClockedTransport, isotp_params
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law

from hil_suspension.benchmarks.common import Limit, check_limits

__all__ = ["fuzz_uds", "format_fuzz", "LIMITS", "violations_of", "BitCompare"]

LIMITS = {"requests": Limit(1, 10_000_000, "requests"), "idle_cycles": Limit(0, 10_000_000, "cycles")}

SUPPORTED = (0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E)
WITH_SUBFUNCTION = (0x10, 0x11, 0x19, 0x27, 0x31, 0x3E)
EXTENDED_ONLY = (0x27, 0x2E, 0x31)
GENERAL = {0x11, 0x13, 0x21, 0x7E, 0x7F}
#: negative response codes ISO 14229-1 lists per service (its "supported negative response codes" tables)
ALLOWED = {0x10: {0x12, 0x13, 0x22}, 0x11: {0x12, 0x13, 0x22, 0x33}, 0x14: {0x13, 0x22, 0x31, 0x72},
           0x19: {0x12, 0x13, 0x31}, 0x22: {0x13, 0x14, 0x22, 0x31, 0x33},
           0x27: {0x12, 0x13, 0x22, 0x24, 0x31, 0x35, 0x36, 0x37}, 0x2E: {0x13, 0x22, 0x31, 0x33, 0x72},
           0x31: {0x12, 0x13, 0x22, 0x24, 0x31, 0x33, 0x72}, 0x3E: {0x12, 0x13}}
NOT_ON_FUNCTIONAL = {0x11, 0x12, 0x31, 0x7E, 0x7F}


def violations_of(req: bytes, resp: bytes | None, functional: bool, session: int) -> list[str]:
    """The rules (module docstring) the answer ``resp`` to ``req`` breaks, in the ECU's ``session``."""
    sid, out = req[0], []
    if resp is None:
        if sid not in SUPPORTED and not functional:
            out.append("no NRC 0x11 for an unsupported service")
        return out
    if resp[0] == 0x7F:
        if len(resp) != 3 or resp[1] != sid:
            return ["malformed negative response"]
        code = resp[2]
        if functional and code in NOT_ON_FUNCTIONAL:
            out.append(f"NRC 0x{code:02X} sent to a functional request")
        if sid not in SUPPORTED:
            return out + ([] if code == 0x11 else [f"NRC 0x{code:02X} for an unsupported service"])
        if code not in ALLOWED[sid] | GENERAL:
            out.append(f"NRC 0x{code:02X} not listed for service 0x{sid:02X}")
        expected = _prescribed(req, session)
        if expected is not None and code != expected and code != 0x21:
            out.append(f"NRC 0x{code:02X} where 0x{expected:02X} is prescribed")
        return out
    if resp[0] != (sid + 0x40) & 0xFF or sid not in SUPPORTED:
        return ["response is neither positive nor negative for the request"]
    if _prescribed(req, session) is not None:
        out.append("positive response where an NRC is prescribed")
    if sid in WITH_SUBFUNCTION and len(req) > 1 and req[1] & 0x80:
        out.append("positive response despite suppressPosRspMsgIndicationBit")
    return out


def _prescribed(req: bytes, session: int) -> int | None:
    """The NRC the rules prescribe for ``req`` whatever else holds, or None."""
    sid, n = req[0], len(req)
    if sid in EXTENDED_ONLY and session == DEFAULT:
        return 0x7F
    if sid in WITH_SUBFUNCTION and n < 2:
        return 0x13
    sub = req[1] & 0x7F if n > 1 else None
    if sid == 0x10 and sub in (0x01, 0x03) and n != 2:
        return 0x13
    if sid == 0x11 and sub in (0x01, 0x03) and n != 2:
        return 0x13
    if sid == 0x3E and sub == 0x00 and n != 2:
        return 0x13
    if sid == 0x14 and n != 4:
        return 0x13
    if sid == 0x22 and (n < 3 or n % 2 == 0):
        return 0x13
    return None


#: requests the ECU answers positively in some state (session, security, self-test, memory)
_WELL_FORMED = (b"\x10\x01", b"\x10\x03", b"\x3e\x00", b"\x11\x01", b"\x14\xff\xff\xff", b"\x19\x01\xff",
                b"\x19\x02\x2f", b"\x19\x0a", b"\x19\x04\x50\x01\x00\xff", b"\x22\xfd\x00", b"\x22\xf1\x95\xfd\x02",
                b"\x22\xfd\x05", b"\x27\x01", b"\x31\x01\x02\x01", b"\x31\x03\x02\x01", b"\x31\x02\x02\x01")


def _request(rng: random.Random) -> tuple[bytes, bool]:
    """One random request and whether it goes functionally addressed."""
    kind = rng.random()
    if kind < 0.05:  # multi-frame: 8 to the 4095 bytes of classical ISO-TP, log-uniform
        n = int(round(8 * (4095 / 8) ** rng.random()))
        return bytes([rng.choice(SUPPORTED)]) + rng.randbytes(n - 1), False
    if kind < 0.3:  # a well-formed request, maybe with the suppress bit
        req = bytearray(rng.choice(_WELL_FORMED))
        if req[0] in WITH_SUBFUNCTION and rng.random() < 0.3:
            req[1] |= 0x80
        return bytes(req), rng.random() < 0.2
    sid = rng.randrange(256) if kind < 0.5 else rng.choice(SUPPORTED)
    n = rng.randint(1, 7)
    body = bytearray(rng.randbytes(n - 1))
    if body and sid in WITH_SUBFUNCTION and rng.random() < 0.7:
        body[0] = rng.choice((0x00, 0x01, 0x02, 0x03, 0x04, 0x0A)) | (0x80 if rng.random() < 0.3 else 0)
    return bytes([sid]) + bytes(body), rng.random() < 0.2


def _bits(value: Any) -> bytes | None:
    """The bits a value is compared by: bytes as they are, numbers as float64 (``-0.0`` is not
    ``0.0``, a NaN equals the same NaN), ``None`` as nothing."""
    if value is None or isinstance(value, (bytes, bytearray, memoryview)):
        return None if value is None else bytes(value)
    return np.asarray(value, dtype=np.float64).tobytes()


@dataclass
class BitCompare:
    """A loop's outputs against the same loop's without diagnostics, compared bit for bit one by one:
    how many, how many differ and the index of the first that does (``None``: none)."""

    compared: int = 0
    mismatches: int = 0
    first: int | None = None

    def compare(self, got: Any, want: Any) -> bool:
        """Whether ``got`` and ``want`` (bytes, numbers or sequences of numbers) have the same bits."""
        same = _bits(got) == _bits(want)
        if not same:
            self.mismatches += 1
            if self.first is None:
                self.first = self.compared
        self.compared += 1
        return same


class _Rig:
    """An ECU core with its diagnostics, a reference core without, and the tester's two ISO-TP links."""

    def __init__(self, seed: int) -> None:
        contract = Contract.load()
        self.codec = Codec(contract)
        self.law = make_law("hybrid")
        self.core = EcuCore(self.codec, self.law, Estimator(dt=1e-3))
        self.reference = EcuCore(Codec(contract), make_law("hybrid"), Estimator(dt=1e-3))
        gen = random.Random(seed + 1)
        self.diag = EcuDiagnostics(contract, self.core, self.law, random_bytes=gen.randbytes)
        self.now = 0
        params = isotp_params(self.diag.spec.transport)
        self.phys = ClockedTransport(lambda: self.now, self.diag.resp_id, self.diag.phys_id, params)
        self.func = ClockedTransport(lambda: self.now, self.diag.resp_id, self.diag.func_id, params)
        channel = f"hil-uds-fuzz-{seed}-{id(self)}"
        self.tester_bus = can.Bus(interface="virtual", channel=channel)
        self.ecu_bus = can.Bus(interface="virtual", channel=channel)
        self.noise = random.Random(seed + 2)
        self.k = 0
        self.commands = BitCompare()
        self.diag_ns = 0
        self.core_ns = 0
        self.cycles = 0

    def step(self, control: bool) -> None:
        """One step of the diagnostics (1 ms of ECU time); with ``control`` also a control cycle of both
        cores on the same sensor set, their commands compared."""
        self.now += 1_000_000
        for link in (self.phys, self.func):
            link.process(do_rx=False)
            for frame in link.take_outbox():
                self.tester_bus.send(frame)
        if control:
            self._control()
        while (msg := self.ecu_bus.recv(0.0)) is not None:
            if self.diag.wants(msg):
                self.diag.on_frame(msg)
        idle = self.diag.physical.idle() and self.diag.functional.idle()
        t0 = time.perf_counter_ns()
        out = self.diag.cycle(self.now)
        if idle and control:
            self.diag_ns += time.perf_counter_ns() - t0
            self.cycles += 1
        for frame in out:
            self.ecu_bus.send(frame)
        while (msg := self.tester_bus.recv(0.0)) is not None:
            if msg.arbitration_id == self.diag.resp_id:
                self.phys.feed(msg)
        self.phys.process(do_tx=False)

    def _control(self) -> None:
        c = self.k & 0xF
        self.k += 1
        body = (self.noise.gauss(0, 0.3), self.noise.gauss(0, 0.3))
        wheel = (self.noise.gauss(0, 3.0), self.noise.gauss(0, 3.0))
        for f in (self.codec.encode(SensorFrame(Axle.FRONT, c, body[0], wheel[0])),
                  self.codec.encode(SensorFrame(Axle.REAR, c, body[1], wheel[1]))):
            self.reference.on_frame(f)
            self.core.on_frame(f)
        t0 = time.perf_counter_ns()
        got = self.core.cycle()
        self.core_ns += time.perf_counter_ns() - t0
        want = self.reference.cycle()
        self.commands.compare((got.command.force_front, got.command.force_rear),
                              (want.command.force_front, want.command.force_rear))

    def exchange(self, req: bytes, functional: bool) -> bytes | None:
        link = self.func if functional else self.phys
        link.send(req)
        quiet, control = 0, True
        while quiet < 2:
            self.step(control)  # one control cycle per request; the rest of the exchange between cycles
            control = False
            if self.phys.available():
                return bytes(self.phys.recv())
            busy = link.sending() or not self.diag.physical.idle() or not self.phys.idle()
            quiet = 0 if busy else quiet + 1
        return None

    def close(self) -> None:
        self.tester_bus.shutdown()
        self.ecu_bus.shutdown()


def fuzz_uds(requests: int = 100_000, seed: int = 1, idle_cycles: int = 2000,
             names: dict[str, str] | None = None) -> dict[str, Any]:
    """Send ``requests`` random requests (module docstring), then run ``idle_cycles`` control cycles
    without any; what came back, by outcome and rule, and the time per idle cycle."""
    checked = check_limits(LIMITS, {"requests": requests, "idle_cycles": idle_cycles}, names)
    requests, idle_cycles = checked["requests"], checked["idle_cycles"]
    rng = random.Random(seed)
    rig = _Rig(seed)
    outcomes: Counter[str] = Counter()
    violations: Counter[str] = Counter()
    examples: list[dict[str, Any]] = []
    multi = 0
    t0 = time.perf_counter()
    try:
        for _ in range(requests):
            req, functional = _request(rng)
            multi += len(req) > 7
            server = rig.diag.server
            server.tick(rig.now + 1_000_000)  # S3 as at the cycle the request reaches the ECU in
            # an answered ECUReset is carried out before the next request: the default session
            session = DEFAULT if server.reset_pending is not None else server.session
            resp = rig.exchange(req, functional)
            outcomes["none" if resp is None else "positive" if resp[0] != 0x7F else f"nrc_0x{resp[2]:02X}"] += 1
            for v in violations_of(req, resp, functional, session):
                violations[v] += 1
                if len(examples) < 10:
                    examples.append({"request": req[:16].hex(), "functional": functional,
                                     "response": None if resp is None else resp[:16].hex(), "rule": v})
        core_ns, core_cycles = rig.core_ns, rig.k
        rig.core_ns = 0
        for _ in range(idle_cycles):  # the cost of the diagnostics with no request, against the core's
            rig.step(True)
        idle_core_ns = rig.core_ns
        rig.core_ns += core_ns
    finally:
        rig.close()
    wall = time.perf_counter() - t0
    return {"requests": requests, "multi_frame": multi, "seed": seed, "outcomes": dict(sorted(outcomes.items())),
            "violations": dict(violations), "examples": examples, "control_cycles": rig.k,
            "command_mismatches": rig.commands.mismatches, "isotp_errors": dict(rig.diag.physical.errors),
            "idle_cycles_timed": rig.cycles,
            "diag_us_per_idle_cycle": rig.diag_ns / max(rig.cycles, 1) / 1e3,
            "core_us_per_cycle": idle_core_ns / max(idle_cycles, 1) / 1e3,
            "core_us_per_fuzzed_cycle": core_ns / max(core_cycles, 1) / 1e3, "wall_s": wall,
            "passed": not violations and rig.commands.mismatches == 0}


def format_fuzz(r: dict[str, Any]) -> list[str]:
    ratio = r["diag_us_per_idle_cycle"] / r["core_us_per_cycle"] if r["core_us_per_cycle"] else float("nan")
    lines = [f"UDS fuzz: {r['requests']} requests ({r['multi_frame']} multi-frame), {r['control_cycles']} control "
             f"cycles, {sum(r['violations'].values())} rule violations, {r['command_mismatches']} commands differing "
             f"from the loop without diagnostics: {'PASS' if r['passed'] else 'FAIL'} ({r['wall_s']:.1f} s)",
             "  outcomes: " + ", ".join(f"{k} {v}" for k, v in r["outcomes"].items()),
             f"  diagnostics per control cycle without a request {r['diag_us_per_idle_cycle']:.2f} us against the "
             f"core's {r['core_us_per_cycle']:.1f} us ({ratio:.4f}x, {r['idle_cycles_timed']} cycles, same run)"]
    lines += [f"  violation: {k}: {v}" for k, v in r["violations"].items()]
    lines += [f"  e.g. {e}" for e in r["examples"][:3]]
    return lines
