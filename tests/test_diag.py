"""UDS diagnostics of the ECU: every service's positive path through udsoncan's own client, every NRC
rule on the server, DTC maturation with the exact status byte at each step, clear, snapshots.

The tester is udsoncan's client over ISO-TP (can-isotp's protocol) on python-can's ``virtual``
bus, stepped in lock-step with the ECU (:class:`LockstepConnection`): no thread, no sleep.
Expected status bytes are written out from ISO 14229-1 D.2, not read from the code.
"""

from __future__ import annotations

import struct

import pytest
import udsoncan
from udsoncan.exceptions import NegativeResponseException

from hil_suspension.dbc import Axle, Codec, Contract, EcuMode, FaultFlag, SensorFrame
from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.diag.client import DiagClient, LockstepConnection
from hil_suspension.ecu.diag.ecu import EcuDiagnostics
from hil_suspension.ecu.diag.server import compute_key
from hil_suspension.ecu.diag.spec import DiagError, DiagSpec, dtc_name, dtc_number
from hil_suspension.ecu.diag.summary import diag_line, run_section
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law

C1001 = "C1001-00"  # SENSOR_TIMEOUT
MS = 1_000_000


class Ecu:
    """An ECU core with its diagnostics, stepped by hand: good cycles or cycles without sensor data."""

    def __init__(self, memory=None, law="hybrid") -> None:
        self.contract = Contract.load()
        self.codec = Codec(self.contract)
        self.law = make_law(law)
        self.core = EcuCore(self.codec, self.law, Estimator(dt=1e-3), timeout_cycles=3, recover_cycles=3)
        self.now = 0
        seeds = iter(range(1, 1 << 30))
        self.diag = EcuDiagnostics(self.contract, self.core, self.law, memory,
                                   random_bytes=lambda n: next(seeds).to_bytes(n, "big"))
        self.counter = 0

    def step(self, good: bool = True) -> None:
        if good:
            c = self.counter
            self.core.on_frame(self.codec.encode(SensorFrame(Axle.FRONT, c, 0.3, 1.0)))
            self.core.on_frame(self.codec.encode(SensorFrame(Axle.REAR, c, -0.2, -1.5)))
        self.counter = (self.counter + 1) & 0xF
        self.core.cycle()
        self.now += MS
        assert self.diag.cycle(self.now) == []  # no tester: nothing to send

    def steps(self, n: int, good: bool = True) -> None:
        for _ in range(n):
            self.step(good)

    def request(self, *payload: int, functional: bool = False) -> bytes | None:
        return self.diag.server.handle(bytes(payload), functional, self.now)

    def client(self) -> DiagClient:
        return DiagClient(LockstepConnection.on_virtual_bus(self.diag))


def nrc(resp: bytes | None, sid: int, code: int) -> None:
    assert resp == bytes((0x7F, sid, code)), resp


@pytest.fixture
def ecu() -> Ecu:
    e = Ecu()
    e.steps(5)
    return e


def unlock(e: Ecu) -> None:
    assert e.request(0x10, 0x03)[:2] == b"\x50\x03"
    seed = e.request(0x27, 0x01)[2:]
    assert e.request(0x27, 0x02, *compute_key("hil-suspension-level1", seed, 4)) == b"\x67\x02"


# -------------------------------------------------------------------------- the contract


def test_dtc_codes_are_sae_j2012_three_byte_numbers():
    assert dtc_number("C1001-00") == 0x500100  # C = 01 in the top two bits, 1001, failure type 00
    assert dtc_number("P0420-1F") == 0x04201F and dtc_name(0xC12345) == "U0123-45"
    with pytest.raises(DiagError, match="C1001-00"):
        dtc_number("X1001")


def test_spec_maps_every_fault_flag_to_one_dtc_and_the_ids_are_the_dbcs():
    spec = DiagSpec.load()
    assert {d.flag for d in spec.dtcs} == {f for f in FaultFlag if f}
    for contract in (Contract.load(), Contract.load_plain()):
        assert spec.ids(contract) == (0x7E0, 0x7DF, 0x7E8)
        assert {f["can_id"] for f in contract.receive_ids("ECU")} >= {0x7E0, 0x7DF}


def test_bad_spec_is_one_error_naming_the_key(tmp_path):
    bad = tmp_path / "d.toml"
    bad.write_text('calibration_version = "x"\n')
    with pytest.raises(DiagError, match=r"d.toml: KeyError: 'did'"):
        DiagSpec.load(bad)
    with pytest.raises(DiagError, match="cannot read"):
        DiagSpec.load(tmp_path / "missing.toml")


