"""The ECU through its single ingress ``EcuCore.on_frame`` and its ``cycle()``, with no bus.

Frames are built with the Codec (the DBC is the only source of IDs, layout and
DataIDs); one sensor frame is also checked against a hand-computed byte table
whose CRC comes from an independent bitwise CRC8H2F.

Every test runs on the plain contract (``suspension-plain.dbc``, classical CAN) and on the
secured one (``suspension.dbc``: 12-byte CAN FD frames, the E2E CRC over the authentic PDU, then
the SecOC trailer). ``EcuCore`` has no SecOC layer (its node verifies frames before them), so on
the secured contract the frames here carry the codec's unsigned trailer (FV and MAC 0).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from hil_suspension.dbc import (
    Axle,
    Codec,
    CommandFrame,
    Contract,
    EcuMode,
    FaultFlag,
    SensorFrame,
    StatusFrame,
    protect,
)
from hil_suspension.ecu.core import CycleResult, EcuCore
from hil_suspension.ecu.estimator import Estimator
from hil_suspension.ecu.laws import make_law
from test_dbc import crc8h2f  # the independent bitwise CRC8H2F

pytestmark = pytest.mark.timeout(30)

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_CYCLES = 3
RECOVER_CYCLES = 3


# -- helpers ---------------------------------------------------------------------------------



@pytest.fixture(scope="module", params=["plain", "secured"])
def codec(request) -> Codec:
    return Codec(Contract.load_plain() if request.param == "plain" else Contract.load())


def like(msg: can.Message, data: bytes) -> can.Message:
    """A frame with ``msg``'s ID and format (classical or CAN FD) carrying ``data``."""
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data,
                       is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)


def authentic_length(codec: Codec, name: str) -> int:
    """The bytes the E2E CRC covers: the authentic PDU on the secured contract, the whole frame on the plain one."""
    layout = codec.contract.secoc(name)
    return layout.authentic if layout is not None else codec.contract.dlc(name)


@pytest.fixture
def core(codec: Codec) -> EcuCore:
    # a fresh Codec per core would be cleaner for `saturated`, but the ECU never encodes sensor frames
    return EcuCore(Codec(codec.contract), make_law("skyhook", c_sky=2500.0), Estimator(dt=1e-3),
                   timeout_cycles=TIMEOUT_CYCLES, recover_cycles=RECOVER_CYCLES)


def sensor_pair(codec: Codec, counter: int, body=(0.5, -0.4), wheel=(3.0, -2.0)) -> tuple[can.Message, can.Message]:
    front = codec.encode(SensorFrame(Axle.FRONT, counter, body[0], wheel[0]))
    rear = codec.encode(SensorFrame(Axle.REAR, counter, body[1], wheel[1]))
    return front, rear


def feed_pair(core: EcuCore, codec: Codec, counter: int, **kw) -> bool:
    front, rear = sensor_pair(codec, counter, **kw)
    assert core.on_frame(front) is False  # half a set is never complete
    return core.on_frame(rear)


def good_cycle(core: EcuCore, codec: Codec, counter: int, **kw) -> CycleResult:
    assert feed_pair(core, codec, counter, **kw) is True
    return core.cycle()


def status(core: EcuCore, codec: Codec) -> StatusFrame:
    """The next status frame, through the wire and back."""
    decoded = codec.decode(codec.encode(core.status_frame()))
    assert decoded.crc_ok
    return decoded.frame


def resync(core: EcuCore, codec: Codec, start: int, n: int = 8) -> list[bool]:
    """Feed ``n`` pairs with counters from ``start`` on whatever the E2E state; which cycles updated."""
    updated = []
    for i in range(n):
        front, rear = sensor_pair(codec, (start + i) & 0xF)
        core.on_frame(front)
        core.on_frame(rear)
        updated.append(core.cycle().updated)
    return updated


def activate(core: EcuCore, codec: Codec, n: int = 5) -> int:
    """Bring the ECU to ACTIVE with ``n`` good cycles; returns the next counter."""
    for k in range(n):
        res = good_cycle(core, codec, k & 0xF)
        assert res.mode is EcuMode.ACTIVE
    return n & 0xF


# -- golden bytes ----------------------------------------------------------------------------


def test_independent_crc8h2f_matches_the_autosar_check_value():
    assert crc8h2f(b"123456789") == 0xDF
    assert crc8h2f(b"\x00\x00\x00\x00") == 0x12  # AUTOSAR SWS_CRCLibrary table for CRC8H2F


