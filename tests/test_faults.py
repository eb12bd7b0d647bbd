"""Fault injection (plant.faults) and the ECU's supervision that must detect it.

Three levels: the pure ``FaultSchedule`` against plain encoding (no bus); the
plant's physics + schedule + ``EcuCore`` in one pure closed loop (no bus, no
clock), one fault kind at a time; one in-process lock-step ``hil run`` over the
``virtual`` bus with the faults section of its report.

The golden frames and the pure closed loop are those of the plain contract
(``suspension-plain.dbc``: classical CAN, E2E only); the closed loop also runs
the secured default contract (the plant signs, the ECU verifies first, one key),
and ``hil run`` runs it by default (a fresh key in the run folder). On the
secured contract a frame the fault made the wrong length cannot be signed: SecOC
refuses it (``secoc_bad_length``, no fault flag) and the ECU sees a missing frame,
so a ``dlc`` fault is detected as SENSOR_TIMEOUT (not BAD_LENGTH) and the plant
ends the lock-step step with ``STEP_END``. A ``range`` fault writes a raw value outside the
signal's DBC range with a valid E2E CRC (and, on the secured contract, is signed after): the
ECU's range check refuses it on both contracts (OUT_OF_RANGE).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.stats import binom, chi2

from hil_suspension.dbc import Axle, Codec, Contract, EcuMode, FaultFlag, SensorFrame, StatusFrame
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.frames import StepEndFrame
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.ecu.core import EcuCore, stuck_counts
from hil_suspension.ecu.estimator import Estimator, SensorNoise
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.core import PlantCore
from hil_suspension.plant.faults import (
    KINDS,
    Fault,
    FaultSchedule,
    FaultSpecError,
    fault_from_mapping,
    fault_outcomes,
    format_fault,
    lockstep_marker,
    parse_fault,
)
from hil_suspension.plant.node import PlantConfig, PlantNode
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road, wheel_delays
from hil_suspension.plant.sensors import SensorConfig
from hil_suspension.runtime import BusConfig
from hil_suspension.cli import main as hil
from hil_suspension.bench.scenario import HIL_NIS_LIMIT

pytestmark = pytest.mark.timeout(120)

DT = 1e-3
#: the plain contract: the golden frames of the pure schedule and the pure closed loop
CODEC = Codec(Contract.load_plain())
#: the secured default contract (CAN FD, SecOC): what ``hil run`` runs unless --no-secoc
SECURED = Codec()
FRONT_ID = CODEC.contract.frame_id("SENS_FRONT")
REAR_ID = CODEC.contract.frame_id("SENS_REAR")
STEP_END_ID = SECURED.contract.frame_id("STEP_END")
assert (SECURED.contract.frame_id("SENS_FRONT"), SECURED.contract.frame_id("SENS_REAR")) == (FRONT_ID, REAR_ID)
STUCK = stuck_counts(SensorNoise(), DT)
#: the DBC signal each accelerometer is sent in
SIGNAL_OF = {"body_front": "BODY_ACC_F", "body_rear": "BODY_ACC_R", "wheel_front": "WHEEL_ACC_F",
             "wheel_rear": "WHEEL_ACC_R"}


# -- parsing ---------------------------------------------------------------------------------


def test_parse_fault_examples():
    assert parse_fault("drop@2+0.5:30,axle=rear") == Fault("drop", 2.0, 0.5, {"percent": 30.0, "axle": "rear"})
    assert parse_fault("silent@5+0.02") == Fault("silent", 5.0, 0.02, {})
    assert parse_fault("delay@1:3") == Fault("delay", 1.0, None, {"steps": 3, "axle": "both"})
    assert parse_fault("stuck@3+1:wheel_front") == Fault("stuck", 3.0, 1.0, {"sensor": "wheel_front", "value": None})
    assert parse_fault("bias@4:0.3,sensor=body_rear,ramp=2").params == {"value": 0.3, "sensor": "body_rear",
                                                                         "ramp": 2.0}
    # the scenario-table form goes through the same checks
    assert fault_from_mapping({"kind": "noise", "start": 1, "duration": 0.1, "value": 2}) == \
        Fault("noise", 1.0, 0.1, {"value": 2.0, "sensor": "all"})
    assert parse_fault("range@1+0.1") == Fault("range", 1.0, 0.1, {"sensor": "body_front", "value": None})
    assert fault_from_mapping({"kind": "range", "start": 1, "sensor": "wheel_rear", "value": -320}) == \
        parse_fault("range@1:wheel_rear,value=-320")


@pytest.mark.parametrize(("text", "message"), [
    ("wobble@1", "unknown fault kind 'wobble'"),
    ("drop", "KIND@START"),
    ("drop@x", "start must be a number"),
    ("drop@-1", "start must be >= 0"),
    ("drop@1+0", "duration must be > 0"),
    ("drop@1:200", "percent must be in 0..100"),
    ("drop@1:axle=top", "axle must be one of"),
    ("drop@1:foo=2", "unknown parameter(s) ['foo']"),
    ("delay@1:2.5", "steps must be an integer"),
    ("stuck@1:sensor=knee", "sensor must be one of"),
    ("silent@1:5", "expected NAME=VALUE, got '5'"),
    ("drop@1:30,40", "expected NAME=VALUE, got '40'"),
    ("drop@1:axle=rear,axle=front", "parameter 'axle' given twice"),
    ("drop@inf", "start must be a finite number of s"),
    ("noise@1:nan", "value must be a finite number"),
    ("range@1:all", "fault range: sensor must be one of ['body_front'"),  # one accelerometer
    ("range@1:value=inf", "value must be a finite number"),
])
def test_bad_fault_specs_raise_one_clear_line(text, message):
    with pytest.raises(FaultSpecError) as info:
        parse_fault(text)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, HilError) and isinstance(info.value, ValueError)


def test_bad_tables_raise():
    for table in ({"start": 1}, {"kind": "drop"}, {"kind": "drop", "start": True}, "drop@1",
                  {"kind": "noise", "start": 1, "value": "loud"}):
        with pytest.raises(FaultSpecError):
            fault_from_mapping(table)


# full precision, tiny and huge too: the text form must carry every digit and never an exponent
_NUMBERS = st.floats(min_value=0, max_value=1e7, allow_nan=False, allow_subnormal=False)


@st.composite
def faults(draw):
    kind = draw(st.sampled_from(KINDS))
    table = {"kind": kind, "start": draw(_NUMBERS)}
    if draw(st.booleans()):
        table["duration"] = draw(_NUMBERS.filter(lambda x: x > 0))
    if kind in ("drop", "delay", "repeat", "crc", "counter", "dlc"):
        table["axle"] = draw(st.sampled_from(["front", "rear", "both"]))
    if kind == "drop":
        table["percent"] = draw(st.floats(min_value=0, max_value=100, allow_nan=False, allow_subnormal=False))
    if kind == "delay":
        table["steps"] = draw(st.integers(1, 20))
    if kind == "dlc":
        table["dlc"] = draw(st.integers(0, 8))
    if kind in ("stuck", "bias", "noise"):
        table["sensor"] = draw(st.sampled_from(["body_front", "body_rear", "wheel_front", "wheel_rear", "all"]))
    if kind in ("bias", "noise") or (kind == "stuck" and draw(st.booleans())):
        table["value"] = draw(_NUMBERS)
    if kind == "range":
        sensor = table["sensor"] = draw(st.sampled_from(list(SIGNAL_OF)))
        if draw(st.booleans()):  # 1 to 10 LSBs beyond the DBC range, either side: a value the field carries
            _lo, hi = CODEC.contract.signal_range(SIGNAL_OF[sensor])
            lsb = CODEC.contract.signal_resolution(SIGNAL_OF[sensor])
            table["value"] = draw(st.sampled_from([-1, 1])) * (hi + lsb * draw(st.integers(1, 10)))
    return fault_from_mapping(table)


@settings(max_examples=200, deadline=None)
@given(faults())
def test_text_and_table_forms_round_trip(fault):
    assert parse_fault(format_fault(fault)) == fault
    assert fault_from_mapping(fault.to_mapping()) == fault


# -- the pure schedule -----------------------------------------------------------------------


def plain(k: int, accel: np.ndarray, codec: Codec = CODEC) -> list[can.Message]:
    """The frames of step k without faults, built here from the typed frames (stamped with k)."""
    return [codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(accel[0]), float(accel[2]), k)),
            codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(accel[1]), float(accel[3]), k))]


def readings(n: int, seed: int = 5) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, [0.5, 0.5, 5.0, 5.0], (n, 4))


def run_schedule(specs: list[str], n: int = 60, seed: int = 0, codec: Codec = CODEC) -> list[list[can.Message]]:
    sched = FaultSchedule([parse_fault(s) for s in specs], DT, codec.encode, seed)
    acc = readings(n)
    return [sched.step(k, acc[k]) for k in range(n)]


def key(msgs: list[can.Message]) -> list[tuple[int, int, bytes, bool, bool]]:
    return [(m.arbitration_id, m.dlc, bytes(m.data), m.is_remote_frame, bool(m.is_fd)) for m in msgs]


@pytest.mark.parametrize("specs", [["stuck@0.01+0.005", "delay@0.02+0.01:3", "counter@0.035+0.004:axle=rear",
                                    "repeat@0.045+0.003", "noise@0.05+0.002:2"],
                                   ["drop@0.005+0.01:50", "range@0.03+0.002:sensor=wheel_rear"]])
def test_steps_without_an_active_fault_take_the_short_way_with_the_same_frames(specs):
    """FaultSchedule.step's short way (no fault active, nothing left over) against frames(values())
    on a twin schedule, over steps before, inside and after each fault's window."""
    faults = [parse_fault(s) for s in specs]
    short, long_ = FaultSchedule(faults, DT, CODEC.encode, 3), FaultSchedule(faults, DT, CODEC.encode, 3)
    acc = readings(70)
    for k in range(70):
        assert key(short.step(k, acc[k])) == key(long_.frames(k, long_.values(k, acc[k]))), k
        assert np.array_equal(short._last_sent, long_._last_sent)