# -------------------------------------------------------------------------- positive paths (udsoncan client)


def test_read_dids_through_udsoncan_client(ecu: Ecu):
    with ecu.client() as cl:
        assert cl.read("software_version").startswith("hil-suspension ")
        assert cl.read("calibration_version") == "CAL-SUSP-0001"
        assert cl.read("mode") == int(EcuMode.ACTIVE)
        assert cl.read("fault_flags") == 0
        assert cl.read("law_name") == "hybrid"
        assert cl.read("gains") == "c_sky=2500;c_grd=5000;alpha=0.5"
        est = ecu.core.estimator
        assert cl.read("estimated_velocities") == pytest.approx(tuple(est.last_quantities[:4]), rel=1e-6)
        assert cl.read("estimated_biases") == pytest.approx(tuple(est.x[8:12]), rel=1e-6, abs=1e-30)
        assert cl.read("operation_cycle") == 1
        assert cl.read("ecu_cycle") == ecu.core.cycles
        assert cl.count_dtcs() == 0


def test_gain_write_needs_extended_session_and_security_and_applies_at_the_cycle_boundary(ecu: Ecu):
    with ecu.client() as cl:
        with pytest.raises(NegativeResponseException) as e:
            cl.write("gains", "c_sky=3000")
        assert e.value.response.code == 0x7F  # not in the default session
        cl.client.change_session(3)
        with pytest.raises(NegativeResponseException) as e:
            cl.write("gains", "c_sky=3000")
        assert e.value.response.code == 0x33  # security access denied
        cl.unlock()
        cl.write("gains", "c_sky=3000")
        assert ecu.law.c_sky == 2500.0  # answered in this cycle, taken at the next boundary
        ecu.step()
        assert ecu.law.c_sky == 3000.0
        assert ecu.diag.view.applied == [{"cycle": ecu.core.cycles, "gains": {"c_sky": 3000.0, "c_grd": 5000.0, "alpha": 0.5},
                                          "changed": {"c_sky": [2500.0, 3000.0]}, "in_force": True}]
        assert cl.read("gains") == "c_sky=3000;c_grd=5000;alpha=0.5"
        with pytest.raises(NegativeResponseException) as e:
            cl.write("gains", "alpha=1.5")  # the law's own check
        assert e.value.response.code == 0x31
    assert ecu.diag.report()["gain_writes"][0]["gains"]["c_sky"] == 3000.0
    line = diag_line(run_section({"diag": ecu.diag.report()}))
    assert line == f"diagnostics: no DTC; 1 gain write at cycle {ecu.diag.view.applied[0]['cycle']}: c_sky 2500 -> 3000"


def test_gain_write_is_staged_until_the_next_cycle(ecu: Ecu):
    unlock(ecu)
    assert ecu.request(0x2E, 0xFD, 0x05, *b"c_grd=4000") == b"\x6E\xFD\x05"
    assert ecu.law.c_grd == 5000.0  # not within the cycle that answered
    ecu.step()
    assert ecu.law.c_grd == 4000.0


def test_firmware_or_user_law_gains_are_conditions_not_correct():
    e = Ecu(law="passive")  # a law without gains
    e.steps(2)
    unlock(e)
    nrc(e.request(0x2E, 0xFD, 0x05, *b"c=1"), 0x2E, 0x22)


def test_session_control_tester_present_and_s3(ecu: Ecu):
    with ecu.client() as cl:
        resp = cl.client.change_session(3)
        assert resp.service_data.p2_server_max == pytest.approx(0.050)
        assert resp.service_data.p2_star_server_max == pytest.approx(5.0)
        cl.client.tester_present()
    assert ecu.diag.server.session == 3
    t0 = ecu.now
    ecu.now += 4000 * MS
    ecu.diag.cycle(ecu.now)  # 4 s later: within S3 (5 s)
    assert ecu.request(0x3E, 0x80) is None  # suppressed positive response, S3 restarted
    for t in (5000, 5001):
        ecu.diag.cycle(t0 + (4000 + t) * MS)
        assert ecu.diag.server.session == (3 if t == 5000 else 1)  # S3 expired: default session, locked


