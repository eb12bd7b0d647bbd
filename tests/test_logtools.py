"""Tests of ``hil log``, ``decode``, ``plot`` and ``replay`` (host only, python-can ``virtual``).

No test sleeps: recordings stop by frame count, replays run on :class:`FakeClock` or with
``--fast``; the child processes of the kill tests are waited for, never timed.
Values are checked against :meth:`dbc.Codec.decode` of the frames sent, E2E statuses against
the AUTOSAR Profile 2 outcomes written out by hand, kernel drop counts against a real socket.
"""

from __future__ import annotations

import csv
import io
import os
import signal
import socket
import subprocess
import sys
import threading
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

import hil_suspension.canlog.record as log_mod
from hil_suspension.dbc import Axle, Codec, CommandFrame, Contract, EcuMode, FaultFlag, SensorFrame, StatusFrame, TruthFrame
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.runtime import FakeClock, StopFlag
from hil_suspension.cli import main as hil
from hil_suspension.canlog.record import Drops, Recorder, interface_drops, socket_drops
from hil_suspension.canlog.logio import load_database, read_log
from hil_suspension.canlog.plot import log_series, run_series
from hil_suspension.canlog.replay import play, schedule

pytestmark = [pytest.mark.timeout(60), pytest.mark.usefixtures("no_leaked_threads")]

ROOT = Path(__file__).resolve().parents[1]
MS = 1_000_000




@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec()


class Wire:
    """One packaged contract for the hand-written-log tests: its codec, and the ``--dbc`` arguments
    that make ``hil decode`` use it (none for the secured default)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.plain = name == "plain"
        self.codec = Codec(Contract.load_plain() if self.plain else Contract.load())
        self.dbc_path = str(packaged_dbc(PLAIN_DBC)) if self.plain else None
        self.dbc_args = ["--dbc", self.dbc_path] if self.plain else []


@pytest.fixture(scope="module", params=["plain", "secured"])
def wire(request) -> Wire:
    """The plain (classical CAN) and the secured (CAN FD + SecOC trailer) contract, each in turn."""
    return Wire(request.param)


def candump(msg: can.Message) -> str:
    """``ID#DATA`` (classical) or ``ID##<flags>DATA`` (CAN FD: flags BRS=1, ESI=2) as candump -L writes it."""
    data = bytes(msg.data).hex().upper()
    if msg.is_fd:
        flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
        return f"{msg.arbitration_id:03X}##{flags:X}{data}"
    return f"{msg.arbitration_id:03X}#{data}"


@pytest.fixture
def channel() -> str:
    return f"logtools-{uuid.uuid4().hex[:8]}"