@pytest.mark.parametrize("codec", [CODEC, SECURED], ids=["plain", "secured"])
def test_no_fault_sends_exactly_the_plain_frames(codec):
    acc = readings(40)
    for k, sent in enumerate(run_schedule([], 40, codec=codec)):
        assert key(sent) == key(plain(k, acc[k], codec))
        # the secured frames: 12-byte FD frames, the plain authentic bytes and the sample stamp k,
        # then FV/MAC zero until signed
        if codec is SECURED:
            assert all(m.is_fd and m.bitrate_switch and m.dlc == 12 for m in sent)
            assert [bytes(m.data)[1:] for m in sent] == [bytes(m.data)[1:] + k.to_bytes(2, "little") + bytes(4)
                                                         for m in plain(k, acc[k])]


def test_fault_window_in_steps():
    # fault at 10 ms for 5 ms: steps 10..14 faulted, 15 clean again
    acc = readings(30)
    sent = run_schedule(["crc@0.01+0.005"], 30)
    for k in range(30):
        crc_ok = [CODEC.decode(m).crc_ok for m in sent[k]]
        assert crc_ok == ([False, False] if 10 <= k < 15 else [True, True]), k
        if not 10 <= k < 15:
            assert key(sent[k]) == key(plain(k, acc[k]))


def test_drop_rate_and_determinism():
    n = 4000
    sent = run_schedule(["drop@0:30,axle=rear"], n, seed=3)
    rear = sum(any(m.arbitration_id == REAR_ID for m in s) for s in sent)
    front = sum(any(m.arbitration_id == FRONT_ID for m in s) for s in sent)
    assert front == n  # only the rear axle is faulted
    lo, hi = binom.ppf([1e-6, 1 - 1e-6], n, 0.7)
    assert lo <= rear <= hi
    assert [key(s) for s in sent] == [key(s) for s in run_schedule(["drop@0:30,axle=rear"], n, seed=3)]
    assert [key(s) for s in sent] != [key(s) for s in run_schedule(["drop@0:30,axle=rear"], n, seed=4)]


