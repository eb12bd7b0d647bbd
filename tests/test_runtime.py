"""Tests of the runtime shell: clocks, the periodic loop, timing records, bus opening, node life cycle.

No test sleeps: loops run on :class:`FakeClock`; the only blocking calls are ``recv(timeout=1.0)``
on a virtual bus and ``StopFlag.wait(timeout=1.0)``, which return as soon as their event arrives.
"""

from __future__ import annotations

import argparse
import ast
import os
import signal
import threading
from pathlib import Path

import can
import numpy as np
import pytest

import hil_suspension.runtime as runtime
import hil_suspension.runtime.bus as bus_mod
from hil_suspension.dbc.errors import HilError
from hil_suspension.runtime import (
    BusConfig,
    BusUnavailableError,
    FakeClock,
    MonotonicClock,
    Node,
    NodeStateError,
    PeriodicLoop,
    RuntimeConfigError,
    StopFlag,
    Tick,
    TimingRecorder,
    add_bus_arguments,
    format_summary,
    install_signal_handlers,
    open_bus,
    socketcan_available,
)
from hil_suspension.runtime.timing import HISTOGRAM_EDGES_NS

pytestmark = [pytest.mark.timeout(20), pytest.mark.usefixtures("no_leaked_threads")]

RUNTIME_DIR = Path(__file__).resolve().parent.parent / "runtime"
MS = 1_000_000




@pytest.fixture
def virtual_channel(request):
    """A virtual channel name of this test only, so tests never hear each other."""
    return f"test-runtime-{request.node.name}"


# -- layering ---------------------------------------------------------------------------------


def test_errors_are_hil_errors_with_builtin_bases():
    assert issubclass(BusUnavailableError, HilError) and issubclass(BusUnavailableError, OSError)
    assert issubclass(RuntimeConfigError, HilError) and issubclass(RuntimeConfigError, ValueError)
    assert issubclass(NodeStateError, HilError) and issubclass(NodeStateError, RuntimeError)


# -- clocks -----------------------------------------------------------------------------------


def test_fake_clock_advances_and_sleeps_by_jumping():
    clock = FakeClock(start_ns=100)
    assert isinstance(clock, runtime.Clock)
    clock.advance(50)
    assert clock.now_ns() == 150
    clock.sleep_until_ns(1_000)
    assert clock.now_ns() == 1_000
    clock.sleep_until_ns(10)  # past deadline: time does not go back
    assert clock.now_ns() == 1_000
    assert clock.sleeps == 2
    with pytest.raises(RuntimeConfigError, match="cannot go back"):
        clock.advance(-1)


def test_fake_clock_injected_lateness():
    asked = []

    def lateness(deadline_ns):
        asked.append(deadline_ns)
        return 7

    clock = FakeClock(lateness=lateness)
    clock.sleep_until_ns(1_000)
    assert clock.now_ns() == 1_007
    assert asked == [1_000]
    with pytest.raises(RuntimeConfigError):
        FakeClock(lateness=lambda d: -1).sleep_until_ns(5)


def test_monotonic_clock_past_deadline_returns_at_once():
    for clock in (MonotonicClock(), MonotonicClock(spin_ns=runtime.DEFAULT_SPIN_NS)):
        assert isinstance(clock, runtime.Clock)
        t = clock.now_ns()
        clock.sleep_until_ns(t - 1)  # already passed: no sleep
        assert clock.now_ns() >= t
    with pytest.raises(RuntimeConfigError):
        MonotonicClock(spin_ns=-1)


# -- periodic loop ----------------------------------------------------------------------------