def test_sensor_frame_golden_bytes(codec: Codec):
    ids = codec.contract.data_id_list("SENS_FRONT")
    assert ids[3] == 19  # E2EDataIDList "16,17,...": DataID of counter 3
    msg = codec.encode(SensorFrame(Axle.FRONT, counter=3, body_accel=1.0, wheel_accel=-2.0))
    # byte 1: counter 3 in the low nibble; BODY_ACC_F = 1.0 / 0.00125 = 800 = 0x0320 LE;
    # WHEEL_ACC_F = -2.0 / 0.01 = -200 = 0xFF38 LE
    body = bytes([0x03, 0x20, 0x03, 0x38, 0xFF])
    crc = crc8h2f(body + bytes([ids[3]]))
    assert crc == 0x16  # the golden CRC, frozen
    if codec.contract.secured:
        # a 12-byte CAN FD frame: the authentic PDU with the sample stamp (SNA 0xFFFF: none given; the
        # CRC covers only the PDU), then the SecOC trailer as the codec leaves it for the node to sign (FV 0, MAC 0)
        assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, msg.is_fd, msg.bitrate_switch) == (
            0x100, False, 12, True, True)
        pdu = body + b"\xff\xff"
        assert bytes(msg.data) == bytes([crc8h2f(pdu + bytes([ids[3]]))]) + pdu + bytes(4)
    else:
        assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, bool(msg.is_fd)) == (0x100, False, 6, False)
        assert bytes(msg.data) == bytes([0x16]) + body


def test_status_frame_round_trips_through_the_codec(codec: Codec):
    frame = StatusFrame(7, EcuMode.PASSIVE_FALLBACK, FaultFlag.SENSOR_TIMEOUT | FaultFlag.WRONG_CRC, 12, 65535)
    decoded = codec.decode(codec.encode(frame))
    assert decoded.crc_ok and decoded.protected and decoded.in_range
    assert decoded.frame == frame
    assert type(decoded.frame.mode) is EcuMode and type(decoded.frame.fault_flags) is FaultFlag


# -- the good path ---------------------------------------------------------------------------


def test_initial_state_is_init_with_no_flags(core: EcuCore, codec: Codec):
    st = status(core, codec)
    assert (st.mode, st.fault_flags, st.rejected, st.overruns) == (EcuMode.INIT, FaultFlag.NONE, 0, 0)


def test_front_rear_pair_updates_the_estimator_and_echoes_the_counter(core: EcuCore, codec: Codec):
    x0 = core.estimator.x.copy()
    front, rear = sensor_pair(codec, 9, body=(2.0, 1.5))
    assert core.on_frame(front) is False
    assert core.on_frame(rear) is True
    res = core.cycle()
    assert res.updated and res.sensor_counter == 9
    assert res.mode is EcuMode.ACTIVE
    assert isinstance(res.command, CommandFrame)
    assert res.command.sensor_counter == 9 and res.command.counter == 0
    assert len(core.estimator.nis) == 1 and core.updates == 1
    assert not np.array_equal(core.estimator.x, x0)
    # the command goes on the wire as a valid ACT_CMD
    decoded = codec.decode(codec.encode(res.command))
    assert decoded.crc_ok and decoded.frame.sensor_counter == 9
    assert dict(core.accepted) == {"sensor": 2} and not core.rejected


def test_pair_needs_the_same_counter_and_is_used_once(core: EcuCore, codec: Codec):
    assert core.on_frame(codec.encode(SensorFrame(Axle.FRONT, 0, 0.0, 0.0))) is False
    assert core.on_frame(codec.encode(SensorFrame(Axle.REAR, 1, 0.0, 0.0))) is False  # counters differ
    res = core.cycle()
    assert not res.updated and res.sensor_counter is None and res.mode is EcuMode.INIT
    assert res.command.force_front == 0.0 and res.command.force_rear == 0.0
    assert feed_pair(core, codec, 2) is True
    assert core.cycle().updated
    assert not core.cycle().updated  # the set was consumed


def test_command_counters_run_and_echo_the_sensor_counter(core: EcuCore, codec: Codec):
    for k in range(20):
        res = good_cycle(core, codec, k & 0xF)
        assert res.command.counter == k & 0xF
        assert res.command.sensor_counter == k & 0xF
    assert core.cycles == core.updates == 20


# -- rejection by reason ---------------------------------------------------------------------


def _foreign_id(codec: Codec, k: int) -> list[can.Message]:
    return [can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(6))]