def test_delay_sends_the_frame_of_d_steps_before_then_drops_the_stale_ones():
    acc = readings(40)
    sent = run_schedule(["delay@0.01+0.01:3"], 40)  # steps 10..19, 3 steps late
    for k in range(10, 13):
        assert sent[k] == []  # the queue fills
    for k in range(13, 20):
        assert key(sent[k]) == key(plain(k - 3, acc[k - 3]))
    assert key(sent[20]) == key(plain(20, acc[20]))  # over: fresh, the queued 17..19 are gone


def test_repeat_counter_crc_dlc():
    acc = readings(20)
    rep = run_schedule(["repeat@0.005+0.003:axle=front"], 20)
    for k in (5, 6, 7):
        assert key(rep[k])[0] == key(plain(4, acc[4]))[0]  # the frame of step 4 again
        assert key(rep[k])[1] == key(plain(k, acc[k]))[1]  # rear untouched
    cnt = run_schedule(["counter@0.005+0.003"], 20)
    for k in (5, 6, 7):
        for m, ref in zip(cnt[k], plain(k, acc[k])):
            d, r = CODEC.decode(m), CODEC.decode(ref)
            assert d.crc_ok and d.frame.counter == 4  # the last counter sent before the fault, CRC valid
            assert (d.frame.body_accel, d.frame.wheel_accel) == (r.frame.body_accel, r.frame.wheel_accel)
    dlc = run_schedule(["dlc@0.005+0.001:dlc=8,axle=rear"], 20)
    assert [m.dlc for m in dlc[5]] == [6, 8] and bytes(dlc[5][1].data)[:6] == bytes(plain(5, acc[5])[1].data)


def test_a_dlc_fault_on_the_secured_contract_is_a_frame_no_signature_carries(secoc_key):
    """The secured SENS_REAR is 12 bytes: a dlc=8 fault cuts it to 8 (the authentic PDU, its
    sample stamp included); such a frame cannot be signed (sent as it is) and the ECU's SecOC refuses it."""
    acc = readings(20)
    dlc = run_schedule(["dlc@0.005+0.001:dlc=8,axle=rear"], 20, codec=SECURED)
    ref = plain(5, acc[5], SECURED)
    assert [m.dlc for m in dlc[5]] == [12, 8] and bytes(dlc[5][1].data) == bytes(ref[1].data)[:8]
    assert key(dlc[5])[0] == key(ref)[0]  # the front untouched
    plant, ecu = SecOcGuard(SECURED.contract, "PLANT", secoc_key), SecOcGuard(SECURED.contract, "ECU", secoc_key)
    front, rear = (plant.sign(m) for m in dlc[5])
    assert plant.carries(front) and not plant.carries(rear)
    assert bytes(rear.data) == bytes(dlc[5][1].data)  # not signed: sent as the fault left it
    assert ecu.verify(front) is None and ecu.verify(rear) == "secoc_bad_length"


def test_silent_suppresses_everything_and_the_lockstep_marker_closes_the_step():
    sched = FaultSchedule([parse_fault("silent@0.002+0.002")], DT, CODEC.encode)
    acc = readings(6)
    sent = [sched.step(k, acc[k]) for k in range(6)]
    assert [len(s) for s in sent] == [2, 2, 0, 0, 2, 2]
    assert [sched.silent(k) for k in range(6)] == [False, False, True, True, False, False]
    marker = lockstep_marker(sent[2], REAR_ID)
    assert len(marker) == 1 and marker[0].is_remote_frame and marker[0].arbitration_id == REAR_ID
    assert lockstep_marker(sent[0], REAR_ID) == sent[0]  # SENS_REAR there: nothing added


def test_the_secured_lockstep_marker_is_step_end_also_after_an_unsignable_sens_rear(secoc_key):
    """On the secured contract the step marker is a STEP_END frame (signed, not a bare remote frame
    anyone could send); a SENS_REAR that cannot be signed (wrong DLC) does not end the step either."""
    guard = SecOcGuard(SECURED.contract, "PLANT", secoc_key)
    end = SECURED.encode(StepEndFrame(2))
    assert end.arbitration_id == STEP_END_ID and end.is_fd and not end.is_remote_frame
    sched = FaultSchedule([parse_fault("silent@0.002+0.001"), parse_fault("dlc@0.004+0.001:5,axle=rear")], DT,
                          SECURED.encode)
    acc = readings(6)
    sent = [lockstep_marker(sched.step(k, acc[k]), REAR_ID, end, guard.carries) for k in range(6)]
    assert [len(s) for s in sent] == [2, 2, 1, 2, 3, 2]
    assert sent[2] == [end] and sent[4][-1] is end and sent[4][1].dlc == 5
    assert all(end not in s for k, s in enumerate(sent) if k not in (2, 4))
    ecu = SecOcGuard(SECURED.contract, "ECU", secoc_key)
    assert ecu.verify(guard.sign(end)) is None  # the marker is authentic
    assert ecu.verify(can.Message(arbitration_id=STEP_END_ID, is_extended_id=False, is_fd=True,
                                  data=bytes(end.data))) == "secoc_bad_mac"  # an unsigned one is not


def test_a_crc_fault_on_the_secured_contract_keeps_the_fd_frame_and_is_signed(secoc_key):
    acc = readings(20)
    sent = run_schedule(["crc@0.005+0.001"], 20, codec=SECURED)
    ref = plain(5, acc[5], SECURED)
    assert [(m.is_fd, m.bitrate_switch, m.dlc) for m in sent[5]] == [(True, True, 12)] * 2
    assert [bytes(m.data)[1:] for m in sent[5]] == [bytes(m.data)[1:] for m in ref]  # only the CRC byte differs
    plant, ecu = SecOcGuard(SECURED.contract, "PLANT", secoc_key), SecOcGuard(SECURED.contract, "ECU", secoc_key)
    for m in sent[5]:
        signed = plant.sign(m)
        assert ecu.verify(signed) is None and not SECURED.decode(signed).crc_ok  # authentic, E2E sees the CRC


