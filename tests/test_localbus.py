"""``hil-local`` (runtime.localbus): a python-can bus between processes over AF_UNIX stream
sockets, and ``hil run``'s real-time fallback to node processes over it on a host without vcan."""

from __future__ import annotations

import json
import os
import select
import shutil
import tempfile
import uuid
from importlib.metadata import entry_points
from pathlib import Path

import can
import pytest

from hil_suspension.bench import runner
from hil_suspension.bench.scenario import RunSettings, Scenario
from hil_suspension.canlog.record import Drops
from hil_suspension.runtime import BusConfig, MonotonicClock, open_bus
from hil_suspension.runtime.bitrate import BitrateBus
from hil_suspension.runtime.localbus import LocalBus, channel_dir, runtime_dir

pytestmark = [pytest.mark.usefixtures("no_leaked_threads")]


@pytest.fixture
def channel():
    """A short channel directory (socket paths are at most 107 bytes), removed afterwards."""
    path = tempfile.mkdtemp(prefix="hl")
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def pair(channel):
    a, b = LocalBus(channel), LocalBus(channel)
    yield a, b
    a.shutdown()
    b.shutdown()


FRAMES = {
    "classic": can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
    "fd_brs": can.Message(arbitration_id=0x200, data=bytes(range(48)), is_extended_id=False, is_fd=True,
                          bitrate_switch=True, error_state_indicator=True),
    "extended": can.Message(arbitration_id=0x18DAF110, data=b"\xaa" * 8, is_extended_id=True),
    "remote": can.Message(arbitration_id=0x7FF, is_remote_frame=True, dlc=6, is_extended_id=False),
    "error": can.Message(arbitration_id=0x20000004, is_error_frame=True, data=bytes(8), is_extended_id=True),
}


@pytest.mark.parametrize("kind", sorted(FRAMES))
def test_every_frame_kind_goes_round_trip_with_a_receive_stamp(pair, kind):
    a, b = pair
    sent = FRAMES[kind]
    a.send(sent)
    got = b.recv(0.0)
    assert got is not None and got.is_rx and got.channel == a.channel
    for attr in ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                 "bitrate_switch", "error_state_indicator", "dlc"):
        assert getattr(got, attr) == getattr(sent, attr), attr
    assert bytes(got.data) == bytes(sent.data)
    assert got.timestamp > 0 and got.timestamp != sent.timestamp  # stamped at receipt
    assert got.equals(sent, timestamp_delta=None, check_channel=False, check_direction=False)
    assert b.recv(0.0) is None and a.recv(0.0) is None


def test_a_bus_gets_its_own_frames_only_when_asked(channel):
    with LocalBus(channel) as plain, LocalBus(channel, receive_own_messages=True) as own:
        plain.send(FRAMES["classic"])
        own.send(FRAMES["extended"])
        assert plain.recv(0.0).arbitration_id == 0x18DAF110 and plain.recv(0.0) is None
        assert [own.recv(0.0).arbitration_id, own.recv(0.0).arbitration_id] == [0x123, 0x18DAF110]
        assert own.recv(0.0) is None


def test_own_frames_are_not_received_and_the_peers_frame_is(pair):
    a, b = pair
    a.send(FRAMES["classic"])
    b.send(FRAMES["extended"])
    assert a.recv(0.0).arbitration_id == 0x18DAF110 and a.recv(0.0) is None
    assert b.recv(0.0).arbitration_id == 0x123 and b.recv(0.0) is None