def _bad_length(codec: Codec, k: int) -> list[can.Message]:
    good = codec.encode(SensorFrame(Axle.FRONT, k, 0.1, 0.2))
    return [like(good, bytes(good.data)[:5])]


def _bad_crc(codec: Codec, k: int) -> list[can.Message]:
    msg = codec.encode(SensorFrame(Axle.FRONT, k, 0.1, 0.2))
    data = bytearray(msg.data)
    data[0] ^= 0x01
    return [like(msg, bytes(data))]


def _repeated(codec: Codec, k: int) -> list[can.Message]:
    return [codec.encode(SensorFrame(Axle.FRONT, k, 0.1, 0.2))] * 2


def _wrong_sequence(codec: Codec, k: int) -> list[can.Message]:
    # one lost frame is tolerated (OK_SOME_LOST); a jump of 4 right after a valid frame is not
    return [codec.encode(SensorFrame(Axle.FRONT, k, 0.1, 0.2)),
            codec.encode(SensorFrame(Axle.FRONT, (k + 4) & 0xF, 0.1, 0.2))]


def _out_of_range(codec: Codec, k: int) -> list[can.Message]:
    # a raw value beyond the DBC range (+-39.24 m/s^2) cannot come from the Codec, which saturates:
    # encode it with cantools unchecked and protect it with the DBC's DataIDs (over the authentic PDU;
    # on the secured contract the SecOC trailer stays 0, as the codec leaves it)
    msg = codec.contract.message("SENS_FRONT")
    values = {"SENS_FRONT_CRC": 0, "SENS_FRONT_CNT": k, "BODY_ACC_F": 40.0, "WHEEL_ACC_F": 0.0}
    values.update({s.name: 0 for s in msg.signals if s.name not in values})
    data = msg.encode(values, scaling=True, strict=False)
    n = authentic_length(codec, "SENS_FRONT")
    data = protect(data[:n], codec.contract.data_id_list("SENS_FRONT")) + data[n:]
    return [can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data,
                        is_fd=msg.is_fd, bitrate_switch=msg.is_fd)]


REJECTIONS = [
    pytest.param(_foreign_id, "unknown_id", FaultFlag.NONE, id="foreign-id"),
    pytest.param(_bad_length, "bad_length", FaultFlag.BAD_LENGTH, id="wrong-dlc"),
    pytest.param(_bad_crc, "wrong_crc", FaultFlag.WRONG_CRC, id="bad-crc"),
    pytest.param(_repeated, "repeated", FaultFlag.REPEATED, id="repeated-counter"),
    pytest.param(_wrong_sequence, "wrong_sequence", FaultFlag.WRONG_SEQUENCE, id="wrong-sequence"),
    pytest.param(_out_of_range, "out_of_range", FaultFlag.OUT_OF_RANGE, id="out-of-range"),
]


@pytest.mark.parametrize(("make", "reason", "flag"), REJECTIONS)
def test_bad_frame_is_rejected_counted_by_reason_and_flagged(core: EcuCore, codec: Codec, make, reason, flag):
    nxt = activate(core, codec)
    assert status(core, codec).fault_flags == FaultFlag.NONE
    msgs = make(codec, nxt)
    results = [core.on_frame(m) for m in msgs]
    assert not any(results)
    assert dict(core.rejected) == {reason: 1}, core.rejected
    # the accepted frames are only the good ones (5 pairs, plus the first of repeated/sequence)
    assert core.accepted["sensor"] == 10 + len(msgs) - 1
    res = core.cycle()
    assert not res.updated
    st = status(core, codec)
    assert st.fault_flags == flag  # exactly this fault, no timeout after one bad cycle
    assert st.rejected == 1
    assert st.mode is EcuMode.ACTIVE
    # the flag is a per-cycle condition: clean cycles clear it, the count stays
    updated = resync(core, codec, nxt + 5)
    assert all(updated[-4:]), updated
    st = status(core, codec)
    assert st.fault_flags == FaultFlag.NONE
    assert st.rejected == sum(core.rejected.values()) >= 1


def test_frames_not_for_the_ecu_are_rejected_without_a_fault(core: EcuCore, codec: Codec):
    activate(core, codec)
    core.on_frame(codec.encode(CommandFrame(0, 0, 10.0, 10.0)))  # its own command echoed back
    assert dict(core.rejected) == {"not_for_ecu": 1}
    core.cycle()
    assert status(core, codec).fault_flags == FaultFlag.NONE