def test_ecu_reset_starts_a_new_operation_cycle(ecu: Ecu):
    with ecu.client() as cl:
        cl.reset()
        assert cl.read("operation_cycle") == 2
        cl.reset(hard=False)
        assert cl.read("operation_cycle") == 3


def test_self_test_routine(ecu: Ecu):
    with ecu.client() as cl:
        assert cl.self_test() == {"passed": True, "flags": 0, "cycles": 100}
    unlock(ecu)
    assert ecu.request(0x31, 0x01, 0x02, 0x01) == b"\x71\x01\x02\x01"
    nrc(ecu.request(0x22, 0xFD, 0x00), 0x22, 0x21)  # busy: the self-test holds the ECU
    nrc(ecu.request(0x31, 0x01, 0x02, 0x01), 0x31, 0x21)
    nrc(ecu.request(0x31, 0x03, 0x02, 0x01), 0x31, 0x21)
    nrc(ecu.request(0x11, 0x01), 0x11, 0x21)
    ecu.steps(10, good=False)  # a sensor timeout during the test
    ecu.steps(95)
    resp = ecu.request(0x31, 0x03, 0x02, 0x01)
    assert resp[:5] == b"\x71\x03\x02\x01\x01"  # failed
    assert int.from_bytes(resp[5:7], "big") & int(FaultFlag.SENSOR_TIMEOUT)


# -------------------------------------------------------------------------- NRC rules


def test_service_and_subfunction_rules(ecu: Ecu):
    nrc(ecu.request(0x85, 0x01), 0x85, 0x11)  # ControlDTCSetting: not supported
    nrc(ecu.request(0x10), 0x10, 0x13)
    nrc(ecu.request(0x10, 0x02), 0x10, 0x12)  # programming session: not supported
    nrc(ecu.request(0x10, 0x03, 0x00), 0x10, 0x13)
    nrc(ecu.request(0x3E, 0x01), 0x3E, 0x12)
    nrc(ecu.request(0x19, 0x06, 0x50, 0x01, 0x00, 0x01), 0x19, 0x12)
    for sid in (0x27, 0x2E, 0x31):  # extended session only
        nrc(ecu.request(sid, 0x01, 0x02, 0x01), sid, 0x7F)
    nrc(ecu.request(0x22, 0xFD), 0x22, 0x13)
    nrc(ecu.request(0x22, 0x12, 0x34), 0x22, 0x31)
    nrc(ecu.request(0x14, 0xFF, 0xFF), 0x14, 0x13)
    nrc(ecu.request(0x14, 0x12, 0x34, 0x56), 0x14, 0x31)
    nrc(ecu.request(0x19, 0x02), 0x19, 0x13)
    nrc(ecu.request(0x19, 0x04, 0x50, 0x01, 0x00, 0x07), 0x19, 0x31)  # no such record
    nrc(ecu.request(0x19, 0x04, 0x12, 0x34, 0x56, 0x01), 0x19, 0x31)  # no such DTC
    assert ecu.request(0x10, 0x83) is None  # suppressPosRspMsgIndicationBit
    assert ecu.diag.server.session == 3
    nrc(ecu.request(0x31, 0x01, 0x12, 0x34), 0x31, 0x31)
    nrc(ecu.request(0x31, 0x02, 0x02, 0x01), 0x31, 0x24)  # stop before start
    nrc(ecu.request(0x31, 0x03, 0x02, 0x01), 0x31, 0x24)  # results before start
    nrc(ecu.request(0x31, 0x01, 0x02, 0x01, 0x00), 0x31, 0x13)
    nrc(ecu.request(0x2E, 0xFD, 0x00, 0x01), 0x2E, 0x31)  # not writable
    nrc(ecu.request(0x2E, 0xFD, 0x05), 0x2E, 0x13)


def test_functional_addressing_suppresses_the_nrcs_the_standard_says(ecu: Ecu):
    assert ecu.request(0x85, 0x01, functional=True) is None  # 0x11
    assert ecu.request(0x10, 0x02, functional=True) is None  # 0x12
    assert ecu.request(0x22, 0x12, 0x34, functional=True) is None  # 0x31
    assert ecu.request(0x27, 0x01, functional=True) is None  # 0x7F
    nrc(ecu.request(0x22, 0xFD, functional=True), 0x22, 0x13)  # a wrong length is answered
    assert ecu.request(0x3E, 0x80, functional=True) is None
    assert ecu.request(0x22, 0xFD, 0x00, functional=True) == bytes((0x62, 0xFD, 0x00, int(EcuMode.ACTIVE)))