def test_filters_are_applied_and_skip_refused_frames(channel):
    with LocalBus(channel) as a, LocalBus(channel, can_filters=[{"can_id": 0x100, "can_mask": 0x7FF,
                                                                  "extended": False}]) as b:
        a.send(can.Message(arbitration_id=0x200, data=b"\x00", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        got = b.recv(timeout=10.0)  # both are queued already: it returns at once, past the refused one
        assert got.arbitration_id == 0x100 and bytes(got.data) == b"\x01"
        assert b.recv(0.0) is None


def test_a_vanished_member_is_dropped_and_the_others_still_receive(channel):
    with LocalBus(channel) as a, LocalBus(channel) as c:
        gone = LocalBus(channel)
        a.send(FRAMES["classic"])  # all three members known
        gone.socket.close()  # a killed process: its file stays, nobody reads it (ECONNREFUSED)
        a.send(FRAMES["extended"])
        a.send(FRAMES["remote"])
        assert [c.recv(0.0).arbitration_id for _ in range(3)] == [0x123, 0x18DAF110, 0x7FF]
        assert gone._own not in a._peers and c._own in a._peers and not Path(gone._own).exists()
        gone.shutdown()


def test_a_member_that_reads_late_gets_a_burst_of_2000_frames_in_order_with_none_lost(pair):
    a, b = pair
    n = min(2000, b.capacity)  # the send buffer is capped at net.core.wmem_max: 2000 need 1.5 MiB
    assert n >= 500  # the datagram queue held 10 (net.unix.max_dgram_qlen); a wmem_max of 208 KiB gives 555
    for i in range(n):  # b reads nothing meanwhile
        a.send(can.Message(arbitration_id=i, data=i.to_bytes(2, "little"), is_extended_id=False))
    got = [b.recv(0.0) for _ in range(n)]
    assert [m.arbitration_id for m in got] == list(range(n)) and bytes(got[-1].data) == (n - 1).to_bytes(2, "little")
    assert b.recv(0.0) is None and b.dropped == 0 and a.undelivered == 0


def test_frames_of_two_senders_come_in_the_order_they_were_sent(channel):
    with LocalBus(channel) as a, LocalBus(channel) as c, LocalBus(channel) as b:
        for i in range(30):  # b reads nothing meanwhile: then each connection holds its sender's frames
            (a if i % 3 else c).send(can.Message(arbitration_id=i, data=b"", is_extended_id=False))
        assert [b.recv(0.0).arbitration_id for _ in range(30)] == list(range(30)) and b.recv(0.0) is None


class ShortWrites:
    """A connection whose first writes take only part of a record (as a stream socket may)."""

    def __init__(self, sock, short):
        self.sock, self.short = sock, list(short)

    def send(self, data, flags):
        if self.short:
            return self.sock.send(data[:self.short.pop(0)], flags)
        return self.sock.send(data, flags)

    def close(self):
        self.sock.close()


def test_a_record_a_write_took_in_part_is_finished_before_the_next_and_none_is_lost(pair):
    a, b = pair
    a.send(FRAMES["classic"])  # connects
    (peer,) = a._peers
    a._peers[peer] = ShortWrites(a._peers[peer], [10, 5])  # the 2nd frame: 10 bytes, then 5 more of it
    for kind in ("extended", "fd_brs", "remote", "error"):
        a.send(FRAMES[kind])
    got = [b.recv(0.0) for _ in range(5)]
    assert [m.arbitration_id for m in got] == [0x123, 0x18DAF110, 0x200, 0x7FF, 0x20000004]
    assert bytes(got[2].data) == bytes(range(48)) and b.recv(0.0) is None
    assert b.dropped == 0 == a.undelivered and not a._unsent


def test_a_receiver_that_fell_behind_counts_what_it_lost_and_says_so(pair, capsys):
    a, b = pair
    sent = 0
    while a.undelivered < 5:  # past what its connection holds (about b.capacity frames)
        a.send(can.Message(arbitration_id=sent & 0x7FF, data=b"", is_extended_id=False))
        sent += 1
    got = 0
    while b.recv(0.0) is not None:
        got += 1
    a.send(FRAMES["classic"])  # the gap shows at the next frame that arrives
    assert b.recv(0.0).arbitration_id == 0x123
    assert got == sent - 5 >= b.capacity - 1 and b.dropped == 5 == a.undelivered
    b.shutdown()
    assert f"warning: hil-local {b.channel}: 5 frames sent to this member were lost" in capsys.readouterr().err


def test_a_member_that_left_after_it_was_connected_is_dropped_without_an_error(channel):
    with LocalBus(channel) as a:
        c = LocalBus(channel)
        a.send(FRAMES["classic"])
        assert c.recv(0.0).arbitration_id == 0x123  # accepted: a stream from a to c
        c.shutdown()
        a.send(FRAMES["extended"])  # EPIPE (or ECONNRESET): c is dropped
        assert a._peers == {} and a.undelivered == 0


def test_shutdown_removes_the_socket_file_and_a_named_channel_with_its_last_member():
    name = f"t-{uuid.uuid4().hex[:8]}"
    a, b = LocalBus(name), LocalBus(name)
    folder = channel_dir(name)
    assert folder.parent == runtime_dir() and len(list(folder.glob("*.sock"))) == 2
    a.shutdown()
    a.shutdown()  # idempotent
    assert not Path(a._own).exists() and Path(b._own).exists() and folder.is_dir()
    b.shutdown()
    assert not folder.exists()


def test_a_member_that_joins_later_gets_the_next_frame_and_sends_to_all(pair):
    a, b = pair
    with LocalBus(a._dir) as late:
        a.send(FRAMES["classic"])
        late.send(FRAMES["remote"])
        assert late.recv(0.0).arbitration_id == 0x123 and late.recv(0.0) is None
        assert [b.recv(0.0).arbitration_id for _ in range(2)] == [0x123, 0x7FF]
        assert a.recv(0.0).arbitration_id == 0x7FF


def test_recv_with_timeout_zero_on_an_empty_bus_returns_none_and_fileno_shows_a_waiting_frame(pair):
    a, b = pair
    assert b.recv(timeout=0.0) is None
    assert select.select([b.fileno()], [], [], 0)[0] == []
    a.send(FRAMES["classic"])
    assert select.select([b.fileno()], [], [], 0)[0] == [b.fileno()]  # the new connection, with its frame
    assert b.recv(0.0).arbitration_id == 0x123 and b.recv(0.0) is None
    assert select.select([b.fileno()], [], [], 0)[0] == []
    a.send(FRAMES["extended"])
    assert select.select([b.fileno()], [], [], 0)[0] == [b.fileno()]  # a frame on an accepted one
    assert b.recv(0.0).arbitration_id == 0x18DAF110
    for kind in ("classic", "remote", "error"):
        a.send(FRAMES[kind])
    for _ in range(3):  # read at once, taken one by one: the two left in the bus's queue still show
        assert select.select([b.fileno()], [], [], 0)[0] == [b.fileno()]
        assert b.recv(0.0) is not None
    assert select.select([b.fileno()], [], [], 0)[0] == [] and b.recv(0.0) is None


def test_python_can_finds_it_by_its_entry_point_and_open_bus_opens_it(channel):
    (ep,) = [e for e in entry_points(group="can.interface") if e.name == "hil-local"]
    assert ep.value == "hil_suspension.runtime.localbus:LocalBus"
    assert "hil-local" in can.interfaces.VALID_INTERFACES
    with can.Bus(interface="hil-local", channel=channel, ignore_config=True) as bus:
        assert isinstance(bus, LocalBus) and bus.protocol == can.CanProtocol.CAN_FD
    bus = open_bus(BusConfig("hil-local", channel, bitrate=500_000, emulate_bitrate=500_000))
    try:
        assert isinstance(bus, BitrateBus) and isinstance(bus.bus, LocalBus)
    finally:
        bus.shutdown()
    assert os.listdir(channel) == []


def test_a_too_long_channel_path_is_one_clear_error(tmp_path):
    with pytest.raises(can.CanInitializationError, match="too long for a socket path"):
        LocalBus(str(tmp_path / ("x" * 120)))


# -- hil run's real-time fallback ------------------------------------------------------------------


def no_vcan(monkeypatch):
    monkeypatch.setattr(runner, "socketcan_available", lambda channel: (False, f"no vcan {channel!r}"))


def test_without_vcan_real_time_falls_back_to_processes_on_hil_local_and_lockstep_in_process(monkeypatch):
    no_vcan(monkeypatch)
    notes: list[str] = []
    bus, in_process = runner.choose_bus(RunSettings(), notes, realtime=True)
    assert (bus.interface, in_process) == ("hil-local", False) and bus.channel.startswith("hil-")
    assert notes == ["note: no vcan 'vcan0'; running the nodes as processes over hil-local"]
    assert runner.choose_bus(RunSettings(), realtime=False)[0].interface == "virtual"
    assert runner.choose_bus(RunSettings(in_process=True), realtime=True)[0].interface == "virtual"


def test_a_real_time_run_without_vcan_runs_as_processes_on_hil_local(monkeypatch, tmp_path, capsys):
    no_vcan(monkeypatch)
    scenario = Scenario.from_dict({"mode": "realtime", "duration": 0.2, "no_secoc": True,
                                   "out": str(tmp_path / "run")})
    report = runner.execute(scenario)
    transport = json.loads(report.to_json())["transport"]
    assert transport["interface"] == "hil-local" and not transport["in_process"]
    assert transport["timings_representative"]
    assert "running the nodes as processes over hil-local" in capsys.readouterr().err
    assert (tmp_path / "run" / "ecu.json").exists() and (tmp_path / "run" / "plant.json").exists()
    assert not channel_dir(transport["channel"]).exists()  # every member left and the last removed it
    recorder = json.loads(report.to_json())["recorder"]
    assert recorder["dropped_socket"] is not None and recorder["frames"] > 0  # counted by the recorder's bus
    assert "nothing can drop" not in report.format()
    assert ("0 lost (hil-local sequence numbers)" if recorder["dropped_socket"] == 0
            else "in its hil-local connections (sequence gaps)") in report.format()


def test_the_recorders_drop_count_on_hil_local_is_the_bus_own_through_a_bit_rate_wrapper(pair):
    a, b = pair
    config = BusConfig("hil-local", a.channel)
    wrapped = BitrateBus(b, 500_000, clock=MonotonicClock())
    before = Drops.read(wrapped, config)
    assert before == Drops(0, None, "in its hil-local connections (sequence gaps)")
    b.dropped += 3  # as a gap of three would
    assert Drops.read(b, config).since(before).describe(a.channel) == (
        "dropped 3 in its hil-local connections (sequence gaps)")
    assert Drops.read(b, BusConfig("virtual", "x")) == Drops(None, None)