def test_bad_frames_never_raise(core: EcuCore, codec: Codec):
    rng = np.random.default_rng(7)
    ids = [f["can_id"] for f in codec.contract.receive_ids("ECU")] + [0x000, 0x7FF, 0x200, 0x300]
    for _ in range(300):
        # classical frames of 0..8 bytes and CAN FD frames of 0..8 or 12 bytes, on either contract
        fd = bool(rng.random() < 0.5)
        n = int(rng.choice([*range(9), 12])) if fd else int(rng.integers(0, 9))
        data = bytes(rng.integers(0, 256, n, dtype=np.uint8))
        msg = can.Message(arbitration_id=int(rng.choice(ids)), is_extended_id=bool(rng.random() < 0.1), data=data,
                          is_fd=fd, bitrate_switch=fd)
        core.on_frame(msg)
    assert sum(core.rejected.values()) + sum(core.accepted.values()) == 300
    core.cycle()


# -- supervision -----------------------------------------------------------------------------


def test_sensor_timeout_falls_back_to_zero_force_and_recovers(core: EcuCore, codec: Codec):
    nxt = activate(core, codec)
    # after a few good cycles the skyhook demand on a moving body is not zero
    res = good_cycle(core, codec, nxt, body=(3.0, 3.0))
    assert res.mode is EcuMode.ACTIVE and (res.command.force_front, res.command.force_rear) != (0.0, 0.0)
    nxt += 1
    # sensors silent: ACTIVE for timeout_cycles - 1 cycles, then passive fallback with zero force
    for i in range(1, TIMEOUT_CYCLES):
        res = core.cycle()
        assert res.mode is EcuMode.ACTIVE and not res.updated
        assert status(core, codec).fault_flags == FaultFlag.NONE, i
    res = core.cycle()
    assert res.mode is EcuMode.PASSIVE_FALLBACK
    assert (res.command.force_front, res.command.force_rear) == (0.0, 0.0)
    st = status(core, codec)
    assert st.mode is EcuMode.PASSIVE_FALLBACK and st.fault_flags == FaultFlag.SENSOR_TIMEOUT
    assert core.fallbacks == 1
    for _ in range(5):  # stays there while the sensors are away
        res = core.cycle()
        assert res.mode is EcuMode.PASSIVE_FALLBACK and res.command.force_front == res.command.force_rear == 0.0
    # sensors back (the plant did not send meanwhile, counters continue): recover_cycles good cycles
    for i in range(RECOVER_CYCLES - 1):
        res = good_cycle(core, codec, (nxt + i) & 0xF, body=(3.0, 3.0))
        assert res.updated and res.mode is EcuMode.PASSIVE_FALLBACK, i
        assert res.command.force_front == res.command.force_rear == 0.0
        assert status(core, codec).fault_flags == FaultFlag.NONE  # the timeout is over, the fallback is not
    res = good_cycle(core, codec, (nxt + RECOVER_CYCLES - 1) & 0xF, body=(3.0, 3.0))
    assert res.mode is EcuMode.ACTIVE
    assert res.command.force_front != 0.0 and res.command.force_rear != 0.0
    # the forces are the law's on the estimate, limited to the DBC's +-10 kN (this law asks for more)
    demand = core.law(core.estimator.last_corner)
    assert np.abs(demand).max() > 10_000.0
    np.testing.assert_allclose([res.command.force_front, res.command.force_rear], np.clip(demand, -10_000.0, 10_000.0))
    assert status(core, codec).mode is EcuMode.ACTIVE
    assert core.report()["fallbacks"] == 1


def test_recovery_after_lost_frames_relocks_the_counter(core: EcuCore, codec: Codec):
    """Frames lost on the wire: the counter jumps, E2E relocks, the ECU comes back."""
    nxt = activate(core, codec)
    for _ in range(TIMEOUT_CYCLES + 2):
        core.cycle()
    assert core.mode is EcuMode.PASSIVE_FALLBACK
    k = nxt + TIMEOUT_CYCLES + 2  # the counters of the lost frames went by
    modes = []
    for i in range(RECOVER_CYCLES + 4):
        front, rear = sensor_pair(codec, (k + i) & 0xF)
        core.on_frame(front)
        core.on_frame(rear)
        modes.append(core.cycle().mode)
    assert modes[-1] is EcuMode.ACTIVE
    assert core.rejected["wrong_sequence"] >= 1


