"""The lock-step step's glue taken the short way: the fault schedule's steps without a fault (``plain``,
the codec's per-axle encoders, no end-of-step marker needed) and the virtual bus's per-receiver copies.

Each short way is checked against the long way it replaces, frame by frame and field by field.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, Contract, SensorFrame
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.plant.faults import FaultSchedule, lockstep_marker, parse_fault
from hil_suspension.runtime.virtual import LocalVirtualBus, copy_frame

pytestmark = pytest.mark.timeout(60)

DT = 1e-3
PLAIN = Codec(Contract.load_plain())
SECURED = Codec()


def readings(n: int, seed: int = 11) -> np.ndarray:
    return np.random.default_rng(seed).normal(0, [0.5, 0.5, 5.0, 5.0], (n, 4))


def fields(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.dlc, bytes(m.data), m.is_fd,
            m.bitrate_switch, m.error_state_indicator)


@pytest.mark.parametrize("codec", [PLAIN, SECURED], ids=["plain", "secured"])
def test_a_step_without_a_fault_is_plain_and_sends_what_the_codec_encodes(codec):
    encoders = (codec.sensor_encoder(Axle.FRONT), codec.sensor_encoder(Axle.REAR))
    sched = FaultSchedule([parse_fault("crc@0.01+0.005")], DT, codec.encode, sensor_encoders=encoders)
    acc = readings(20)
    for k in range(20):
        sent = sched.step(k, acc[k])
        assert sched.plain == (not 10 <= k < 15), k
        if sched.plain:
            a = acc[k]
            want = [codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(a[0]), float(a[2]), k)),
                    codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(a[1]), float(a[3]), k))]
            assert [fields(m) for m in sent] == [fields(m) for m in want], k


def test_a_plain_step_needs_no_end_of_step_marker_on_either_contract(secoc_key):
    """What the plant node relies on to skip lockstep_marker: a plain step's SENS_REAR ends the step
    (the plain contract: it is there; the secured one: it is there and signable)."""
    acc = readings(8)
    for codec in (PLAIN, SECURED):
        rear_id = codec.contract.frame_id("SENS_REAR")
        sched = FaultSchedule([], DT, codec.encode,
                              sensor_encoders=(codec.sensor_encoder(Axle.FRONT), codec.sensor_encoder(Axle.REAR)))
        guard = SecOcGuard(codec.contract, "PLANT", secoc_key) if codec is SECURED else None
        marker = can.Message(arbitration_id=0x7FF, is_extended_id=False)  # would show if it were added
        for k in range(8):
            sent = sched.step(k, acc[k])
            assert sched.plain
            if guard is None:
                assert lockstep_marker(sent, rear_id) is sent
            else:
                assert lockstep_marker(sent, rear_id, marker, guard.carries) is sent


def test_a_repeat_after_plain_steps_sends_the_last_plain_frame_again():
    acc = readings(12)
    sched = FaultSchedule([parse_fault("repeat@0.006+0.003:axle=rear")], DT, PLAIN.encode)
    sent = [sched.step(k, acc[k]) for k in range(12)]
    assert sched.plain  # step 11: the fault is over, the short way again
    for k in (6, 7, 8):
        assert fields(sent[k][1]) == fields(sent[5][1])  # step 5's rear frame again
        assert fields(sent[k][0]) != fields(sent[5][0])  # the front one fresh
    assert fields(sent[9][1]) != fields(sent[5][1])


def test_each_receiver_gets_its_own_copy_with_the_fields_copy_frame_gives():
    channel = "glue-copies"
    sender, a, b = (LocalVirtualBus(channel=channel) for _ in range(3))
    plain_bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        msg = can.Message(arbitration_id=0x123, data=bytes(range(12)), is_extended_id=False, is_fd=True,
                          bitrate_switch=True, dlc=12, timestamp=5.0)
        sender.send(msg)
        got = [a.recv(0.0), b.recv(0.0), plain_bus.recv(0.0)]
        assert sender.recv(0.0) is None  # not its own
        for m in got:
            want = copy_frame(msg, m.timestamp, channel, True)
            assert fields(m) == fields(want) and (m.channel, m.is_rx) == (channel, True)
            assert m.data is not msg.data and m.timestamp != 5.0  # own bytes, the send time as stamp
        got[0].data[0] = 0xFF  # one receiver's copy changes no other's
        assert got[1].data[0] == 0 and msg.data[0] == 0
    finally:
        for bus in (sender, a, b, plain_bus):
            bus.shutdown()
