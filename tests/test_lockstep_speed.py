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
from hil_suspension.plant.actuator import Actuator, clip_float
from hil_suspension.plant.core import PlantCore
from hil_suspension.plant.params import HalfCarParams
from hil_suspension.runtime.coop import _taker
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


def test_take_all_gives_what_recv_gives_until_none_filters_included():
    filters = [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}]
    tx = LocalVirtualBus(channel="t-local-all")
    one, many = (LocalVirtualBus(channel="t-local-all", can_filters=filters) for _ in range(2))
    everything = LocalVirtualBus(channel="t-local-all")
    try:
        assert many.take_all() == []
        for i, fid in enumerate([0x100, 0x200, 0x100, 0x100, 0x300]):
            tx.send(_msg(fid, bytes([i])))
        by_recv = []
        while (m := one.recv(0.0)) is not None:
            by_recv.append(m)
        got = many.take_all()
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in by_recv]
        assert [bytes(m.data) for m in got] == [b"\x00", b"\x02", b"\x03"]
        assert many.take_all() == [] and many.recv(0.0) is None  # taken, refused ones too
        assert [m.arbitration_id for m in everything.take_all()] == [0x100, 0x200, 0x100, 0x100, 0x300]
    finally:
        for bus in (tx, one, many, everything):
            bus.shutdown()


def test_cooperative_scheduler_takes_followers_queues_in_order():
    """run_lockstep with a take_all bus gives a follower the frames in the order recv would."""
    bus = LocalVirtualBus(channel="t-coop-take")
    tx = LocalVirtualBus(channel="t-coop-take")
    try:
        for i in range(5):
            tx.send(_msg(0x100 + i, b""))
        fast, slow = _taker(bus), _taker(type("Plain", (), {"recv": lambda self, t: bus.recv(t)})())
        first = fast()
        tx.send(_msg(0x1FF, b""))
        assert [m.arbitration_id for m in first] == [0x100 + i for i in range(5)]
        assert [m.arbitration_id for m in slow()] == [0x1FF] and slow() == [] and fast() == []
    finally:
        bus.shutdown()
        tx.shutdown()


def test_clip_float_is_np_clip_bit_for_bit():
    values = [-np.inf, -3000.0, -2999.9, -1.0, -0.0, 0.0, 1e-300, 2999.9, 3000.0, 5e3, np.inf, np.nan]
    for low, high in [(-3000.0, 3000.0), (0.0, 3000.0), (-0.0, 0.0), (0.0, 0.0), (-0.0, -0.0), (-np.inf, np.inf),
                      (-1.0, -1.0)]:
        for v in values:
            want = np.clip(np.array([v]), low, high)[0]
            got = clip_float(v, low, high)
            assert np.array_equal(np.array([got]), np.array([want]), equal_nan=True), (v, low, high)
            assert np.signbit(got) == np.signbit(want), (v, low, high)


def test_plant_advance_saturates_as_np_clip():
    params = HalfCarParams()
    zr = np.zeros((2, 6))
    fast = PlantCore(params, zr, 1e-3, Actuator(limit=1000.0))
    slow = PlantCore(params, zr, 1e-3, Actuator(limit=1000.0))
    slow._bounds = None  # the array path: Actuator.clip (np.clip)
    for u in ([5000.0, -0.0], (-2500.0, 10.0), np.array([999.0, -1000.0])):
        fast.advance(u)
        slow.advance(u)
    assert np.array_equal(fast.records, slow.records) and np.array_equal(fast.forces, slow.forces)
    assert np.array_equal(fast.x, slow.x) and np.array_equal(fast._u_prev, slow._u_prev)


def test_stage_timers_charge_each_stage_its_own_time_under_its_node():
    from hil_suspension.benchmarks.lockstep_stages import STAGES, _patched, _Timers
    from hil_suspension.plant.node import PlantNode

    ticks = iter(range(100))
    timers = _Timers(lambda: next(ticks))
    inner = timers.wrap(lambda: None, "inner", None)
    outer = timers.wrap(lambda: (inner(), inner()), "outer", "plant")
    outer()
    inner()
    # outer: clock 0..5, its two inner calls 1..2 and 3..4; then inner alone under the scheduler
    assert dict(timers.ns) == {"plant:outer": 3, "plant:inner": 2, "scheduler:inner": 1}
    assert dict(timers.calls) == {"plant:outer": 1, "plant:inner": 2, "scheduler:inner": 1}
    before = vars(PlantNode)["begin_step"]
    with _patched(_Timers(lambda: 0)):
        assert vars(PlantNode)["begin_step"] is not before
    assert vars(PlantNode)["begin_step"] is before and len(STAGES) > 20