def test_timeout_from_init_stays_init_but_flags_it(core: EcuCore, codec: Codec):
    for _ in range(TIMEOUT_CYCLES):
        res = core.cycle()
        assert res.command.force_front == res.command.force_rear == 0.0
    st = status(core, codec)
    assert st.mode is EcuMode.INIT and st.fault_flags == FaultFlag.SENSOR_TIMEOUT


def test_non_finite_law_output_gives_zero_force_and_divergence_flag(codec: Codec):
    core = EcuCore(codec, lambda est: np.array([np.nan, 1.0]), Estimator(dt=1e-3))
    res = good_cycle(core, codec, 0)
    assert res.command.force_front == res.command.force_rear == 0.0
    assert status(core, codec).fault_flags & FaultFlag.ESTIMATOR_DIVERGENCE


def test_report_fields(core: EcuCore, codec: Codec):
    activate(core, codec)
    core.on_frame(_bad_crc(codec, 5)[0])
    rep = core.report()
    assert rep["cycles"] == rep["updates"] == 5 and rep["mode"] == "ACTIVE"
    assert rep["rejected"] == {"wrong_crc": 1} and rep["accepted"] == {"sensor": 10}
    assert rep["estimator_consistency"]["updates"] == 5


def test_status_counter_and_rejected_count(core: EcuCore, codec: Codec):
    counters = [core.status_frame().counter for _ in range(18)]
    assert counters == [k & 0xF for k in range(18)]
    for _ in range(3):
        core.on_frame(_foreign_id(codec, 0)[0])
    assert core.status_frame().rejected == 3


def test_the_estimator_predicts_with_the_force_actually_commanded(codec: Codec):
    # a demand beyond the DBC range is clipped in the core, so the Kalman predict uses what the
    # plant will apply (the wire's saturation), not the unreachable demand
    core = EcuCore(Codec(codec.contract), lambda est: np.array([50_000.0, -50_000.0]), Estimator(dt=1e-3))
    seen = []
    real_predict = core.estimator.predict
    core.estimator.predict = lambda u: (seen.append(np.array(u)), real_predict(u))[1]
    res = good_cycle(core, codec, 0)
    assert res.mode is EcuMode.ACTIVE
    assert (res.command.force_front, res.command.force_rear) == (10_000.0, -10_000.0)
    np.testing.assert_array_equal(seen[-1], [10_000.0, -10_000.0])


def test_a_law_that_asks_for_cycle_inputs_gets_the_decoded_set_and_the_mode(codec: Codec):
    from hil_suspension.ecu.laws import CycleEstimate

    class Recording:
        wants_cycle_inputs = True

        def __init__(self):
            self.seen = []

        def __call__(self, est):
            self.seen.append(est)
            return np.zeros(2)

    law = Recording()
    core = EcuCore(Codec(codec.contract), law, Estimator(dt=1e-3))
    good_cycle(core, codec, 0, body=(0.5, -0.4), wheel=(3.0, -2.0))
    good_cycle(core, codec, 1, body=(0.25, 0.125), wheel=(1.0, 2.0))
    first, second = law.seen
    assert isinstance(second, CycleEstimate) and (first.cycle, second.cycle) == (0, 1)
    # the wire's quantisation (0.00125 and 0.01 m/s2 steps) represents these values exactly
    np.testing.assert_array_equal(second.body_accel, [0.25, 0.125])
    np.testing.assert_array_equal(second.wheel_accel, [1.0, 2.0])
    assert second.mode == EcuMode.ACTIVE
    core.cycle()  # no fresh set: the law is called in ACTIVE still (within the timeout), without readings
    assert law.seen[-1].body_accel is None and law.seen[-1].wheel_accel is None


# -- a diverged estimator ----------------------------------------------------------------------