def test_security_access_wrong_key_attempts_and_delay(ecu: Ecu):
    assert ecu.request(0x10, 0x03)[:2] == b"\x50\x03"
    nrc(ecu.request(0x27, 0x02, 0, 0, 0, 0), 0x27, 0x24)  # a key without a seed
    nrc(ecu.request(0x27, 0x03), 0x27, 0x12)
    nrc(ecu.request(0x27, 0x01, 0x00), 0x27, 0x13)
    seed = ecu.request(0x27, 0x01)[2:]
    nrc(ecu.request(0x27, 0x02, 1, 2, 3), 0x27, 0x13)  # wrong length (the seed is used up)
    for expected in (0x35, 0x35, 0x36):
        seed = ecu.request(0x27, 0x01)[2:]
        wrong = bytes(b ^ 0xFF for b in compute_key("hil-suspension-level1", seed, 4))
        nrc(ecu.request(0x27, 0x02, *wrong), 0x27, expected)
    nrc(ecu.request(0x27, 0x01), 0x27, 0x37)  # the delay (10 s)
    ecu.now += 9_999 * MS
    nrc(ecu.request(0x27, 0x01), 0x27, 0x37)
    ecu.now += 2 * MS
    seed = ecu.request(0x27, 0x01)[2:]
    assert ecu.request(0x27, 0x02, *compute_key("hil-suspension-level1", seed, 4)) == b"\x67\x02"
    assert ecu.request(0x27, 0x01) == b"\x67\x01" + bytes(4)  # unlocked: the zero seed
    assert ecu.request(0x10, 0x03)[:2] == b"\x50\x03"
    assert not ecu.diag.server.unlocked  # every session change locks


# -------------------------------------------------------------------------- DTCs


def status(e: Ecu) -> int:
    return e.diag.memory.status_of(C1001)


def cycle_of_operation(e: Ecu, fail: bool) -> None:
    """An ECUReset (through the server) then an operation cycle with or without a sensor timeout."""
    assert e.request(0x11, 0x01) == b"\x51\x01"
    e.step()  # the reset is carried out after its response
    e.steps(3)
    if fail:
        e.steps(4, good=False)
        e.steps(5)


def test_maturation_confirmation_and_aging_with_the_exact_status_bytes(tmp_path):
    e = Ecu(tmp_path / "ecu.dtc.json")
    assert status(e) == 0x50  # testNotCompletedSinceLastClear | testNotCompletedThisOperationCycle
    e.steps(5)
    assert status(e) == 0x00  # tested, passed
    e.steps(2, good=False)
    assert status(e) == 0x00  # 2 cycles without data: below the 3-cycle timeout
    e.step(good=False)
    assert status(e) == 0x27  # TF | TFTOC | pending | TFSLC: failed once, not confirmed (2 cycles)
    e.steps(4)
    assert status(e) == 0x26  # recovered: testFailed clear
    cycle_of_operation(e, fail=False)
    # the previous cycle failed: still pending; the new one passed so far
    assert status(e) == 0x24
    e.steps(4, good=False)
    assert status(e) == 0x2F  # failed in a second operation cycle: confirmed
    e.steps(5)
    assert status(e) == 0x2E
    for expected in (0x2C, 0x28, 0x28):  # a failing cycle ended; then passing cycles: pending clear
        cycle_of_operation(e, fail=False)
        assert status(e) == expected
    cycle_of_operation(e, fail=False)
    assert status(e) == 0x00  # aged out after 3 passed cycles: confirmed and TFSLC clear
    assert e.diag.memory.records[0x500100].snapshots == {}


