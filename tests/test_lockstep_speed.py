"""What the lock-step loop's per-step savings must keep: the virtual bus's semantics, the plant's
step against an independent simulation, SecOC's and E2E's bytes, and the lock-step benchmark's
arithmetic (issue 16 part 4)."""

from __future__ import annotations

import threading

import can
import numpy as np
import pytest
from scipy.signal import dlsim

from hil_suspension.benchmarks.common import BenchArgumentError
from hil_suspension.benchmarks.lockstep import _loop_cpu_us, _loop_factor, _same, bench_lockstep
from hil_suspension.dbc.codec import data_frame
from hil_suspension.dbc.e2e import crc8h2f_with_id
from hil_suspension.dbc.secoc import SecOcProfile, SecOcReceiver, SecOcSender, SecOcStatus
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.core import PlantCore
from hil_suspension.plant.params import HalfCarParams
from hil_suspension.runtime.virtual import LocalVirtualBus


def _msg(fid: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=False)


def test_local_bus_copies_per_receiver_and_keeps_order_and_filters():
    a = LocalVirtualBus(channel="t-local-1")
    b = LocalVirtualBus(channel="t-local-1", can_filters=[{"can_id": 0x100, "can_mask": 0x7FF}])
    plain = can.Bus(interface="virtual", channel="t-local-1", ignore_config=True)
    try:
        sent = [_msg(0x200, b"\x01"), _msg(0x100, b"\x02"), _msg(0x200, b"\x03"), _msg(0x100, b"\x04")]
        for m in sent:
            a.send(m)
        got = [b.recv(0.0), b.recv(0.0), b.recv(0.0)]
        # the refused 0x200 frames are skipped, not an early None; None only once empty
        assert [bytes(m.data) for m in got[:2]] == [b"\x02", b"\x04"] and got[2] is None
        seen = [plain.recv(0.0) for _ in sent]
        assert [bytes(m.data) for m in seen] == [b"\x01", b"\x02", b"\x03", b"\x04"]
        got[0].data[0] = 0xFF  # each receiver has its own copy
        assert seen[1].data[0] == 0x02 and sent[1].data[0] == 0x02
        assert got[0].is_rx and got[0].channel == "t-local-1"
        plain.send(_msg(0x100, b"\x05"))  # a plain VirtualBus puts into the local queue as well
        assert bytes(b.recv(0.0).data) == b"\x05" and a.recv(0.0).arbitration_id == 0x100
    finally:
        for bus in (a, b, plain):
            bus.shutdown()


@pytest.mark.parametrize("filters", [
    [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}, {"can_id": 0x1A5, "can_mask": 0x7FF, "extended": False}],
    [{"can_id": 0x100, "can_mask": 0x7F0}, {"can_id": 0x1A5, "can_mask": 0x7FF, "extended": True}],
])
def test_local_bus_filters_take_what_python_can_s_filters_take(filters):
    """The one-lookup test of plain 11-bit filters and the generic one, against BusABC's own."""
    rng = np.random.default_rng(3)
    rx = LocalVirtualBus(channel="t-local-f", can_filters=filters)
    tx = LocalVirtualBus(channel="t-local-f")
    try:
        frames = [can.Message(arbitration_id=int(i), is_extended_id=bool(e), data=b"")
                  for i, e in zip(rng.choice([0x100, 0x1A5, 0x9A5, 0x1FF, 0x105], 400), rng.random(400) < 0.3)]
        for m in frames:
            tx.send(m)
        got = []
        while (m := rx.recv(0.0)) is not None:
            got.append((m.arbitration_id, m.is_extended_id))
        want = [(m.arbitration_id, m.is_extended_id) for m in frames if can.BusABC._matches_filters(rx, m)]
        assert got == want and 0 < len(want) < len(frames)
    finally:
        rx.shutdown()
        tx.shutdown()


def test_local_bus_wakes_a_thread_blocked_in_recv():
    a, b = LocalVirtualBus(channel="t-local-2"), LocalVirtualBus(channel="t-local-2")
    got: list[can.Message | None] = []
    waiting = threading.Event()

    def reader() -> None:
        waiting.set()
        got.append(b.recv(timeout=30.0))  # returns at the put, long before the time-out

    t = threading.Thread(target=reader)
    try:
        t.start()
        waiting.wait()
        a.send(_msg(0x123, b"\x09"))
        t.join(30.0)
        assert not t.is_alive() and got and bytes(got[0].data) == b"\x09"
    finally:
        a.shutdown()
        b.shutdown()