def test_a_nan_in_the_filter_state_falls_back_flags_it_and_the_filter_comes_back(core: EcuCore, codec: Codec):
    nxt = activate(core, codec)
    core.estimator.kf.x[4, 0] = np.nan  # heave velocity: a broken filter, whatever the cause
    res = good_cycle(core, codec, nxt, body=(3.0, 3.0))
    # detected in that cycle: passive fallback, zero force, the flag, counted like the other faults
    assert res.mode is EcuMode.PASSIVE_FALLBACK
    assert (res.command.force_front, res.command.force_rear) == (0.0, 0.0)
    st = status(core, codec)
    assert st.mode is EcuMode.PASSIVE_FALLBACK and st.fault_flags == FaultFlag.ESTIMATOR_DIVERGENCE
    rep = core.report()
    assert rep["fallbacks"] == 1 and rep["mode"] == "PASSIVE_FALLBACK"
    assert rep["fallback_reasons"] == {"estimator_divergence": 1} and rep["detected"] == {"estimator_divergence": 1}
    # the filter restarted from its prior (finite again, full recursion), counted in its consistency
    assert core.estimator.finite() and not core.estimator.steady
    assert rep["estimator_consistency"]["resets"] == 1
    # the flag holds while the ECU is in that fallback, so the status frame shows the reason
    for i in range(1, RECOVER_CYCLES):
        res = good_cycle(core, codec, (nxt + i) & 0xF, body=(3.0, 3.0))
        assert res.mode is EcuMode.PASSIVE_FALLBACK and res.command.force_front == res.command.force_rear == 0.0
        assert status(core, codec).fault_flags == FaultFlag.ESTIMATOR_DIVERGENCE, i
    # recover_cycles good cycles after the divergence: active again, the law in charge, the flag gone
    res = good_cycle(core, codec, (nxt + RECOVER_CYCLES) & 0xF, body=(3.0, 3.0))
    assert res.mode is EcuMode.ACTIVE and res.command.force_front != 0.0
    st = status(core, codec)
    assert st.mode is EcuMode.ACTIVE and st.fault_flags == FaultFlag.NONE
    assert np.all(np.isfinite(core.estimator.x))
    assert core.report()["detected"] == {"estimator_divergence": 1} and core.fallbacks == 1


def test_a_filter_that_diverges_in_a_predict_only_cycle_is_caught_too(core: EcuCore, codec: Codec):
    activate(core, codec)
    core.estimator.kf.x[12, 0] = np.inf  # a road state, not measured directly
    res = core.cycle()  # no fresh set: predict only
    assert res.mode is EcuMode.PASSIVE_FALLBACK and core.faults == FaultFlag.ESTIMATOR_DIVERGENCE
    assert core.estimator.finite()


def test_a_nan_nis_counts_as_implausible_and_as_divergence(codec: Codec):
    core = EcuCore(Codec(codec.contract), make_law("skyhook", c_sky=2500.0), Estimator(dt=1e-3),
                   nis_limit=1e6, nis_cycles=1)
    nxt = activate(core, codec)
    update = core.estimator.update
    core.estimator.update = lambda accel, u: (update(accel, u), float("nan"))[1]  # the state stays finite
    res = good_cycle(core, codec, nxt)
    assert res.mode is EcuMode.PASSIVE_FALLBACK and res.command.force_front == res.command.force_rear == 0.0
    assert core.faults == FaultFlag.IMPLAUSIBLE | FaultFlag.ESTIMATOR_DIVERGENCE
    assert core.detected == {"implausible": 1, "estimator_divergence": 1}
    assert core.fallback_reasons == {"implausible": 1, "estimator_divergence": 1}


def test_a_nan_nis_adds_to_the_high_nis_run(codec: Codec):
    """``nis_cycles`` in a row above the limit: a NaN counts as above (not as below, as ``nan > x`` would)."""
    core = EcuCore(Codec(codec.contract), make_law("skyhook", c_sky=2500.0), Estimator(dt=1e-3),
                   nis_limit=1e-12, nis_cycles=3)
    nxt = activate(core, codec, n=1)  # from INIT: one good cycle (its NIS is above this limit already)
    values = iter([float("nan"), 1.0])
    core.estimator.update = lambda accel, u: next(values)
    good_cycle(core, codec, nxt)  # NaN: second high NIS in a row
    assert not core.faults & FaultFlag.IMPLAUSIBLE
    good_cycle(core, codec, nxt + 1)  # third in a row
    assert core.faults & FaultFlag.IMPLAUSIBLE


def test_an_overrun_raises_overrun_in_the_next_cycle_only_without_a_fallback(core: EcuCore, codec: Codec):
    k = activate(core, codec)
    assert core.mode is EcuMode.ACTIVE and not core.faults & FaultFlag.OVERRUN
    core.note_overrun(0)  # nothing late: nothing raised
    good_cycle(core, codec, k % 16)
    assert not core.faults & FaultFlag.OVERRUN
    core.note_overrun(2)
    res = good_cycle(core, codec, (k + 1) % 16)
    assert core.faults & FaultFlag.OVERRUN and res.mode is EcuMode.ACTIVE
    assert core.detected["overrun"] == 1
    good_cycle(core, codec, (k + 2) % 16)
    assert not core.faults & FaultFlag.OVERRUN and core.mode is EcuMode.ACTIVE