def traffic(codec: Codec, steps: int, seed: int = 1) -> list[can.Message]:
    """A plausible bus: sensors and commands every step, status and truth every 5th, seeded values."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(steps):
        c = k & 0xF
        out.append(codec.encode(SensorFrame(Axle.FRONT, c, *rng.normal(0, 2, 2))))
        out.append(codec.encode(SensorFrame(Axle.REAR, c, *rng.normal(0, 2, 2))))
        out.append(codec.encode(CommandFrame(c, c, *rng.normal(0, 800, 2))))
        if k % 5 == 0:
            out.append(codec.encode(StatusFrame((k // 5) & 0xF, EcuMode.ACTIVE, FaultFlag(0), k, 0)))
            out.append(codec.encode(TruthFrame(Axle.FRONT, *rng.normal(0, 0.1, 4))))
    return out


def expected_signals(codec: Codec, msg: can.Message) -> dict[str, float]:
    """The signal values of ``msg`` as the typed codec decodes them (the reference)."""
    f = codec.decode(msg).frame
    if isinstance(f, SensorFrame):
        a, name = ("F", "SENS_FRONT") if f.axle is Axle.FRONT else ("R", "SENS_REAR")
        return {f"{name}_CNT": f.counter, f"BODY_ACC_{a}": f.body_accel, f"WHEEL_ACC_{a}": f.wheel_accel}
    if isinstance(f, CommandFrame):
        return {"ACT_CMD_CNT": f.counter, "ACT_CMD_SENS_CNT": f.sensor_counter, "FORCE_F": f.force_front,
                "FORCE_R": f.force_rear}
    if isinstance(f, StatusFrame):
        return {"ECU_STATUS_CNT": f.counter, "ECU_MODE": int(f.mode), "ECU_FAULT_FLAGS": int(f.fault_flags),
                "ECU_OVERRUNS": f.overruns, "ECU_REJECTED": f.rejected}
    if isinstance(f, TruthFrame):
        a = "F" if f.axle is Axle.FRONT else "R"
        return {f"TRUTH_BODY_VEL_{a}": f.body_vel, f"TRUTH_WHEEL_VEL_{a}": f.wheel_vel,
                f"TRUTH_SUSP_DEFL_{a}": f.susp_defl, f"TRUTH_TIRE_DEFL_{a}": f.tire_defl}
    raise AssertionError(f"unexpected frame {f}")


def frames_of(path: Path) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def key(msg: can.Message) -> tuple[int, bytes]:
    return msg.arbitration_id, bytes(msg.data)


def decode_csv(capsys, *argv: str) -> list[dict[str, str]]:
    capsys.readouterr()
    assert hil(["decode", *argv, "--csv"]) == 0
    return list(csv.DictReader(io.StringIO(capsys.readouterr().out)))


def check_rows(codec: Codec, rows: list[dict[str, str]], sent: list[can.Message]) -> None:
    """Each row is its frame: values as the codec decodes them, a value-table signal by its name
    (``hil decode`` shows the names by default, as ``cantools decode``)."""
    assert len(rows) == len(sent)
    for row, msg in zip(rows, sent):
        assert int(row["id"], 16) == msg.arbitration_id
        message = codec.contract.database.get_message_by_frame_id(msg.arbitration_id)
        assert row["message"] == message.name
        for sig, value in expected_signals(codec, msg).items():
            choices = message.get_signal_by_name(sig).choices
            if choices and value in choices:
                assert row[sig] == str(choices[value]), (sig, row)
            else:
                assert float(row[sig]) == value, (sig, row)


# -- log -> decode round trips --------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_log_then_decode_round_trip_in_each_format(codec, channel, tmp_path, monkeypatch, capsys, suffix):
    sent = traffic(codec, 60)
    opened = threading.Event()
    real_open = log_mod.open_bus

    def open_and_tell(config, filters=None):
        bus = real_open(config, filters=filters)
        opened.set()
        return bus

    def feed():
        assert opened.wait(20)
        with can.Bus(interface="virtual", channel=channel, ignore_config=True) as tx:
            for m in sent:
                tx.send(m)

    monkeypatch.setattr(log_mod, "open_bus", open_and_tell)
    feeder = threading.Thread(target=feed)
    feeder.start()
    out = tmp_path / f"rec{suffix}"
    try:
        rc = hil(["log", str(out), "-i", "virtual", "-c", channel, "--count", str(len(sent)), "--duration", "30"])
    finally:
        feeder.join(20)
    assert rc == 0
    summary = capsys.readouterr().out.strip().splitlines()[-1]
    assert summary.startswith(f"hil log: {len(sent)} frames in ") and "(count)" in summary
    assert "dropped not reported" in summary  # virtual has no kernel counters
    assert frames_of(out) == [key(m) for m in sent]
    rows = decode_csv(capsys, str(out))
    check_rows(codec, rows, sent)
    # a clean stream: the first frame of each protected message INITIAL, the rest OK
    first: set[str] = set()
    for row in rows:
        if row["message"].startswith("PLANT_TRUTH"):
            assert row["e2e"] == ""
        else:
            assert row["e2e"] == ("OK" if row["message"] in first else "INITIAL"), row
            first.add(row["message"])


def test_log_ids_filter_records_only_those_ids(codec, channel, tmp_path, monkeypatch, capsys):
    sent = traffic(codec, 20)
    wanted = [m for m in sent if m.arbitration_id in (0x100, 0x200)]
    opened = threading.Event()
    real_open = log_mod.open_bus
    monkeypatch.setattr(log_mod, "open_bus", lambda c, filters=None: (real_open(c, filters=filters), opened.set())[0])

    def feed():
        assert opened.wait(20)
        with can.Bus(interface="virtual", channel=channel, ignore_config=True) as tx:
            for m in sent:
                tx.send(m)

    feeder = threading.Thread(target=feed)
    feeder.start()
    try:
        rc = hil(["log", str(tmp_path / "f.log"), "-i", "virtual", "-c", channel, "--ids", "0x100,0x200",
                  "--count", str(len(wanted)), "--duration", "30"])
    finally:
        feeder.join(20)
    assert rc == 0
    assert frames_of(tmp_path / "f.log") == [key(m) for m in wanted]


# -- decode of logs written by others ----------------------------------------------------------


def hand_written(codec: Codec) -> tuple[str, list[tuple[can.Message | None, str]]]:
    """A candump -L text and, per line, the frame and the E2E status AUTOSAR Profile 2 gives it."""
    def front(c: int, body: float) -> can.Message:
        return codec.encode(SensorFrame(Axle.FRONT, c, body, -body))

    bad_crc = front(2, 0.5)
    bad_crc.data[0] ^= 0x5A
    rows: list[tuple[can.Message | None, str]] = [
        (front(0, 0.1), "INITIAL"),
        (codec.encode(CommandFrame(0, 0, 120.5, -3.0)), "INITIAL"),
        (front(1, 0.2), "OK"),
        (bad_crc, "WRONG_CRC"),
        (front(2, 0.3), "OK"),  # the good copy of counter 2
        (front(2, 0.3), "REPEATED"),
        (front(3, 0.4), "OK"),
        (front(5, 0.6), "OK_SOME_LOST"),  # counter 4 lost
        (codec.encode(CommandFrame(1, 1, 99.0, 1.5)), "OK"),
        (None, ""),  # 7A5#DEADBEEF, an ID not in the DBC
    ]
    lines = []
    for i, (m, _) in enumerate(rows):
        frame = "7A5#DEADBEEF" if m is None else candump(m)
        lines.append(f"({1700000000.0 + 0.001 * i:.6f}) can0 {frame}")
    return "\n".join(lines) + "\n", rows


def test_decode_hand_written_candump_file_with_e2e_statuses_and_csv_values(wire, tmp_path, capsys):
    codec = wire.codec
    text, expected = hand_written(codec)
    path = tmp_path / "candump-2024-01-01_000000.log"
    path.write_text(text)
    rows = decode_csv(capsys, str(path), *wire.dbc_args)
    known = [(m, status) for m, status in expected if m is not None]
    assert [r["e2e"] for r in rows] == [status for _, status in known]
    good = [(r, m) for r, (m, status) in zip(rows, known) if status != "WRONG_CRC"]
    check_rows(codec, [r for r, _ in good], [m for _, m in good])
    assert rows[0]["timestamp"] == "1700000000.0" and rows[0]["channel"] == "can0"

    capsys.readouterr()
    assert hil(["decode", str(path), "--csv", "--unknown", "raw", *wire.dbc_args]) == 0
    captured = capsys.readouterr()
    raw = list(csv.DictReader(io.StringIO(captured.out)))
    assert len(raw) == len(expected)
    assert raw[-1]["id"] == "0x7A5" and raw[-1]["message"] == "" and raw[-1]["raw"] == "DEADBEEF"
    assert "1 with IDs not in the DBC (shown raw): 0x7A5 x1" in captured.err


def test_decode_selects_messages_and_signals(wire, tmp_path, capsys):
    codec = wire.codec
    text, expected = hand_written(codec)
    path = tmp_path / "x.log"
    path.write_text(text)
    rows = decode_csv(capsys, str(path), "--signals", "FORCE_F", *wire.dbc_args)
    cmds = [m for m, _ in expected if m is not None and m.arbitration_id == 0x200]
    assert [float(r["FORCE_F"]) for r in rows] == [codec.decode(m).frame.force_front for m in cmds]
    assert "FORCE_R" not in rows[0] and "BODY_ACC_F" not in rows[0]
    rows = decode_csv(capsys, str(path), "--messages", "ACT_CMD,SENS_FRONT", *wire.dbc_args)
    assert {r["message"] for r in rows} == {"ACT_CMD", "SENS_FRONT"}


def test_decode_bad_length_frame_is_reported_not_fatal(wire, tmp_path, capsys):
    codec = wire.codec
    path = tmp_path / "dlc.log"
    good = codec.encode(SensorFrame(Axle.REAR, 0, 1.0, 2.0))
    short = "100#00112233" if wire.plain else "100##100112233"  # 4 bytes: a valid DLC in both formats
    path.write_text(f"(1.000000) vcan0 {short}\n(1.001000) vcan0 {candump(good)}\n")
    rows = decode_csv(capsys, str(path), *wire.dbc_args)
    assert rows[0]["message"] == "SENS_FRONT" and rows[0]["error"] == "bad_length" and rows[0]["BODY_ACC_F"] == ""
    assert float(rows[1]["BODY_ACC_R"]) == 1.0


def test_decode_asc_written_by_python_can(codec, tmp_path, capsys):
    sent = traffic(codec, 12, seed=7)
    path = tmp_path / "vector.asc"
    with can.ASCWriter(str(path)) as w:
        for i, m in enumerate(sent):
            m.timestamp = 50.0 + 0.001 * i
            m.channel = 0
            w.on_message_received(m)
    check_rows(codec, decode_csv(capsys, str(path)), sent)
    capsys.readouterr()
    assert hil(["decode", str(path), "--messages", "ACT_CMD"]) == 0
    table = capsys.readouterr().out.splitlines()
    cmd = codec.decode(sent[2]).frame
    assert table[1].split()[1:4] == ["0x200", "ACT_CMD", "INITIAL"]
    assert f"FORCE_F={cmd.force_front:.6g}" in table[1]
    assert len(table) == 1 + 12


def test_read_log_drops_a_last_line_cut_by_a_kill(tmp_path):
    path = tmp_path / "cut.log"
    path.write_text("(1.0) vcan0 100#0011223344\n(1.1) vcan0 101#00112233")  # the second line cut mid-data
    assert [key(m) for m in read_log(path)] == [(0x100, bytes.fromhex("0011223344"))]


# -- kernel drop counters ---------------------------------------------------------------------------


def test_socket_drops_is_the_kernels_receive_queue_drop_counter():
    class FakeBus:
        pass

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        rx.bind(("127.0.0.1", 0))
        bus = FakeBus()
        bus.socket = rx
        before = socket_drops(bus)
        sent = 300
        for _ in range(sent):
            tx.sendto(b"x" * 16, rx.getsockname())
        rx.setblocking(False)
        queued = 0
        while True:
            try:
                rx.recv(64)
            except BlockingIOError:
                break
            queued += 1
        drops = socket_drops(bus) - before
    finally:
        rx.close()
        tx.close()
    assert drops > 0
    assert queued + drops == sent  # every datagram either queued or counted as dropped


def test_interface_drops_and_differences(tmp_path):
    stats = tmp_path / "vcan9" / "statistics"
    stats.mkdir(parents=True)
    (stats / "rx_dropped").write_text("17\n")
    assert interface_drops("vcan9", tmp_path) == 17
    assert interface_drops("nosuch", tmp_path) is None
    assert Drops(5, 2**32 - 1).since(Drops(3, 2**32 - 3)) == Drops(2, 2)  # u32 wrap
    assert Drops(1, None).since(Drops(0, None)).describe("vcan0") == "dropped 1 in the socket queue (SO_MEMINFO)"


# -- the recorder on a scripted bus ---------------------------------------------------------------


class ScriptedBus:
    """recv() returns the scripted frames, None for a ``None`` entry, then raises or returns None."""

    def __init__(self, script: list[can.Message | None], clock: FakeClock | None = None,
                 fail: Exception | None = None, on_recv=None) -> None:
        self.script = list(script)
        self.clock = clock
        self.fail = fail
        self.on_recv = on_recv
        self.calls = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.calls += 1
        if self.on_recv is not None:
            self.on_recv(self)
        if self.script:
            return self.script.pop(0)
        if self.fail is not None:
            raise self.fail
        if self.clock is not None and timeout:
            self.clock.advance(int(timeout * 1e9))
        return None

    def shutdown(self) -> None:
        pass


def test_recorder_flushes_once_per_batch_and_stops_on_count(tmp_path):
    msgs = [can.Message(arbitration_id=0x100 + i, data=[i]) for i in range(10)]
    # two batches (the None ends the first), then count reached inside the second
    bus = ScriptedBus([*msgs[:4], None, *msgs[4:]])
    writer = can.Logger(str(tmp_path / "b.log"))
    sizes = []
    rec = Recorder(bus, writer, clock=FakeClock(), max_batch=256)
    real_flush = rec.flush
    rec.flush = lambda: (real_flush(), sizes.append(os.path.getsize(tmp_path / "b.log")))
    stats = rec.run(StopFlag(), count=8)
    writer.stop()
    assert (stats.frames, stats.reason) == (8, "count")
    assert len(frames_of(tmp_path / "b.log")) == 8
    assert sizes[0] > 0 and sizes[0] == len("".join((tmp_path / "b.log").read_text().splitlines(True)[:4]))


def test_recorder_stops_on_duration_by_the_injected_clock(tmp_path):
    clock = FakeClock()
    bus = ScriptedBus([can.Message(arbitration_id=0x100)], clock=clock)
    writer = can.Logger(str(tmp_path / "d.log"))
    stats = Recorder(bus, writer, clock=clock).run(StopFlag(), duration_s=2.0)
    writer.stop()
    assert (stats.frames, stats.reason) == (1, "duration")
    assert stats.duration_s == pytest.approx(2.0)


def test_recorder_writes_what_was_queued_before_a_stop(tmp_path):
    stop = StopFlag()
    msgs = [can.Message(arbitration_id=0x100, data=[i]) for i in range(5)]
    bus = ScriptedBus([msgs[0], None, *msgs[1:]], on_recv=lambda b: stop.set("SIGTERM") if b.calls == 2 else None)
    writer = can.Logger(str(tmp_path / "s.log"))
    stats = Recorder(bus, writer, clock=FakeClock()).run(stop)
    writer.stop()
    assert stats.reason == "SIGTERM"
    assert frames_of(tmp_path / "s.log") == [key(m) for m in msgs]


def test_bus_error_mid_recording_keeps_the_file_and_says_so(tmp_path, monkeypatch, capsys):
    msgs = [can.Message(arbitration_id=0x123, data=[i, i]) for i in range(3)]
    monkeypatch.setattr(log_mod, "open_bus", lambda c, filters=None: ScriptedBus(
        msgs, fail=can.CanOperationError("Error receiving: Network is down")))
    out = tmp_path / "err.log"
    assert hil(["log", str(out), "-i", "virtual"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: recording stopped by a bus error after 3 frames")
    assert frames_of(out) == [key(m) for m in msgs]


# -- kill safety: a child process records, and dies ------------------------------------------------------

CHILD = r"""
import os, signal, sys, threading
import can
import hil_suspension.canlog.record as L

