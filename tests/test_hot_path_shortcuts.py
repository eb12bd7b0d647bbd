"""Session 19's shortcuts on the ECU's 1 kHz path, each against the path it short-cuts.

* a law's float form keeps its gains between calls and reads them again after any attribute is set
  (a UDS gain write, :meth:`~hil_suspension.ecu.diag.data.EcuView.apply_staged`);
* :meth:`~hil_suspension.dbc.secoc.SecOcReceiver.accept` says True exactly where ``verify`` says OK
  with the reconstructed FV, moves the same state, and leaves every other frame to ``verify``;
* :func:`~hil_suspension.dbc.wire.data_frame` makes what ``can.Message`` makes, with a DLC and
  bit-rate switch of its own when given (the SecOC signer's).
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, CommandFrame, SensorFrame
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.dbc.secoc import SecOcProfile, SecOcReceiver, SecOcSender, SecOcStatus, generate_key_file
from hil_suspension.dbc.wire import data_frame
from hil_suspension.ecu.laws import CornerEstimate, make_law
from hil_suspension.ecu.steady import float_law

KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")


def call(law, b0, b1):
    return law(CornerEstimate(np.array([b0, b1]), np.array([0.3, -0.2]), np.array([0.1, 0.05]))).tolist()


@pytest.mark.parametrize("name,gains,change", [("skyhook", {}, {"c_sky": 3100.0}),
                                               ("hybrid", {}, {"alpha": 0.25, "c_grd": 4000}),
                                               ("groundhook_road", {}, {"semi_active": True}),
                                               ("skyhook", {"f_max": 800.0}, {"f_max": 50})])
def test_a_float_law_reads_its_gains_again_after_an_attribute_is_set(name, gains, change):
    law = make_law(name, **gains)
    forces = float_law(law)
    assert list(forces(0.4, -0.3, 0.3, -0.2, 0.1, 0.05)) == call(law, 0.4, -0.3)
    before = forces(0.4, -0.3, 0.3, -0.2, 0.1, 0.05)
    for attr, value in change.items():
        setattr(law, attr, value)  # as the diagnostics' gain write does
    after = forces(0.4, -0.3, 0.3, -0.2, 0.1, 0.05)
    assert list(after) == call(law, 0.4, -0.3) and after != before
    assert all(type(f) is float for f in after)


def test_a_subclass_with_gains_of_its_own_is_asked_every_call():
    base = type(make_law("skyhook"))

    class Scheduled(base):
        step = 0

        def gains(self):
            type(self).step += 1  # changes without an attribute of the law being set
            return (-100.0 * type(self).step, 0.0, 0.0)

    forces = float_law(Scheduled())
    assert [forces(1.0, 1.0, 0, 0, 0, 0)[0] for _ in range(3)] == [-100.0, -200.0, -300.0]


def _frames(n: int, seed: int = 0) -> tuple[SecOcSender, list[bytes]]:
    tx = SecOcSender(KEY, 0x0101, SecOcProfile())
    rng = np.random.default_rng(seed)
    return tx, [tx.protect(rng.integers(0, 256, 8, dtype=np.uint8).tobytes()) for _ in range(n)]


def test_accept_says_true_exactly_where_verify_says_ok_and_moves_the_same_state():
    _, pdus = _frames(700)
    rng = np.random.default_rng(1)
    stream = []
    for k, pdu in enumerate(pdus):
        if k % 300 == 299:
            continue  # a lost frame (a gap within the window)
        if k % 7 == 3:  # a replay, a flipped bit, a short frame
            stream += [stream[-1], bytes([pdu[0] ^ 1]) + pdu[1:], pdu[:-1]]
        stream.append(pdu)
    stream += _frames(3, 2)[1]  # a second sender on the key and DataID: FVs 1..3, long accepted
    stream.append(bytes(rng.integers(0, 256, 12, dtype=np.uint8)))
    fast = SecOcReceiver(KEY, 0x0101, SecOcProfile(), payload_length=8, verify_attempts=2)
    slow = SecOcReceiver(KEY, 0x0101, SecOcProfile(), payload_length=8, verify_attempts=2)
    oks = 0
    for pdu in stream:
        want = slow.verify(pdu)[0]
        got = SecOcStatus.OK if fast.accept(pdu) else fast.verify(pdu)[0]
        assert got is want and fast.latest == slow.latest and fast.status is slow.status
        oks += want is SecOcStatus.OK
    assert oks >= 600


def test_a_receiver_without_a_payload_length_takes_no_shortcut():
    tx, pdus = _frames(3)
    rx = SecOcReceiver(KEY, 0x0101, SecOcProfile())
    assert not rx.accept(pdus[0]) and rx.latest == 0 and rx.verify(pdus[0])[0] is SecOcStatus.OK


def test_the_guard_verifies_through_the_shortcut_as_before(tmp_path):
    codec = Codec()
    key = generate_key_file(tmp_path / "k.key")
    plant, ecu = SecOcGuard(codec.contract, "PLANT", key), SecOcGuard(codec.contract, "ECU", key)
    signed = [plant.sign(codec.encode(SensorFrame(Axle.FRONT, k & 0xF, 0.1 * k, -0.2, k))) for k in range(40)]
    assert [ecu.verify(m) for m in signed] == [None] * 40
    assert ecu.verify(signed[-1]) == "secoc_replayed" and dict(ecu.rejected) == {"secoc_replayed": 1}


def test_data_frame_with_the_signers_dlc_and_bit_rate_switch():
    data = bytearray(12)
    for dlc, brs in ((12, False), (12, True)):
        ref = can.Message(arbitration_id=0x200, is_extended_id=False, data=data, is_fd=True, bitrate_switch=brs)
        made = data_frame(0x200, data, True, dlc, brs)
        assert made.equals(ref, timestamp_delta=None) and made.bitrate_switch is brs and made.data is data


def test_the_command_encoder_without_round_on_the_counters_gives_cantools_bytes():
    fast, ref = Codec(), Codec(compiled=False)
    rng = np.random.default_rng(4)
    for n, e, u0, u1 in zip(rng.integers(0, 16, 500).tolist(), rng.integers(0, 16, 500).tolist(),
                            rng.uniform(-3000, 3000, 500).tolist(), rng.uniform(-3000, 3000, 500).tolist()):
        frame = CommandFrame(n, e, u0, u1)
        assert fast.encode(frame).data == ref.encode(frame).data