def test_plant_step_matches_an_independent_discrete_simulation():
    """PlantCore's one-product step against scipy's dlsim of the same ZOH system (records and the
    next state from separate matrices), with saturating commands."""
    dt, n = 1e-3, 400
    rng = np.random.default_rng(7)
    zr = np.cumsum(rng.standard_normal((2, n + 1)) * 1e-4, axis=1)
    core = PlantCore(HalfCarParams(), zr, dt, Actuator(1500.0, 0.0))
    cmd = rng.standard_normal((n, 2)) * 1000.0
    for u in cmd:
        core.advance(u)
    u = np.clip(cmd, -1500.0, 1500.0)
    w = np.diff(zr, axis=1).T / dt
    B = np.hstack([core._Gu, core._Gr])
    D = np.hstack([core._Du, core._Dr])
    _, y, x = dlsim((core._Phi, B, core._C, D, dt), np.hstack([u, w]))
    scale = np.abs(y).max(axis=0) + 1e-300
    assert np.max(np.abs(core.records.T - y) / scale) < 1e-12
    np.testing.assert_allclose(core.forces.T, u, rtol=0, atol=1e-9)  # lag-free: the clipped command
    assert core.k == n


def test_sender_trailer_is_protects_tail_and_verifies():
    key = bytes(range(16))
    one, two = SecOcSender(key, 0x0042), SecOcSender(key, 0x0042)
    rx = SecOcReceiver(key, 0x0042, payload_length=6)
    for i in range(300):  # through a wrap of the 8-bit truncated FV
        payload = bytes([i & 0xFF, 1, 2, 3, 4, 5])
        secured = one.protect(payload)
        assert secured == payload + two.trailer(bytearray(payload))
        assert len(secured) == 6 + SecOcProfile().trailer_bytes
        assert rx.verify(secured)[0] is SecOcStatus.OK
    assert rx.verify(secured)[0] is SecOcStatus.REPLAYED


def test_crc_with_end_is_the_crc_of_the_slice():
    data = bytes(range(12))
    for end in (2, 8, 12):
        assert crc8h2f_with_id(data, 0x3C, end) == crc8h2f_with_id(data[:end], 0x3C)


def test_data_frame_is_what_can_message_makes():
    data = bytearray(b"\x01\x02\x03")
    fast = data_frame(0x101, data, True)
    ref = can.Message(arbitration_id=0x101, is_extended_id=False, data=data, is_fd=True, bitrate_switch=True)
    assert fast.equals(ref, timestamp_delta=None) and fast.data is data and fast.dlc == 3


def test_loop_factor_from_send_times():
    plant = {"send_time_ns": np.arange(11, dtype=np.int64) * 250_000}  # 0.25 ms per 1 ms step
    factor, us = _loop_factor(plant, 1e-3)
    assert factor == pytest.approx(4.0) and us == pytest.approx(250.0)
    plant["process_cpu_ns"] = np.array([1_000_000, 3_200_000])  # 2.2 ms of CPU over 11 steps
    assert _loop_cpu_us(plant) == pytest.approx(200.0)
    plant["process_cpu_ns"] = np.zeros(2, dtype=np.int64)  # a run stopped before its last step
    assert np.isnan(_loop_cpu_us(plant))


def test_same_compares_the_runs_bit_for_bit(tmp_path):
    for name, force in (("a", 1.0), ("b", 1.0), ("c", 1.0 + 1e-16 * 4)):
        (tmp_path / name).mkdir()
        np.savez(tmp_path / name / "plant.npz", force=np.full(3, force), out_x=np.arange(3.0))
        np.savez(tmp_path / name / "ecu.npz", force=np.zeros(2), estimate=np.ones(2))
    assert _same(tmp_path / "a", tmp_path / "b")
    assert not _same(tmp_path / "a", tmp_path / "c")


def test_bench_arguments_are_checked_before_anything_runs():
    with pytest.raises(BenchArgumentError, match="--duration must be"):
        bench_lockstep(duration_s=0.1, names={"duration_s": "--duration"})
    with pytest.raises(BenchArgumentError, match="rounds"):
        bench_lockstep(rounds=0)