path, mode, total, kill_after = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
channel = f"kill-{os.getpid()}"

def frame(i):
    return can.Message(arbitration_id=0x100 + i % 3, data=i.to_bytes(4, "little"), is_extended_id=False)

def size():  # the recorder opens its file after the bus: under load the feeder can be first
    return os.path.getsize(path) if os.path.exists(path) else 0

def feed():
    with can.Bus(interface="virtual", channel=channel, ignore_config=True) as tx:
        for i in range(total):
            tx.send(frame(i))
            if mode == "kill" and i >= kill_after and size() > 0:
                os.kill(os.getpid(), signal.SIGKILL)  # frames still flowing, the recorder mid-write
        if mode == "kill":  # a slow recorder had written nothing yet: kill as soon as it has
            while size() == 0:
                threading.Event().wait(0.01)
            os.kill(os.getpid(), signal.SIGKILL)
        print(f"sent {total}", flush=True)

real_open = L.open_bus
def open_then_feed(config, filters=None):
    bus = real_open(config, filters=filters)
    threading.Thread(target=feed, daemon=True).start()
    return bus

L.open_bus = open_then_feed
from hil_suspension.cli import main  # 'hil log' imports only its own subcommand
sys.exit(main(["log", path, "-i", "virtual", "-c", channel]))
"""


def child_frame(i: int) -> tuple[int, bytes]:
    return 0x100 + i % 3, i.to_bytes(4, "little")


def start_child(path: Path, mode: str, total: int, kill_after: int = 0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CHILD, str(path), mode, str(total), str(kill_after)],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_sigkill_leaves_a_log_whose_complete_lines_are_a_prefix_of_the_frames_sent(tmp_path):
    path = tmp_path / "killed.log"
    total = 200_000
    proc = start_child(path, "kill", total, kill_after=3000)
    try:
        out, err = proc.communicate(timeout=50)
    finally:
        if proc.poll() is None:  # never leave a recorder behind
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL, err
    text = path.read_text()
    complete = text[: text.rfind("\n") + 1]
    (tmp_path / "complete.log").write_text(complete)
    got = frames_of(tmp_path / "complete.log")  # every complete line parses
    assert len(got) == complete.count("\n")
    assert 0 < len(got) < total
    assert got == [child_frame(i) for i in range(len(got))]  # in order, nothing missing, nothing invented
    assert [key(m) for m in read_log(path)] == got  # hil decode's reader stops at the same line


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_sigterm_closes_a_complete_file(tmp_path, suffix):
    path = tmp_path / f"term{suffix}"
    total = 3000
    proc = start_child(path, "term", total)
    try:
        assert proc.stdout.readline().strip() == f"sent {total}"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert out.strip().startswith(f"hil log: {total} frames in ") and "(SIGTERM)" in out
    assert frames_of(path) == [child_frame(i) for i in range(total)]
    if suffix == ".asc":
        assert path.read_text().rstrip().endswith("End TriggerBlock")  # closed, not cut


# -- replay scheduling ---------------------------------------------------------------------------------------


def logged(times: list[float], ids: list[int]) -> list[can.Message]:
    return [can.Message(timestamp=t, arbitration_id=i, data=[n], channel="can1") for n, (t, i) in
            enumerate(zip(times, ids))]


TIMES = [100.0, 100.001, 100.0015, 100.5, 101.25]
IDS = [0x100, 0x101, 0x100, 0x200, 0x101]


def sent_at(plan, clock: FakeClock, **kw) -> list[tuple[int, int, int]]:
    out = []
    play(plan, lambda m: out.append((clock.now_ns(), m.arbitration_id, m.data[0])), clock, **kw)
    return out


@pytest.mark.parametrize("speed", [1.0, 2.0, 0.5])
def test_replay_sends_each_frame_at_its_original_offset_over_speed(speed):
    clock = FakeClock(start_ns=7 * MS)
    got = sent_at(schedule(logged(TIMES, IDS), speed), clock)
    offsets_us = [0, 1000, 1500, 500_000, 1_250_000]  # from the timestamps, by hand
    assert got == [(7 * MS + round(us * 1000 / speed), i, n) for n, (us, i) in enumerate(zip(offsets_us, IDS))]


def test_replay_schedule_is_absolute_so_lateness_does_not_accumulate():
    clock = FakeClock(lateness=lambda deadline: 300_000)  # every wake-up 0.3 ms late
    times = [1.0 + 0.001 * k for k in range(50)]
    got = sent_at(schedule(logged(times, [0x100] * 50)), clock)
    late = [t - k * MS for k, (t, _, _) in enumerate(got)]
    assert max(late) == 300_000  # each frame 0.3 ms late, the 50th no later than the 1st


def test_replay_id_filter_and_loops():
    clock = FakeClock()
    got = sent_at(schedule(logged(TIMES, IDS), ids=[0x101], loops=2), clock)
    # kept: 0x101 at 100.001 and 101.25 -> offsets 0 and 1.249 s; one pass lasts its span plus its
    # mean interval (1.249 s), so pass 2 starts at 2.498 s: no two frames at the seam
    assert got == [(0, 0x101, 1), (1_249_000_000, 0x101, 4), (2_498_000_000, 0x101, 1), (3_747_000_000, 0x101, 4)]


def test_replay_fast_never_sleeps_and_stop_is_honoured():
    clock = FakeClock()
    got = sent_at(schedule(logged(TIMES, IDS)), clock, fast=True)
    assert [t for t, _, _ in got] == [0] * 5 and clock.sleeps == 0
    stop = StopFlag()
    sent = []
    stats = play(schedule(logged(TIMES, IDS)), lambda m: (sent.append(m), len(sent) == 2 and stop.set("SIGINT")),
                 FakeClock(), stop)
    assert len(sent) == 2 and stats.reason == "SIGINT"


def test_replay_onto_a_virtual_bus_sends_the_logged_frames(codec, channel, tmp_path, capsys):
    sent = traffic(codec, 10)
    path = tmp_path / "r.log"
    with can.Logger(str(path)) as w:
        for i, m in enumerate(sent):
            m.timestamp = 10.0 + 0.0001 * i
            m.channel = "can7"  # a channel that does not exist here: replay must not send to it
            w.on_message_received(m)
    with can.Bus(interface="virtual", channel=channel, ignore_config=True) as rx:
        assert hil(["replay", str(path), "-i", "virtual", "-c", channel, "--fast", "--loop", "2"]) == 0
        got = []
        while (m := rx.recv(timeout=0.0)) is not None:
            got.append(key(m))
    assert got == [key(m) for m in sent] * 2
    assert capsys.readouterr().out.startswith(f"hil replay: {2 * len(sent)} of {2 * len(sent)} frames")


# -- plot ----------------------------------------------------------------------------------------------------------


def test_plot_log_series_are_the_decoded_values_and_a_png_is_written(codec, tmp_path, capsys):
    sent = traffic(codec, 30)
    path = tmp_path / "p.log"
    with can.Logger(str(path)) as w:
        for i, m in enumerate(sent):
            m.timestamp = 3.0 + 0.001 * i
            w.on_message_received(m)
    series = log_series(path, load_database(), "BODY_ACC_F,FORCE_R")
    fronts = [(i, m) for i, m in enumerate(sent) if m.arbitration_id == 0x100]
    t, y, unit = series["BODY_ACC_F"]
    assert unit == "m/s2"
    assert np.allclose(t, [0.001 * i for i, _ in fronts], atol=1e-9)
    assert list(y) == [codec.decode(m).frame.body_accel for _, m in fronts]
    assert list(series) == ["BODY_ACC_F", "FORCE_R"]  # DBC order
    png = tmp_path / "p.png"
    assert hil(["plot", str(path), "--signals", "BODY_ACC_F,FORCE_R"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_run_folder(tmp_path, capsys):
    import json

    steps = 200
    k = np.arange(steps)
    arrays = {f"out_{n}": np.sin(0.01 * k * (j + 1)) for j, n in enumerate(
        ("body_accel", "pitch_accel", "body_accel_front", "body_accel_rear", "tire_deflection_front",
         "tire_deflection_rear", "susp_deflection_front", "susp_deflection_rear"))}
    force = np.vstack([k * 1.0, -k * 2.0])
    np.savez(tmp_path / "plant.npz", report=json.dumps({"dt": 0.002, "vehicle": "iwm", "road": "bump", "mode": "lockstep"}),
             force=force, **arrays)
    panels, title = run_series(tmp_path)
    by = {name: lines for name, _, lines in panels}
    label, t, y = by["actuator force"][1]
    assert label == "rear" and np.array_equal(y, force[1]) and t[-1] == pytest.approx(0.002 * (steps - 1))
    assert "iwm" in title and "bump" in title
    assert hil(["plot", "--run", str(tmp_path)]) == 0
    assert (tmp_path / "response.png").read_bytes()[:4] == b"\x89PNG"


# -- bad input: one error line, exit 2, nothing recorded lost ----------------------------------------------------------


def one_error(capsys, argv: list[str], contains: str) -> None:
    capsys.readouterr()
    assert hil(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert contains in err[0], err[0]


def test_bad_input_is_one_error_line_and_exit_2(tmp_path, capsys):
    good = tmp_path / "good.log"
    good.write_text("(1.0) vcan0 100#000000000000\n")
    bad = tmp_path / "bad.log"
    bad.write_text("(1.0) vcan0 100#000000000000\nthis is not a candump line at all\n")
    (tmp_path / "bad.asc").write_text("date Sun Dec 13\nbase hex timestamps absolute\n 0.1 1 100 Rx d 8 zz zz\n")
    (tmp_path / "bad.blf").write_bytes(b"LOGG\x00\x01 not a BLF file")
    baddbc = tmp_path / "bad.dbc"
    baddbc.write_text('BO_ 1 X: 8 Y\n SG_ A : 0|8@1+ (1,0) [0|1] "" Z\n SG_ B : 4|8@1+ (1,0) [0|1] "" Z\n')  # overlap
    cases = [
        (["decode", str(tmp_path / "missing.log")], "no such file"),
        (["decode", str(tmp_path / "x.xyz")], "unknown log suffix '.xyz'"),
        (["decode", str(bad)], "malformed log"),
        (["decode", str(tmp_path / "bad.asc")], "no CAN frame found"),
        (["decode", str(tmp_path / "bad.blf")], "malformed log"),
        (["decode", str(good), "--messages", "NOPE"], "unknown message 'NOPE'"),
        (["decode", str(good), "--signals", "NOPE"], "unknown signal 'NOPE'"),
        (["decode", str(good), "--dbc", str(baddbc)], "malformed DBC"),
        (["decode", str(good), "--dbc", str(tmp_path / "none.dbc")], "no such file"),
        (["log", str(tmp_path / "o.xyz"), "-i", "virtual"], "unknown log suffix"),
        (["log", str(tmp_path / "o.log"), "-i", "socketcan", "-c", "nosuch0", "--count", "1"], "nosuch0"),
        (["log", str(tmp_path / "o.log"), "-i", "virtual", "--ids", "0x1zz"], "bad CAN ID"),
        (["replay", str(good), "-i", "virtual", "--speed", "0"], "speed must be > 0"),
        (["replay", str(bad), "-i", "virtual"], "malformed log"),
        (["plot", str(good), "--signals", "NOPE"], "unknown signal"),
        (["plot"], "give either a LOG or --run DIR"),
        (["plot", "--run", str(tmp_path)], "no plant.npz"),
    ]
    for argv, contains in cases:
        one_error(capsys, argv, contains)
    assert not (tmp_path / "o.log").exists()  # nothing created by a failed start


def test_log_with_a_bad_decode_name_fails_before_touching_the_output(tmp_path, capsys):
    out = tmp_path / "precious.log"
    out.write_text("(1.0) vcan0 100#000000000000\n")
    one_error(capsys, ["log", str(out), "-i", "virtual", "--decode", "BODY_ACC_F,NOPE"], "unknown signal 'NOPE'")
    assert out.read_text() == "(1.0) vcan0 100#000000000000\n"


def test_live_view_shows_the_latest_value_of_each_selected_message(wire):
    from hil_suspension.canlog.record import LiveView, view_selection

    codec = wire.codec
    db = load_database(wire.dbc_path)
    out = io.StringIO()
    view = LiveView(db, view_selection(db, "FORCE_F,SENS_REAR"), out=out)
    first = codec.encode(CommandFrame(0, 0, 100.0, 5.0))
    first.timestamp = 10.0
    latest = codec.encode(CommandFrame(1, 1, -250.5, 5.0))
    latest.timestamp = 10.5
    rear = codec.encode(SensorFrame(Axle.REAR, 0, 1.25, -2.5))
    rear.timestamp = 10.25
    front = codec.encode(SensorFrame(Axle.FRONT, 0, 3.0, 3.0))  # not selected
    for m in (first, front, rear, latest):
        view.offer(m)
    with view:  # the thread starts and is joined (the fixture fails a leak)
        view.show()
    lines = out.getvalue().splitlines()
    assert len(lines) == 2
    # the secured contract's sample stamp (SNA: the frame was made without one) and trailer signals too:
    # FV and MAC are zero as the codec encodes them (unsigned)
    trailer = [] if wire.plain else ["SENS_REAR_STAMP=SNA", "SENS_REAR_FV=0", "SENS_REAR_MAC=0"]
    assert lines[0].split() == ["0.250", "SENS_REAR", "SENS_REAR_CRC=" + str(rear.data[0]), "SENS_REAR_CNT=0",
                                "BODY_ACC_R=1.25", "WHEEL_ACC_R=-2.5", *trailer]
    assert lines[1].split() == ["0.500", "ACT_CMD", "FORCE_F=-250.5"]


def test_blf_takes_frames_of_a_channel_whose_number_does_not_fit_16_bits(tmp_path):
    from hil_suspension.canlog.logio import open_writer

    path = tmp_path / "big.blf"
    writer = open_writer(path)
    writer.on_message_received(can.Message(timestamp=1.0, arbitration_id=0x100, data=b"\x01", channel="hil-91827364",
                                           is_extended_id=False))
    writer.on_message_received(can.Message(timestamp=1.1, arbitration_id=0x101, data=b"\x02", channel="vcan0",
                                           is_extended_id=False))
    writer.stop()
    assert [(m.arbitration_id, bytes(m.data)) for m in read_log(path)] == [(0x100, b"\x01"), (0x101, b"\x02")]


def test_stop_on_a_bus_that_never_goes_quiet_still_returns():
    # the drain after a stop takes what was queued before it, not "until the queue is empty"
    import time as _time

    from hil_suspension.canlog.record import Recorder

    class Flood:
        def recv(self, timeout=None):
            return can.Message(timestamp=_time.time(), arbitration_id=0x7A0, data=b"\x00" * 8, is_extended_id=False)

    written = []

    class Sink:
        def on_message_received(self, msg):
            written.append(msg)

    stop = StopFlag()
    stop.set("SIGINT")
    stats = Recorder(Flood(), Sink()).run(stop)
    assert stats.reason == "SIGINT" and len(written) == 0