def raw_signals(codec: Codec, msg: can.Message) -> dict[str, int]:
    """The raw value of every signal of ``msg`` (cantools, no scaling)."""
    return codec.contract.message(codec.contract.database.get_message_by_frame_id(msg.arbitration_id).name).decode(
        bytes(msg.data), decode_choices=False, scaling=False)


@pytest.mark.parametrize("codec", [CODEC, SECURED], ids=["plain", "secured"])
def test_range_writes_the_raw_field_beyond_the_dbc_range_with_a_valid_crc(codec, secoc_key):
    """Default: the largest raw value the field carries (BODY_ACC_F: 16-bit signed, 0x7FFF), every other
    signal as the plain encoding sends it; E2E valid, so the ECU's decode sees it out of range only; on
    the secured contract the plant's guard signs it afterwards and the ECU's guard accepts it."""
    acc = readings(8)
    sent = run_schedule(["range@0.003+0.002", "range@0.004+0.001:wheel_rear,value=-320"], 8, codec=codec)
    sig = codec.contract.message("SENS_FRONT").get_signal_by_name("BODY_ACC_F")
    top = (1 << (sig.length - 1)) - 1  # a signed field's largest raw value
    assert codec.contract.signal_range("BODY_ACC_F")[1] < top * sig.scale + sig.offset  # beyond max
    for k in range(8):
        ref = plain(k, acc[k], codec)
        if k not in (3, 4):
            assert key(sent[k]) == key(ref), k
            continue
        front, rear = sent[k]
        assert [(m.dlc, m.is_fd) for m in sent[k]] == [(m.dlc, m.is_fd) for m in ref]
        expect = {**raw_signals(codec, ref[0]), "BODY_ACC_F": top, "SENS_FRONT_CRC": front.data[0]}
        assert raw_signals(codec, front) == expect
        d = codec.decode(front)
        assert d.crc_ok and not d.in_range and d.frame.body_accel == pytest.approx(top * sig.scale)
        if k == 4:  # the second fault: the rear wheel sensor at -320 m/s^2 (raw -32000)
            assert raw_signals(codec, rear)["WHEEL_ACC_R"] == -32000
            assert codec.decode(rear).crc_ok and not codec.decode(rear).in_range
        else:
            assert key([rear]) == key(ref[1:])
    if codec is SECURED:
        plant, ecu = SecOcGuard(codec.contract, "PLANT", secoc_key), SecOcGuard(codec.contract, "ECU", secoc_key)
        signed = plant.sign(sent[3][0])
        assert ecu.verify(signed) is None and not codec.decode(signed).in_range and codec.decode(signed).crc_ok
    described = FaultSchedule([parse_fault("range@0")], DT, codec.encode).describe()[0]["params"]
    assert described == {"sensor": "body_front", "value": top * sig.scale, "signal": "BODY_ACC_F", "raw": top}


@pytest.mark.parametrize(("spec", "message"), [
    ("range@0:value=39", "value 39 m/s^2 is inside BODY_ACC_F's DBC range [-39.24|39.24]"),
    ("range@0:wheel_front,value=-400", "value -400 m/s^2 does not fit WHEEL_ACC_F: its 16-bit field carries "
                                       "-327.68..327.67 m/s^2"),
])
def test_a_range_fault_the_contract_cannot_carry_is_one_error_line(spec, message):
    with pytest.raises(FaultSpecError) as info:
        FaultSchedule([parse_fault(spec)], DT, CODEC.encode)
    assert message in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(FaultSpecError, match="needs the contract"):
        FaultSchedule([parse_fault("range@0")], DT, lambda frame: CODEC.encode(frame))  # no codec to ask
    FaultSchedule([parse_fault("range@0")], DT, lambda frame: CODEC.encode(frame), contract=CODEC.contract)


@settings(max_examples=40, deadline=None)
@given(st.lists(faults(), max_size=4), st.integers(0, 3))
# found by hypothesis: a frame cut to no bytes by a dlc fault, then a crc fault on it (an IndexError)
@example([Fault("dlc", 0, None, {"dlc": 0, "axle": "rear"}), Fault("crc", 0, None, {"axle": "rear"})], 0)
def test_at_most_one_sens_rear_per_step_whatever_the_faults(fs, seed):
    fs = [Fault(f.kind, f.start / 1000.0, None if f.duration is None else f.duration / 1000.0, f.params)
          for f in fs]  # into the 100 simulated ms below
    sched = FaultSchedule(fs, DT, CODEC.encode, seed)
    acc = readings(100, seed)
    for k in range(100):
        sent = lockstep_marker(sched.step(k, acc[k]), REAR_ID)
        assert sum(m.arbitration_id == REAR_ID for m in sent) == 1
        for m in sent:
            if not m.is_remote_frame and m.dlc == CODEC.contract.dlc("SENS_REAR"):
                CODEC.decode(m)  # whatever the faults, a frame of the right length stays decodable


def test_value_faults():
    acc = readings(200)
    sched = FaultSchedule([parse_fault("stuck@0.01+0.01:body_rear"), parse_fault("bias@0.05+0.02:0.4,ramp=0.01"),
                           parse_fault("noise@0.1+0.08:2.0,sensor=wheel_front")], DT, CODEC.encode, seed=1)
    out = np.array([sched.values(k, acc[k]) for k in range(200)])
    np.testing.assert_array_equal(out[10:20, 1], acc[9, 1])  # frozen at the last value sent
    np.testing.assert_array_equal(np.delete(out[10:20], 1, axis=1), np.delete(acc[10:20], 1, axis=1))
    np.testing.assert_allclose(out[50:70, 0] - acc[50:70, 0], np.minimum(1, np.arange(1, 21) / 10) * 0.4)
    added = out[100:180, 2] - acc[100:180, 2]
    lo, hi = chi2.ppf([1e-6, 1 - 1e-6], 80)
    assert lo <= np.sum(added ** 2) / 2.0 ** 2 <= hi
    clean = np.r_[0:10, 20:50, 70:100, 180:200]
    np.testing.assert_array_equal(out[clean], acc[clean])