def reference_cyclictest(period, t0, wakes_late, work):
    """A literal transcription of cyclictest's bookkeeping, to compare the loop against.

    ``wakes_late[k]`` is the scheduler latency of the k-th actual sleep (a deadline already
    passed is not slept for), ``work[k]`` the work after the k-th tick.
    Returns the list of (deadline, wake, skipped) and the missed count.
    """
    late_iter = iter(wakes_late)
    now, nxt, out, missed = t0 - period, t0, [], 0
    for w in work:
        if now < nxt:
            now = nxt + next(late_iter)  # clock_nanosleep(TIMER_ABSTIME, next) returns late
        deadline, wake = nxt, now
        nxt += period
        skipped = 0
        while now > nxt:  # cyclictest: while (tsgreater(&now, &next)) next += interval
            nxt += period
            skipped += 1
        missed += skipped
        out.append((deadline, wake, skipped))
        now += w
    return out, missed


def run_loop(period, lateness_seq, work_seq, mark_done=True):
    late_iter = iter(lateness_seq)
    clock = FakeClock(lateness=lambda deadline: next(late_iter))
    loop = PeriodicLoop(period, clock)
    ticks = []
    for work in work_seq:
        ticks.append(loop.wait())
        clock.advance(work)
        if mark_done:
            loop.mark_done()
    return loop, ticks