def test_memory_persists_across_power_cycles_and_clear(tmp_path):
    path = tmp_path / "ecu.dtc.json"
    e = Ecu(path)
    e.steps(3)
    e.steps(3, good=False)
    e.steps(5)
    e.diag.close()
    again = Ecu(path)  # the next run on the same file: operation cycle 2
    assert again.diag.memory.operation_cycle == 2
    assert status(again) == 0x64  # pending and TFSLC carried over; not completed this cycle
    again.steps(3, good=False)
    assert status(again) == 0x2F  # confirmed in the second cycle
    again.steps(5)
    with again.client() as cl:
        assert cl.read_dtcs(0x08) == {C1001: 0x2E}
        pending = cl.read_dtcs(0x04)  # the silent cycles also made a counter jump: WRONG_SEQUENCE
        assert set(pending) == {C1001, "C1003-00"} and cl.count_dtcs(0x04) == 2
        assert cl.supported_dtcs()[C1001] == 0x2E
        cl.clear(C1001)
        assert cl.read_dtcs(0x2F) == {"C1003-00": 0x24}  # 0x2F: the failure bits, not the not-completed ones
        assert cl.supported_dtcs()[C1001] == 0x00  # cleared (0x50), then tested and passed in the next cycle
        cl.clear()
        assert cl.read_dtcs(0x2F) == {}
    again.diag.close()  # the shutdown writes the memory (within a cycle, changes are written every SAVE_EVERY cycles)
    # the file holds the cleared memory; the next power-up starts a cycle: not completed this cycle
    assert {r.status for r in Ecu(path).diag.memory.records.values()} == {0x40}


def test_snapshot_holds_the_ecu_state_at_detection(ecu: Ecu):
    ecu.steps(2, good=False)
    ecu.step(good=False)  # the timeout is detected in this cycle
    est = ecu.core.estimator
    truth = {"mode": int(ecu.core.mode), "fault_flags": int(ecu.core.faults), "ecu_cycle": ecu.core.cycles,
             "estimated_velocities": tuple(float(v) for v in est.last_quantities[:4]),
             "estimated_deflections": tuple(float(v) for v in est.last_quantities[4:8]),
             "estimated_biases": tuple(float(v) for v in est.x[8:12])}
    assert truth["mode"] == int(EcuMode.PASSIVE_FALLBACK) and truth["fault_flags"] == int(FaultFlag.SENSOR_TIMEOUT)
    ecu.steps(10)
    with ecu.client() as cl:
        snaps = cl.snapshots(C1001)
    assert set(snaps) == {1, 2}
    for name, value in truth.items():
        if isinstance(value, tuple):
            assert snaps[1][name] == pytest.approx(value, rel=1e-6, abs=1e-30), name  # float32 on the wire
        else:
            assert snaps[1][name] == value, name
    assert snaps[2] == snaps[1]  # one failure: first and latest are the same


def test_udsoncan_decodes_the_raw_dtc_responses(ecu: Ecu):
    ecu.steps(3, good=False)
    resp = ecu.request(0x19, 0x02, 0xFF)
    parsed = udsoncan.Response.from_payload(resp)
    assert parsed.positive and parsed.service == udsoncan.services.ReadDTCInformation
    assert resp == bytes((0x59, 0x02, 0x7F, 0x50, 0x01, 0x00, 0x27))
    assert ecu.request(0x19, 0x01, 0x08) == bytes((0x59, 0x01, 0x7F, 0x01, 0x00, 0x00))
    snap = ecu.request(0x19, 0x04, 0x50, 0x01, 0x00, 0x01)
    assert snap[:7] == bytes((0x59, 0x04, 0x50, 0x01, 0x00, 0x27, 0x01))
    assert snap[7] == 6 and struct.unpack(">H", snap[8:10])[0] == 0xFD00


def test_the_servers_request_parse_is_udsoncans():
    """request_of (udsoncan's service class looked up once per ID) gives Request.from_payload's fields."""
    import random

    from udsoncan import Request

    from hil_suspension.ecu.diag.server import request_of

    rng = random.Random(1)
    for _ in range(5000):
        sid = rng.choice([0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E, 0x85, rng.randrange(256)])
        payload = bytes([sid, *(rng.randrange(256) for _ in range(rng.randrange(0, 12)))]) if rng.random() < 0.95 else b""
        a, b = Request.from_payload(payload), request_of(payload)
        assert (a.service, a.subfunction, a.suppress_positive_response, a.data) == (
            b.service, b.subfunction, b.suppress_positive_response, b.data), payload


def test_the_servers_response_payload_is_udsoncans():
    from udsoncan import Response
    from udsoncan.BaseService import BaseService

    from hil_suspension.ecu.diag.server import _service_of, response_payload

    codes = [0x00, *range(0x10, 0x94)]
    for sid in (0x10, 0x11, 0x14, 0x19, 0x22, 0x27, 0x2E, 0x31, 0x3E, 0x85):
        service = _service_of(sid)
        assert service is BaseService.from_request_id(sid)
        for code in codes:
            for data in (b"", b"\x01\x02\x03"):
                assert response_payload(service, code, data) == Response(service, code=code, data=data).get_payload()