def test_stuck_count_matches_monte_carlo_repeat_probability():
    """The repeat probability behind stuck_counts, against quantised white noise."""
    noise = SensorNoise()
    rng = np.random.default_rng(11)
    for sigma, lsb in ((noise.body_density * 9.80665 * np.sqrt(500), noise.body_lsb),
                       (noise.wheel_density * 9.80665 * np.sqrt(500), noise.wheel_lsb)):
        raw = np.round(rng.normal(0, sigma, 2_000_000) / lsb)
        p_mc = np.mean(raw[1:] == raw[:-1])
        p = lsb / (2 * np.sqrt(np.pi) * sigma)
        assert p_mc == pytest.approx(p, rel=0.03)
    np.testing.assert_array_equal(STUCK, [7, 7, 8, 8])


# -- the ECU against each fault, in a pure closed loop ----------------------------------------


def closed_loop(specs: list[str], duration: float, road: str = "paper", seed: int = 0,
                key: str | None = None) -> dict:
    """Plant physics -> sensors -> faults -> EcuCore -> actuator, step by step; no bus, no clock.

    On the plain contract; with ``key`` on the secured one: each frame the schedule sends is signed
    by the plant's guard and verified first by the ECU's (as the nodes do; a refused frame is only
    counted in the ECU's ``rejected`` by its ``secoc_*`` reason)."""
    params = HALF_CARS["iwm"]
    r = make_road(road, speed=20.0, seed=0)
    n = int(round(duration / DT))
    plant = PlantCore(params, r.profiles(DT, n, wheel_delays(params.wheelbase, r.speed)), DT, Actuator(),
                      SensorConfig())
    codec = CODEC if key is None else SECURED
    sched = FaultSchedule([parse_fault(s) for s in specs], DT, codec.encode, seed)
    ecu = EcuCore(Codec(codec.contract), make_law("skyhook", c_sky=2500.0), Estimator(dt=DT),
                  stuck_count=STUCK, nis_limit=HIL_NIS_LIMIT)
    if key is None:
        deliver = ecu.on_frame
    else:
        signer, verifier = SecOcGuard(codec.contract, "PLANT", key), SecOcGuard(codec.contract, "ECU", key)

        def deliver(msg: can.Message) -> None:
            signed = signer.sign(msg)
            reason = verifier.verify(signed)
            if reason is None:
                ecu.on_frame(signed)
            else:
                ecu.rejected[reason] += 1
    flags, modes, force = np.zeros(n, int), np.zeros(n, int), np.zeros((n, 2))
    for k in range(n):
        for msg in sched.step(k, plant.sense()):
            deliver(msg)
        res = ecu.cycle()
        u = np.array([res.command.force_front, res.command.force_rear])
        plant.advance(u)
        flags[k], modes[k], force[k] = int(ecu.faults), int(res.mode), u
    return {"flags": flags, "modes": modes, "force": force, "ecu": ecu, "schedule": sched}


K0, K1 = 300, 400  # every fault below: at 0.3 s for 0.1 s
CASES = [
    # spec, flag expected, cycles to detection (at most), reason counted where
    ("crc@0.3+0.1", FaultFlag.WRONG_CRC, 1, ("rejected", "wrong_crc")),
    ("dlc@0.3+0.1:5", FaultFlag.BAD_LENGTH, 1, ("rejected", "bad_length")),
    ("repeat@0.3+0.1", FaultFlag.REPEATED, 1, ("rejected", "repeated")),
    ("counter@0.3+0.1", FaultFlag.REPEATED, 1, ("rejected", "repeated")),
    ("silent@0.3+0.1", FaultFlag.SENSOR_TIMEOUT, 3, ("detected", "sensor_timeout")),
    ("drop@0.3+0.1:100,axle=front", FaultFlag.SENSOR_TIMEOUT, 3, ("detected", "sensor_timeout")),
    ("delay@0.3+0.1:5", FaultFlag.SENSOR_TIMEOUT, 3, ("detected", "sensor_timeout")),
    ("noise@0.3+0.1:1.0", FaultFlag.IMPLAUSIBLE, 3, ("detected", "implausible")),
    ("bias@0.3+0.1:1.0,sensor=body_rear", FaultFlag.IMPLAUSIBLE, 2, ("detected", "implausible")),
    ("stuck@0.3+0.1:body_rear,value=3", FaultFlag.IMPLAUSIBLE, 2, ("detected", "implausible")),
    # a sensor frozen at its own last value is only seen by the repeats: 7 in a row for a body sensor
    ("stuck@0.3+0.1:body_front", FaultFlag.STUCK_SENSOR, STUCK[0] - 1, ("detected", "stuck_sensor")),
    ("stuck@0.3+0.1:wheel_front", FaultFlag.STUCK_SENSOR, STUCK[2] - 1, ("detected", "stuck_sensor")),
    # refused by the range check (E2E valid): the front set is missing too, SENSOR_TIMEOUT at the 3rd cycle
    ("range@0.3+0.1", FaultFlag.OUT_OF_RANGE, 1, ("rejected", "out_of_range")),
]

#: the same table on the secured contract: a wrong-DLC frame cannot be signed, SecOC refuses it
#: (counted as secoc_bad_length, no flag of its own) and the ECU sees a missing frame: SENSOR_TIMEOUT
#: by the 3rd cycle instead of BAD_LENGTH; the CRC, counter and value faults reach E2E and the
#: estimator as on the plain contract (the plant signs after injecting them)
SECURED_CASES = [
    pytest.param(c[0], FaultFlag.SENSOR_TIMEOUT, 3, ("rejected", "secoc_bad_length"), id=c[0])
    if c[0].startswith("dlc@") else pytest.param(*c, id=c[0])
    for c in CASES
]