def test_deadlines_are_absolute_and_do_not_drift_under_jitter():
    rng = np.random.default_rng(20240601)
    period, n = 1 * MS, 5_000
    jitter = rng.integers(0, period // 3, size=n)  # wake-up latency, < 1/3 period
    work = rng.integers(0, period // 2, size=n)  # work time, < 1/2 period: never overruns
    loop, ticks = run_loop(period, jitter.tolist(), work.tolist())
    t0 = ticks[0].deadline_ns
    assert t0 == period  # first deadline one period after start (cyclictest)
    assert [t.index for t in ticks] == list(range(n))
    assert all(t.deadline_ns == t0 + t.index * period for t in ticks)
    assert all(t.skipped == 0 for t in ticks)
    # the last deadline is exactly n-1 periods after the first: no accumulated jitter
    assert ticks[-1].deadline_ns - t0 == (n - 1) * period
    assert loop.missed == 0 and loop.overruns == 0 and loop.cycles == n


def test_lateness_is_wake_minus_deadline_and_recorded():
    rng = np.random.default_rng(7)
    period, n = 2 * MS, 1_000
    jitter = rng.integers(0, 300_000, size=n).tolist()
    rec = TimingRecorder("lateness", capacity=n)
    late_iter = iter(jitter)
    clock = FakeClock(lateness=lambda d: next(late_iter))
    loop = PeriodicLoop(period, clock, lateness_recorder=rec)
    ticks = []
    for _ in range(n):
        ticks.append(loop.wait())
        clock.advance(100_000)
    assert [t.lateness_ns for t in ticks] == jitter
    assert all(t.lateness_ns == t.wake_ns - t.deadline_ns for t in ticks)
    np.testing.assert_array_equal(rec.samples(), np.array(jitter, dtype=np.int64))
    assert rec.summary()["max_us"] == pytest.approx(max(jitter) / 1e3)


def test_missed_periods_are_skipped_and_counted_like_cyclictest():
    period = 1 * MS
    # tick 3 wakes 3.5 periods late: deadlines 4, 5, 6 (in periods after tick 3's) have passed
    lateness = [0, 0, 0, int(3.5 * period), 0, 0]
    loop, ticks = run_loop(period, lateness, [0] * 6)
    late = ticks[3]
    assert late.lateness_ns == int(3.5 * period)  # measured against the deadline slept for
    assert late.skipped == 3
    assert ticks[4].index == late.index + 1 + 3
    assert ticks[4].deadline_ns == ticks[0].deadline_ns + ticks[4].index * period
    assert ticks[4].lateness_ns == 0
    assert loop.missed == 3
    assert loop.overruns == 0  # a late wake-up is latency, not an overrun
    assert [t.index for t in ticks] == [0, 1, 2, 3, 7, 8]


def test_exactly_one_period_late_skips_nothing():
    period = 1 * MS
    loop, ticks = run_loop(period, [period, 0, 0], [0, 0, 0])
    assert ticks[0].skipped == 0 and ticks[0].lateness_ns == period
    assert ticks[1].index == 1 and ticks[1].lateness_ns == 0  # due at once, served at once
    assert loop.missed == 0


def test_loop_matches_reference_cyclictest_on_random_overload():
    rng = np.random.default_rng(12345)
    period, n = 1 * MS, 3_000
    # mostly small latency, sometimes several periods; work sometimes runs long
    lateness = np.where(rng.random(n) < 0.05, rng.integers(0, 5 * period, n), rng.integers(0, period // 5, n))
    work = np.where(rng.random(n) < 0.05, rng.integers(0, 4 * period, n), rng.integers(0, period // 2, n))
    expected, expected_missed = reference_cyclictest(period, period, lateness.tolist(), work.tolist())
    loop, ticks = run_loop(period, lateness.tolist(), work.tolist())
    assert [(t.deadline_ns, t.wake_ns, t.skipped) for t in ticks] == expected
    assert loop.missed == expected_missed > 0
    assert all(t.deadline_ns == period + t.index * period for t in ticks)
    assert all(b.index - a.index == 1 + a.skipped for a, b in zip(ticks, ticks[1:]))


def test_overrun_counted_by_mark_done():
    period = 1 * MS
    clock = FakeClock()
    loop = PeriodicLoop(period, clock)
    loop.wait()
    clock.advance(period // 2)
    assert loop.mark_done() is False  # finished before the next deadline
    loop.wait()
    clock.advance(period)  # finished exactly at the next deadline: not an overrun
    assert loop.mark_done() is False
    loop.wait()
    clock.advance(period + 1)
    assert loop.mark_done() is True
    assert loop.mark_done() is False  # once per cycle
    assert loop.overruns == 1
    tick = loop.wait()  # the overrun made this tick late by 1 ns, nothing skipped
    assert tick.lateness_ns == 1 and tick.skipped == 0


def test_overrun_derived_from_next_wait_without_mark_done():
    period = 1 * MS
    loop, ticks = run_loop(period, [0] * 5, [0, int(2.5 * period), 0, 0, 0], mark_done=False)
    assert loop.overruns == 1
    assert ticks[2].lateness_ns == int(1.5 * period)  # work ended 1.5 periods after deadline 2
    assert ticks[2].skipped == 1 and loop.missed == 1
    # mark_done and derivation agree
    loop2, ticks2 = run_loop(period, [0] * 5, [0, int(2.5 * period), 0, 0, 0], mark_done=True)
    assert (loop2.overruns, loop2.missed) == (loop.overruns, loop.missed)
    assert ticks2 == ticks


def test_mark_done_before_first_tick_is_harmless():
    loop = PeriodicLoop(MS, FakeClock())
    assert loop.mark_done() is False
    assert loop.next_deadline_ns is None and not loop.started


def test_explicit_first_deadline_and_bad_period():
    clock = FakeClock(start_ns=10)
    loop = PeriodicLoop(MS, clock)
    loop.start(first_deadline_ns=10)
    assert loop.wait() == Tick(index=0, deadline_ns=10, wake_ns=10, lateness_ns=0, skipped=0)
    assert clock.sleeps == 0  # the deadline was due: no sleep at all
    assert loop.next_deadline_ns == 10 + MS
    for bad in (0, -5):
        with pytest.raises(RuntimeConfigError, match="period_ns"):
            PeriodicLoop(bad, clock)


# -- timing records -----------------------------------------------------------------------


def test_timing_percentiles_match_numpy():
    rng = np.random.default_rng(99)
    data = rng.lognormal(mean=11.0, sigma=0.8, size=20_000).astype(np.int64)  # ~60 us median
    rec = TimingRecorder("work", capacity=len(data))
    for x in data.tolist():
        rec.record(x)
    s = rec.summary()
    p50, p99, p999 = np.percentile(data, [50, 99, 99.9])
    assert s["name"] == "work" and s["count"] == len(data) and s["dropped"] == 0
    assert s["p50_us"] == pytest.approx(p50 / 1e3)
    assert s["p99_us"] == pytest.approx(p99 / 1e3)
    assert s["p99_9_us"] == pytest.approx(p999 / 1e3)
    assert s["max_us"] == pytest.approx(data.max() / 1e3)
    assert s["min_us"] == pytest.approx(data.min() / 1e3)
    assert s["mean_us"] == pytest.approx(data.mean() / 1e3)
    assert sum(s["hist_counts"]) == len(data)
    assert len(s["hist_counts"]) == len(s["hist_edges_us"]) + 1
    assert np.all(np.diff(s["hist_edges_us"]) > 0)


def test_timing_capacity_keeps_first_samples_and_counts_dropped():
    rec = TimingRecorder("x", capacity=3)
    for ns in (10, 20, 30, 40, 50):
        rec.record(ns)
    assert rec.count == len(rec) == 3 and rec.dropped == 2
    np.testing.assert_array_equal(rec.samples(), [10, 20, 30])
    s = rec.summary()
    assert s["count"] == 3 and s["dropped"] == 2 and s["max_us"] == pytest.approx(0.03)
    assert "(dropped 2)" in format_summary(s)
    rec.clear()
    assert rec.count == 0 and rec.dropped == 0
    with pytest.raises(RuntimeConfigError, match="capacity"):
        TimingRecorder("x", capacity=0)


def test_timing_record_does_not_allocate_per_sample():
    rec = TimingRecorder("x", capacity=8)
    buf = rec._buf
    for i in range(20):
        rec.record(i)
    assert rec._buf is buf and buf.dtype == np.int64 and buf.shape == (8,)


def test_histogram_bins_are_fixed_log_spaced():
    edges = HISTOGRAM_EDGES_NS
    assert edges[0] == 1_000 and edges[-1] == 1_000_000_000 and len(edges) == 25
    ratios = edges[1:] / edges[:-1]
    np.testing.assert_allclose(ratios, 10 ** 0.25, rtol=1e-3)
    rec = TimingRecorder("h", capacity=10)
    for ns in (-5, 0, 999, 1_000, 2_000_000_000):
        rec.record(ns)
    counts = rec.summary()["hist_counts"]
    assert counts[0] == 3  # below 1 us (negative, zero, 999 ns)
    assert counts[1] == 1  # [1 us, 1.78 us)
    assert counts[-1] == 1  # 1 s and more


def test_empty_summary_and_one_line_format():
    s = TimingRecorder("empty", capacity=4).summary()
    assert s["count"] == 0 and s["p50_us"] is None and sum(s["hist_counts"]) == 0
    line = format_summary(s)
    assert "\n" not in line and line.startswith("empty: n=0")
    rec = TimingRecorder("lat", capacity=4)
    rec.record(1_500)
    line = format_summary(rec.summary())
    assert "\n" not in line and "p50=1.5" in line and line.endswith(" us")


# -- bus configuration ------------------------------------------------------------------------


def make_parser(**kwargs):
    return add_bus_arguments(argparse.ArgumentParser(), **kwargs)


def test_bus_config_defaults_are_not_explicit():
    cfg = BusConfig.from_args(make_parser().parse_args([]))
    assert cfg == BusConfig("socketcan", "vcan0", None)
    assert cfg.explicit is False


@pytest.mark.parametrize(
    "argv, expected",
    [
        (["-i", "virtual"], BusConfig("virtual", "vcan0", None)),
        (["--channel", "vcan1"], BusConfig("socketcan", "vcan1", None)),
        (["-b", "500000"], BusConfig("socketcan", "vcan0", 500_000)),
        (["-i", "socketcan"], BusConfig("socketcan", "vcan0", None)),  # same as default, still explicit
        (["-i", "virtual", "-c", "hil", "--bitrate", "250000"], BusConfig("virtual", "hil", 250_000)),
    ],
)
def test_bus_config_explicit_when_any_option_given(argv, expected):
    cfg = BusConfig.from_args(make_parser().parse_args(argv))
    assert cfg == expected
    assert cfg.explicit is True


def test_bus_config_custom_defaults_and_subcommands():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="cmd")
    add_bus_arguments(sub.add_parser("run"), default_interface="virtual", default_channel="hil")
    cfg = BusConfig.from_args(parser.parse_args(["run"]))
    assert cfg == BusConfig("virtual", "hil") and not cfg.explicit


def test_bus_config_rejects_bad_bitrate():
    with pytest.raises(SystemExit):
        make_parser().parse_args(["-b", "fast"])
    with pytest.raises(SystemExit):
        make_parser().parse_args(["-b", "0"])
    with pytest.raises(RuntimeConfigError, match="bitrate"):
        BusConfig("virtual", "x", -1)


def test_bus_config_is_frozen():
    cfg = BusConfig("virtual", "x")
    with pytest.raises(AttributeError):
        cfg.channel = "y"


# -- opening buses ------------------------------------------------------------------------------


def test_socketcan_missing_channel_raises_one_clear_line():
    channel = "vcan_nx_9"
    ok, probe = socketcan_available(channel)
    assert not ok
    with pytest.raises(BusUnavailableError) as info:
        open_bus(BusConfig("socketcan", channel))
    message = str(info.value)
    assert "\n" not in message and message == probe
    assert isinstance(info.value, OSError) and isinstance(info.value, HilError)
    if bus_mod._af_can_problem() is not None:  # this machine: kernel without CAN
        assert "no SocketCAN (AF_CAN" in message and "--interface virtual" in message
    else:
        assert f"'{channel}' does not exist" in message and "type vcan" in message


@pytest.fixture
def fake_socketcan_kernel(monkeypatch, tmp_path):
    """Pretend AF_CAN works and /sys/class/net is ``tmp_path``."""
    monkeypatch.setattr(bus_mod, "_af_can_problem", lambda: None)
    monkeypatch.setattr(bus_mod, "_SYS_NET", tmp_path)

    def add_device(name, dev_type, flags):
        dev = tmp_path / name
        dev.mkdir()
        (dev / "type").write_text(f"{dev_type}\n")
        (dev / "flags").write_text(f"{flags:#x}\n")

    return add_device


def test_socketcan_probe_messages_with_af_can(fake_socketcan_kernel):
    fake_socketcan_kernel("vcan0", 280, 0xC1)
    fake_socketcan_kernel("vcan1", 280, 0x80)
    fake_socketcan_kernel("eth0", 1, 0x1003)
    assert socketcan_available("vcan0") == (True, "socketcan channel 'vcan0' is up")
    ok, msg = socketcan_available("vcan7")
    assert not ok and msg == (
        "socketcan channel 'vcan7' does not exist; create it with: sudo hil vcan up vcan7"
    )
    ok, msg = socketcan_available("vcan1")
    assert not ok and "is down" in msg and "sudo ip link set up vcan1" in msg
    ok, msg = socketcan_available("eth0")
    assert not ok and "not a CAN device" in msg
    for bad in ("", "../etc", "a" * 16, "vcan 0"):
        ok, msg = socketcan_available(bad)
        assert not ok and "not a valid" in msg
    with pytest.raises(BusUnavailableError, match="does not exist"):
        open_bus(BusConfig("socketcan", "vcan7"))


def test_python_can_errors_become_bus_unavailable(monkeypatch):
    def broken_bus(**kwargs):
        raise can.CanInitializationError("driver said no\nsecond line")

    monkeypatch.setattr(can, "Bus", broken_bus)
    with pytest.raises(BusUnavailableError) as info:  # any interface python-can opens (virtual is ours)
        open_bus(BusConfig("slcan", "x"))
    assert str(info.value) == "cannot open CAN bus slcan:x: driver said no second line"
    assert isinstance(info.value.__cause__, can.CanInitializationError)


def test_unknown_interface_names_the_choices():
    with pytest.raises(BusUnavailableError, match=r"unknown CAN interface 'nope'; choose from \[.*'virtual'"):
        open_bus(BusConfig("nope", "x"))


def test_open_bus_ignores_python_can_config(monkeypatch, virtual_channel):
    calls = []
    real_bus = can.Bus

    def spy(**kwargs):  # stands in for an adapter's interface: a virtual bus on the channel asked for
        calls.append(kwargs)
        return real_bus(interface="virtual", channel=kwargs["channel"], ignore_config=True)

    monkeypatch.setenv("CAN_INTERFACE", "bogus")
    monkeypatch.setenv("CAN_CHANNEL", "bogus")
    monkeypatch.setattr(can, "Bus", spy)
    with open_bus(BusConfig("slcan", virtual_channel, 500_000)) as bus:
        assert isinstance(bus, can.BusABC)
    assert calls[0]["ignore_config"] is True
    assert calls[0]["interface"] == "slcan" and calls[0]["channel"] == virtual_channel
    assert calls[0]["bitrate"] == 500_000
    # virtual is runtime.virtual's class itself, which reads no configuration at all
    with open_bus(BusConfig("virtual", virtual_channel, 500_000)) as bus:
        assert type(bus).__name__ == "LocalVirtualBus" and bus.channel_id == virtual_channel
    assert len(calls) == 1


def test_two_virtual_buses_exchange_a_frame(virtual_channel):
    cfg = BusConfig("virtual", virtual_channel)
    with open_bus(cfg) as tx, open_bus(cfg) as rx:
        sent = can.Message(arbitration_id=0x123, data=bytes([1, 2, 3]), is_extended_id=False)
        tx.send(sent)
        got = rx.recv(timeout=1.0)
        assert got is not None
        assert got.arbitration_id == 0x123 and bytes(got.data) == b"\x01\x02\x03"
        assert tx.recv(timeout=0) is None  # receive_own_messages=False


def test_virtual_bus_applies_python_can_filters(virtual_channel):
    cfg = BusConfig("virtual", virtual_channel)
    filters = [{"can_id": 0x200, "can_mask": 0x7FF, "extended": False}]
    with open_bus(cfg) as tx, open_bus(cfg, filters=filters) as rx:
        for can_id in (0x100, 0x200, 0x201):
            tx.send(can.Message(arbitration_id=can_id, data=b"\x00", is_extended_id=False))
        got = rx.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x200
        assert rx.recv(timeout=0) is None  # 0x100 and 0x201 were filtered out


def test_receive_own_messages(virtual_channel):
    with open_bus(BusConfig("virtual", virtual_channel), receive_own_messages=True) as bus:
        bus.send(can.Message(arbitration_id=0x7, data=b"", is_extended_id=False))
        got = bus.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x7


# -- stop flag and signals ----------------------------------------------------------------------


def test_stop_flag_wakes_a_waiting_thread():
    stop = StopFlag()
    assert not stop and stop.wait(timeout=0) is False and stop.reason is None
    woke = []
    t = threading.Thread(target=lambda: woke.append(stop.wait(timeout=5.0)))
    t.start()
    stop.set("test")
    t.join(timeout=5.0)
    assert woke == [True] and stop.is_set() and stop.reason == "test"
    stop.set("again")
    assert stop.reason == "test"  # first reason kept


def test_sigterm_sets_flag_and_handlers_are_restored():
    before_term = signal.getsignal(signal.SIGTERM)
    before_int = signal.getsignal(signal.SIGINT)
    stop = StopFlag()
    with install_signal_handlers(stop) as flag:
        assert flag is stop
        assert signal.getsignal(signal.SIGTERM) is not before_term
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(timeout=1.0)
        assert stop.reason == "SIGTERM"
    assert signal.getsignal(signal.SIGTERM) is before_term
    assert signal.getsignal(signal.SIGINT) is before_int


def test_second_sigint_raises_keyboard_interrupt_and_restores_on_error():
    before = signal.getsignal(signal.SIGINT)
    stop = StopFlag()
    with pytest.raises(KeyboardInterrupt):
        with install_signal_handlers(stop):
            os.kill(os.getpid(), signal.SIGINT)
            assert stop.wait(timeout=1.0) and stop.reason == "SIGINT"
            os.kill(os.getpid(), signal.SIGINT)
            stop.wait(timeout=1.0)  # the handler raises before this returns
    assert signal.getsignal(signal.SIGINT) is before


def test_signal_handlers_are_a_no_op_off_the_main_thread():
    before = signal.getsignal(signal.SIGTERM)
    result = []

    def worker():
        with install_signal_handlers(StopFlag()) as flag:
            result.append((flag, signal.getsignal(signal.SIGTERM)))

    t = threading.Thread(target=worker)
    t.start()
    t.join(timeout=5.0)
    assert isinstance(result[0][0], StopFlag) and result[0][1] is before


# -- node life cycle ------------------------------------------------------------------------


class RecordingNode(Node):
    name = "recording"

    def __init__(self, fail_start=False):
        super().__init__()
        self.calls = []
        self.fail_start = fail_start

    def _start(self):
        self.calls.append("start")
        if self.fail_start:
            raise OSError("no bus")

    def _shutdown(self):
        self.calls.append("shutdown")


def test_node_shutdown_is_idempotent():
    with RecordingNode() as node:
        assert node.running
    assert node.stopped and node.calls == ["start", "shutdown"]
    node.shutdown()
    node.shutdown()
    assert node.calls == ["start", "shutdown"]


def test_node_constructor_starts_nothing_and_unstarted_shutdown_is_quiet():
    threads = threading.active_count()
    node = RecordingNode()
    assert threading.active_count() == threads and node.calls == [] and not node.running
    node.shutdown()
    assert node.calls == [] and node.stopped


def test_node_cannot_start_twice_or_restart():
    node = RecordingNode()
    node.start()
    with pytest.raises(NodeStateError, match="already running"):
        node.start()
    node.shutdown()
    with pytest.raises(NodeStateError, match="cannot be restarted"):
        node.start()


def test_node_failed_start_is_undone_and_raised():
    node = RecordingNode(fail_start=True)
    with pytest.raises(OSError, match="no bus"):
        with node:
            pass  # pragma: no cover
    assert node.calls == ["start", "shutdown"] and node.stopped


def test_node_background_error_is_reraised_on_exit():
    node = RecordingNode()
    with pytest.raises(ZeroDivisionError):
        with node:
            node.report_error(ZeroDivisionError("in a thread"))
            node.report_error(ValueError("later one is ignored"))
    assert node.calls == ["start", "shutdown"]


@pytest.mark.parametrize("start_ns", [0, 1, 499_999, 500_000, 500_001, 7_250_123])
def test_loops_started_in_phase_keep_their_phase_whenever_each_starts(start_ns):
    """The plant's loop on the period grid, the ECU's half a period later: the first deadline is at
    least a period ahead and on its phase, whatever the start time."""
    from hil_suspension.runtime.clock import FakeClock
    from hil_suspension.runtime.loop import PeriodicLoop

    period = 1_000_000
    for phase in (0, period // 2, period + 3):
        clock = FakeClock()
        clock.advance(start_ns)
        loop = PeriodicLoop(period, clock)
        loop.start_in_phase(phase)
        first = loop.next_deadline_ns
        assert first % period == phase % period
        assert start_ns + period <= first < start_ns + 2 * period
        assert loop.wait().deadline_ns == first and loop.wait().deadline_ns == first + period