@pytest.mark.parametrize(("spec", "flag", "within", "counted"), CASES, ids=[c[0] for c in CASES])
def test_each_fault_is_detected_counted_falls_back_and_recovers(spec, flag, within, counted):
    check_detected_counted_falls_back_and_recovers(closed_loop([spec], 0.6), flag, within, counted, spec)


@pytest.mark.parametrize(("spec", "flag", "within", "counted"), SECURED_CASES)
def test_each_fault_on_the_secured_contract_is_detected_counted_falls_back_and_recovers(spec, flag, within, counted,
                                                                                        secoc_key):
    run = closed_loop([spec], 0.6, key=secoc_key)
    check_detected_counted_falls_back_and_recovers(run, flag, within, counted, spec)
    # a frame SecOC refuses sets no flag of its own: never BAD_LENGTH on the secured contract
    assert not np.any(run["flags"] & FaultFlag.BAD_LENGTH)
    secoc = {r: n for r, n in run["ecu"].rejected.items() if r.startswith("secoc_")}
    assert secoc == ({"secoc_bad_length": 200} if spec.startswith("dlc@") else {}), secoc  # 100 steps, 2 axles


def check_detected_counted_falls_back_and_recovers(run: dict, flag: FaultFlag, within: int, counted: tuple[str, str],
                                                   spec: str) -> None:
    flags, modes, force, ecu = run["flags"], run["modes"], run["force"], run["ecu"]
    assert np.all(flags[100:K0] == 0) and np.all(modes[100:K0] == EcuMode.ACTIVE)  # clean before
    hit = np.flatnonzero(flags[K0:] & flag)
    assert hit.size and hit[0] + 1 <= within, (spec, hit[:5], flags[K0:K0 + 8])
    counter = getattr(ecu, counted[0])
    assert counter[counted[1]] >= 1, dict(counter)
    # passive fallback with zero force, entered by the 3rd faulted cycle (the stuck repeats: at detection)
    fell = np.flatnonzero(modes[K0:] == EcuMode.PASSIVE_FALLBACK)
    assert fell.size and fell[0] + 1 <= max(3, within), (spec, modes[K0:K0 + 8])
    assert np.all(force[K0 + fell[0]:K1][modes[K0 + fell[0]:K1] == EcuMode.PASSIVE_FALLBACK] == 0.0)
    assert ecu.fallbacks >= 1
    # recovered after the fault: active again, flags clear, the law back in charge
    back = np.flatnonzero(modes[K1:] == EcuMode.ACTIVE)
    assert back.size and back[0] < 40, (spec, modes[K1:K1 + 40])
    assert np.all(modes[K1 + 60:] == EcuMode.ACTIVE) and np.all(flags[K1 + 60:] == 0)
    assert np.any(force[K1 + 60:] != 0.0)
    # the report's reading of the same records agrees
    row = fault_outcomes(run["schedule"].describe(), np.arange(len(flags)), flags, modes, DT)[0]
    assert row["cycles_to_detection"] <= within and row["fallback"]
    assert row["recovered_s"] == pytest.approx((K1 + back[0]) * DT)


def test_status_frame_carries_the_fault_and_the_mode():
    run = closed_loop(["silent@0.3+0.1"], 0.35)
    frame = CODEC.decode(CODEC.encode(run["ecu"].status_frame())).frame
    assert isinstance(frame, StatusFrame)
    assert frame.mode is EcuMode.PASSIVE_FALLBACK and frame.fault_flags == FaultFlag.SENSOR_TIMEOUT


def test_a_slow_bias_step_is_estimated_not_flagged():
    """A 5 mg step on one body sensor stays below the NIS limit: the bias state absorbs it."""
    run = closed_loop(["bias@1:0.05,sensor=body_front"], 8.0)
    ecu = run["ecu"]
    assert ecu.fallbacks == 0 and not ecu.detected and np.all(run["flags"] == 0)
    bias = ecu.estimator.x[8:12]  # b_bf, b_br, b_wf, b_wr
    assert bias[0] == pytest.approx(0.05, rel=0.1)
    assert abs(bias[1]) < 0.005


def test_wheel_value_faults_below_the_road_driven_innovation_are_not_flagged():
    """The wheel accelerometer's innovation is ~5 m/s^2 rms (the unknown road), so a 2 m/s^2 noise burst
    or bias on it stays inside the NIS limit: only the repeat count (stuck), timeouts and E2E see the wheel."""
    S = np.linalg.inv(Estimator(dt=DT)._SI_ss)
    assert np.sqrt(S[2, 2]) > 4.0 and np.sqrt(S[0, 0]) < 0.03
    run = closed_loop(["noise@0.3+0.1:2.0,sensor=wheel_front", "bias@0.4+0.1:2.0,sensor=wheel_rear"], 0.6)
    assert not run["ecu"].detected and np.all(run["modes"][100:] == EcuMode.ACTIVE)


@pytest.mark.parametrize("road", ["paper", "bump"])
def test_no_false_alarm_without_faults(road):
    run = closed_loop([], 5.0, road=road)
    assert not run["ecu"].detected and run["ecu"].fallbacks == 0



def test_fault_outcomes_from_the_changes_only_equal_those_from_every_cycle():
    """The ECU's detection log (only the cycles where the flags or the mode change) gives the
    same faults section as its per-cycle records; so does the log up to a cycle, then records."""
    run = closed_loop(["silent@0.1+0.05", "crc@0.25+0.02:axle=rear", "noise@0.4+0.05:1.0"], 0.6)
    flags, modes, sched = run["flags"], run["modes"], run["schedule"].describe()
    steps = np.arange(len(flags))
    dense = fault_outcomes(sched, steps, flags, modes, DT)
    assert all(r["fallback"] and r["recovered_s"] is not None for r in dense), dense
    change = np.r_[True, (flags[1:] != flags[:-1]) | (modes[1:] != modes[:-1])]
    assert change.sum() < 40
    assert fault_outcomes(sched, steps[change], flags[change], modes[change], DT) == dense
    for first in (120, 260, 500):  # records kept from cycle `first` on, changes before it
        keep = change & (steps < first) | (steps >= first)
        assert fault_outcomes(sched, steps[keep], flags[keep], modes[keep], DT) == dense, first


# -- the plant's own guard: lost actuator commands --------------------------------------------


def test_lost_commands_bring_the_force_to_zero_at_exactly_three_cycles(secoc_key):
    from hil_suspension.dbc import CommandFrame

    # the secured default contract: the plant needs the pair's key
    node = PlantNode(PlantConfig(duration=0.01, secoc_key=secoc_key), BusConfig("virtual", "test-faults-unused"))
    assert node.config.command_timeout == 3
    node._apply(CommandFrame(0, 0, 800.0, -600.0), 0, 0)
    applied = []
    for k in range(1, 6):
        node._apply(None, k, 0)
        applied.append(tuple(node._u))
    assert applied[:2] == [(800.0, -600.0)] * 2  # 1 and 2 lost cycles: the last command holds
    assert applied[2:] == [(0.0, 0.0)] * 3  # the 3rd lost cycle: zero force
    assert node.command_timeouts == 1


# -- end to end: lock-step over the virtual bus ------------------------------------------------


def test_lockstep_run_with_faults_reports_them(tmp_path: Path):
    """On the plain contract (--no-secoc): its step marker is a remote SENS_REAR."""
    before = set(threading.enumerate())
    rc = hil(["run", "--in-process", "--no-secoc", "--duration", "1.0", "--out", str(tmp_path), "--json",
              "--fault", "silent@0.3+0.05", "--fault", "crc@0.6+0.05:axle=rear", "--fault", "noise@0.8+0.05:1.0"])
    assert rc == 0
    assert not [t for t in threading.enumerate() if t not in before and t.is_alive()]
    rep = json.loads((tmp_path / "report.json").read_text())
    # lock-step did not stall: one command per step, also for the steps without sensor frames
    assert rep["plant"]["steps"] == rep["plant"]["commands"] == rep["ecu"]["cycles"] == 1000
    rows = {r["kind"]: r for r in rep["faults"]}
    assert set(rows) == {"silent", "crc", "noise"}
    assert rows["silent"]["injected_s"] == pytest.approx(0.3)
    assert rows["silent"]["cycles_to_detection"] == 3 and rows["silent"]["flags"] == ["SENSOR_TIMEOUT"]
    assert rows["crc"]["cycles_to_detection"] == 1 and "WRONG_CRC" in rows["crc"]["flags"]
    assert rows["noise"]["cycles_to_detection"] <= 2 and rows["noise"]["flags"] == ["IMPLAUSIBLE"]
    for r in rows.values():
        assert r["fallback"] and r["recovered_s"] is not None and r["recovered_s"] >= r["injected_s"] + 0.05
    assert rep["ecu"]["detected"]["sensor_timeout"] >= 1 and rep["ecu"]["rejected"]["wrong_crc"] == 50
    # the bus shows it too: remote SENS_REAR markers while silent, status frames in fallback with the flags
    log = list(can.LogReader(str(tmp_path / "run.log")))
    assert sum(m.is_remote_frame and m.arbitration_id == REAR_ID for m in log) == 50
    status = [CODEC.decode(m).frame for m in log if m.arbitration_id == CODEC.contract.frame_id("ECU_STATUS")]
    assert any(s.mode is EcuMode.PASSIVE_FALLBACK and s.fault_flags & FaultFlag.SENSOR_TIMEOUT for s in status)
    assert status[-1].mode is EcuMode.ACTIVE


def test_secured_lockstep_run_with_faults_reports_them(tmp_path: Path):
    """The secured default contract (hil run makes the key): the step marker is a signed STEP_END,
    sent for the silent steps and for the steps whose SENS_REAR a dlc fault made unsignable; that
    dlc fault is a missing frame to the ECU (SENSOR_TIMEOUT at the 3rd cycle), refused by SecOC."""
    before = set(threading.enumerate())
    rc = hil(["run", "--in-process", "--duration", "1.0", "--out", str(tmp_path), "--json",
              "--fault", "silent@0.3+0.05", "--fault", "dlc@0.6+0.05:5,axle=rear", "--fault", "noise@0.8+0.05:1.0"])
    assert rc == 0
    assert not [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert (tmp_path / "secoc.key").is_file()  # the run's own key
    rep = json.loads((tmp_path / "report.json").read_text())
    # lock-step did not stall: one command per step, also for the steps without (usable) sensor frames
    assert rep["plant"]["steps"] == rep["plant"]["commands"] == rep["ecu"]["cycles"] == 1000
    rows = {r["kind"]: r for r in rep["faults"]}
    assert set(rows) == {"silent", "dlc", "noise"}
    assert rows["silent"]["injected_s"] == pytest.approx(0.3)
    assert rows["silent"]["cycles_to_detection"] == 3 and rows["silent"]["flags"] == ["SENSOR_TIMEOUT"]
    assert rows["dlc"]["cycles_to_detection"] == 3 and rows["dlc"]["flags"] == ["SENSOR_TIMEOUT"]
    assert rows["noise"]["cycles_to_detection"] <= 2 and rows["noise"]["flags"] == ["IMPLAUSIBLE"]
    for r in rows.values():
        assert r["fallback"] and r["recovered_s"] is not None and r["recovered_s"] >= r["injected_s"] + 0.05
    assert rep["ecu"]["detected"]["sensor_timeout"] >= 2 and rep["ecu"]["rejected"]["secoc_bad_length"] == 50
    assert "bad_length" not in rep["ecu"]["rejected"] and not rep["plant"]["rejected"]
    # the bus: no remote frame at all, one STEP_END per silent or dlc-faulted step, 5-byte SENS_REAR frames
    log = list(can.LogReader(str(tmp_path / "run.log")))
    assert not any(m.is_remote_frame for m in log)
    ends = [m for m in log if m.arbitration_id == STEP_END_ID]
    assert len(ends) == 100 and all(m.is_fd and m.dlc == 8 for m in ends)
    assert sum(m.arbitration_id == REAR_ID and m.dlc == 5 for m in log) == 50
    secured = SECURED.contract
    for name in ("SENS_FRONT", "ACT_CMD", "ECU_STATUS"):
        frames = [m for m in log if m.arbitration_id == secured.frame_id(name)]
        assert frames and all(m.is_fd and m.dlc == 12 for m in frames), name
    status = [SECURED.decode(m).frame for m in log if m.arbitration_id == secured.frame_id("ECU_STATUS")]
    assert any(s.mode is EcuMode.PASSIVE_FALLBACK and s.fault_flags & FaultFlag.SENSOR_TIMEOUT for s in status)
    assert not any(s.fault_flags & FaultFlag.BAD_LENGTH for s in status)
    assert status[-1].mode is EcuMode.ACTIVE


#: the fault table through hil run on the secured default contract: each fault of SECURED_CASES
#: 0.1 s long, one every 0.3 s from 0.3 s (0.2 s to recover between them), in one lock-step run
TABLE_START, TABLE_EVERY = 0.3, 0.3


def _staggered(spec: str, i: int) -> str:
    f = parse_fault(spec)
    return format_fault(Fault(f.kind, TABLE_START + i * TABLE_EVERY, f.duration, f.params))


@pytest.fixture(scope="module")
def secured_table_run(tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("secured-table")
    specs = [_staggered(p.values[0], i) for i, p in enumerate(SECURED_CASES)]
    argv = ["run", "--in-process", "--duration", f"{TABLE_START + len(specs) * TABLE_EVERY:g}", "--out", str(out),
            "--json", *(a for spec in specs for a in ("--fault", spec))]
    assert hil(argv) == 0
    return json.loads((out / "report.json").read_text())


@pytest.mark.parametrize(("spec", "flag", "within", "counted"), SECURED_CASES)
def test_each_fault_through_hil_run_on_the_secured_contract(secured_table_run, spec, flag, within, counted):
    rep = secured_table_run
    assert rep["plant"]["steps"] == rep["plant"]["commands"] == rep["ecu"]["cycles"]
    i = [p.values[0] for p in SECURED_CASES].index(spec)
    row = rep["faults"][i]
    assert row["spec"] == _staggered(spec, i)
    start = TABLE_START + i * TABLE_EVERY
    assert row["injected_s"] == pytest.approx(start)
    assert flag.name in row["flags"] and row["cycles_to_detection"] <= within, row
    assert "BAD_LENGTH" not in row["flags"]  # a frame SecOC refuses sets no flag of its own
    assert rep["ecu"][counted[0]][counted[1]] >= 1, rep["ecu"][counted[0]]
    # passive fallback, then active again within 40 cycles of the fault's end
    assert row["fallback"] and row["fallback_s"] <= start + (max(3, within) - 1) * DT + 1e-9, row
    assert row["recovered_s"] is not None and start + 0.1 <= row["recovered_s"] < start + 0.1 + 0.04, row


def test_hil_run_with_a_bad_fault_is_one_error_line(tmp_path: Path, capsys):
    assert hil(["run", "--in-process", "--duration", "0.1", "--out", str(tmp_path), "--fault", "wobble@1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: unknown fault kind 'wobble'")


@pytest.mark.parametrize("contract", [pytest.param(["--no-secoc"], id="plain"),
                                      pytest.param([], id="secured")])
def test_a_long_run_keeps_its_last_records_and_still_matches_every_fault(tmp_path: Path, contract: list[str]):
    """ECU records in a ring of 1000 cycles over a 2 s run: the report says which cycles are kept;
    a fault before them is still matched (the detection log), one inside them too; the kept records
    are exactly the last 1000 of an unbounded run; the estimator error is over the kept cycles."""
    from hil_suspension.bench.report import RunReport, estimator_error

    faults = [*contract, "--fault", "silent@0.4+0.05", "--fault", "crc@1.5+0.05:axle=rear"]
    full, ring = tmp_path / "full", tmp_path / "ring"
    assert hil(["run", "--in-process", "--duration", "2.0", "--out", str(full), "--json", *faults]) == 0
    assert hil(["run", "--in-process", "--duration", "2.0", "--out", str(ring), "--json", "--ecu-capacity", "1000",
                *faults]) == 0
    a, b = (json.loads((d / "report.json").read_text()) for d in (full, ring))
    assert a["ecu"]["records"] == {"cycles": 2000, "kept": 2000, "first_cycle": 0, "last_cycle": 1999, "dropped": 0,
                                   "capacity": 1_200_000, "changes": a["ecu"]["records"]["changes"]}
    assert b["ecu"]["records"] == {**a["ecu"]["records"], "kept": 1000, "first_cycle": 1000, "dropped": 1000,
                                   "capacity": 1000}
    rows = {r["kind"]: r for r in b["faults"]}
    assert rows["silent"]["cycles_to_detection"] == 3 and rows["silent"]["flags"] == ["SENSOR_TIMEOUT"]
    assert rows["crc"]["cycles_to_detection"] == 1 and "WRONG_CRC" in rows["crc"]["flags"]
    for r in rows.values():
        assert r["fallback"] and r["recovered_s"] is not None
    assert b["faults"] == a["faults"] and b["metrics"] == a["metrics"]
    ea, eb = np.load(full / "ecu.npz"), np.load(ring / "ecu.npz")
    assert int(eb["first_cycle"]) == 1000 and len(eb["time_ns"]) == 1000
    for key in ("counter", "estimate", "force", "flags", "mode"):
        np.testing.assert_array_equal(eb[key], ea[key][1000:], err_msg=key)
    plant = np.load(ring / "plant.npz")
    err = estimator_error(plant, eb, DT, settle=0.5)
    assert err["matched"] == 1000 - np.sum(eb["counter"] < 0)  # every kept cycle with a set, none before
    assert err == {**estimator_error(np.load(full / "plant.npz"), ea, DT, settle=1.0), "settle_s": 0.5}
    assert "ECU records: the last 1000 cycles kept (1000..1999), 1000 earlier ones dropped" in RunReport.from_out(ring).format()
