"""Simulated time stamps of lock-step logs (:class:`canlog.record.SimulatedStamps`), the recorders
that take them, and ``hil log --sim-time`` (host only, python-can ``virtual``; no test sleeps)."""

from __future__ import annotations

import uuid

import can
import numpy as np
import pytest

import hil_suspension.canlog.record as record_mod
from hil_suspension.canlog.logio import read_log
from hil_suspension.canlog.record import BackgroundRecorder, SimulatedStamps
from hil_suspension.cli import main as hil
from hil_suspension.dbc import Codec, CommandFrame, Contract
from hil_suspension.dbc.values import ConfigError
from hil_suspension.runtime import BusConfig

pytestmark = [pytest.mark.timeout(120), pytest.mark.usefixtures("no_leaked_threads")]

FRONT, REAR, STEP_END, HEIGHT, CMD, STATUS, TRUTH_F, TRUTH_R = 0x100, 0x101, 0x102, 0x110, 0x200, 0x300, 0x7F0, 0x7F1
T0 = 1_700_000_000.25


def msg(fid: int, wall: float, remote: bool = False) -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=False, timestamp=wall, is_remote_frame=remote,
                       dlc=0 if remote else 8, data=None if remote else bytes(8))


def stamper() -> SimulatedStamps:
    return SimulatedStamps.for_contract(Contract.load())


def test_for_contract_takes_the_step_the_answer_and_the_plant_frames_from_the_dbc():
    secured, plain = SimulatedStamps.for_contract(Contract.load()), SimulatedStamps.for_contract(Contract.load_plain())
    for s in (secured, plain):
        assert s.step_s == 0.001 and s.step_end_id == CMD
        assert s.trailer_ids == {HEIGHT, TRUTH_F, TRUTH_R}
    assert secured.plant_ids == {FRONT, REAR, STEP_END}
    assert plain.plant_ids == {FRONT, REAR}  # no STEP_END message: a remote SENS_REAR marks the step


def test_steps_count_at_the_plant_frame_after_the_answer_whatever_the_wall_clock_says():
    # the orderings seen on a real lock-step bus, wall stamps irregular (a run faster than real time)
    seq = [  # (id, step it belongs to)
        (FRONT, 0), (REAR, 0), (TRUTH_F, 0), (TRUTH_R, 0), (HEIGHT, 0), (CMD, 0), (STATUS, 0),
        (FRONT, 1), (REAR, 1), (CMD, 1), (TRUTH_F, 1), (TRUTH_R, 1),  # the answer overtakes the truth frames
        (STATUS, 1), (FRONT, 2), (REAR, 2), (CMD, 2),
        (FRONT, 3), (STATUS, 2), (REAR, 3), (CMD, 3),  # step 2's status after step 3's first frame
        (FRONT, 4), (STEP_END, 4), (CMD, 4),  # a fault removed SENS_REAR: STEP_END ends the step
        (STEP_END, 5), (CMD, 5),  # a silent step: only the marker
        (REAR, 6), (CMD, 6),  # SENS_FRONT dropped
    ]
    s = stamper()
    walls = T0 + np.cumsum(np.linspace(0.0001, 0.0007, len(seq)))
    out = [s(msg(fid, w)) for (fid, _), w in zip(seq, walls)]
    assert [m.timestamp for m in out] == [walls[0] + k * 0.001 for _, k in seq]
    assert s.step == 6


def test_plain_contract_remote_marker_and_a_record_started_mid_step():
    s = SimulatedStamps.for_contract(Contract.load_plain())
    seq = [(CMD, 0), (STATUS, 0), (FRONT, 1), (REAR, 1), (CMD, 1), (FRONT, 2)]
    out = [s(msg(fid, T0 + 0.5 * i, remote=(i == 3))) for i, (fid, _) in enumerate(seq)]
    assert [m.timestamp for m in out] == [T0 + k * 0.001 for _, k in seq]


def test_a_frame_keeps_its_data_and_extended_ids_do_not_count_as_the_contract():
    s = stamper()
    first = s(msg(FRONT, T0))
    answer = can.Message(arbitration_id=CMD, is_extended_id=True, timestamp=T0 + 1, data=b"\x01\x02")
    got = s(answer)
    assert got is answer and bytes(got.data) == b"\x01\x02" and got.timestamp == T0
    assert s(msg(FRONT, T0 + 2)).timestamp == T0  # no answer yet: still step 0
    assert first.timestamp == T0


@pytest.mark.parametrize("kwargs, text", [
    (dict(step_s=0.001, step_end_id=CMD, plant_ids=[]), "need the IDs of the plant's step frames"),
    (dict(step_s=0.001, step_end_id=CMD, plant_ids=[FRONT, CMD]), "frame 0x200 has two roles"),
    (dict(step_s=0.001, step_end_id=CMD, plant_ids=[FRONT], trailer_ids=[FRONT]), "frame 0x100 has two roles"),
    (dict(step_s=0.0, step_end_id=CMD, plant_ids=[FRONT]), "step_s must be > 0 s"),
    (dict(step_s=0.001, step_end_id=0x800, plant_ids=[FRONT]), "step_end_id must be <= 2047"),
])
def test_bad_stamps_settings_are_one_config_error(kwargs, text):
    with pytest.raises(ConfigError, match=text):
        SimulatedStamps(**kwargs)


def test_a_real_lockstep_run_recorded_with_simulated_stamps(tmp_path, secoc_key):
    """Plant and ECU in lock-step (in this process), recorded twice at once: wall-clock stamps and
    simulated ones; a rear-sensor drop makes the plant end some steps with STEP_END."""
    from hil_suspension.bench.runner import run_in_process
    from hil_suspension.ecu.config import EcuConfig
    from hil_suspension.plant.config import PlantConfig

    bus = BusConfig("virtual", f"stamps-{uuid.uuid4().hex[:8]}")
    duration, contract = 0.2, Contract.load()
    pcfg = PlantConfig(duration=duration, secoc_key=secoc_key, height=True, faults=("drop@0.05+0.02:axle=rear",))
    wall_rec = BackgroundRecorder(bus, tmp_path / "wall.log")  # both listen before the nodes start
    sim_rec = BackgroundRecorder(bus, tmp_path / "sim.log", stamps=SimulatedStamps.for_contract(contract))
    try:
        run_in_process(pcfg, EcuConfig(secoc_key=secoc_key), bus)
    finally:
        wall, sim = wall_rec.close(), sim_rec.close()
    assert wall["stamps"] == "wall" and sim["stamps"] == "simulated"
    assert wall["frames"] == sim["frames"] > 0
    frames = list(read_log(tmp_path / "sim.log"))
    steps = round(duration / 0.001)

    def times(fid: int) -> np.ndarray:
        return np.array([m.timestamp for m in frames if m.arbitration_id == fid])

    t0 = frames[0].timestamp
    front, cmd, marker = times(FRONT), times(CMD), times(STEP_END)
    assert len(front) == len(cmd) == steps and len(marker) == 20  # 20 steps without SENS_REAR
    assert np.abs(np.diff(front) - 0.001).max() < 2e-6  # exact up to the log's microseconds
    assert np.abs(front - (t0 + 0.001 * np.arange(steps))).max() < 2e-6
    assert np.abs(np.diff(times(TRUTH_F)) - 0.010).max() < 2e-6  # the slower frames at their own cycle
    assert np.abs(np.diff(times(HEIGHT)) - 0.010).max() < 2e-6
    assert np.abs(np.diff(times(STATUS)) - 0.010).max() < 2e-6
    # each command carries the stamp of the step it answers: one per step, its alive counter the
    # step's, the sensor counter it echoes the step's SENS_FRONT one (before the fault)
    codec = Codec(contract)

    def step(m: can.Message) -> int:
        return round((m.timestamp - t0) / 0.001)

    sensed = {step(m): codec.decode(m).frame.counter for m in frames if m.arbitration_id == FRONT}
    marked = {step(m) for m in frames if m.arbitration_id == STEP_END}
    assert marked == set(range(50, 70))
    answered = []
    for m in frames:
        if m.arbitration_id == CMD:
            command, k = codec.decode(m).frame, step(m)
            assert isinstance(command, CommandFrame) and command.counter == k % 16
            if k < 50:  # from the drop on, the ECU echoes the last rear counter it could use
                assert command.sensor_counter == sensed[k]
            answered.append(k)
    assert answered == list(range(steps))
    # the same frames of the wall-clock log through a fresh stamper: the same simulated stamps
    again = SimulatedStamps.for_contract(contract)
    restamped = [again(m).timestamp for m in read_log(tmp_path / "wall.log")]
    wall_t0 = restamped[0]
    assert np.abs(np.array(restamped) - wall_t0 - (np.array([m.timestamp for m in frames]) - t0)).max() < 2e-6


def test_hil_log_sim_time_restamps_what_it_records(tmp_path, monkeypatch, capsys):
    channel = f"stamps-{uuid.uuid4().hex[:8]}"
    ids = [FRONT, REAR, CMD, STATUS] * 5  # five lock-step steps
    real_open = record_mod.open_bus

    def open_then_send(config, filters=None):  # the virtual bus queues what is sent once it is open
        bus = real_open(config, filters=filters)
        with can.Bus(interface="virtual", channel=channel, ignore_config=True) as tx:
            for fid in ids:
                tx.send(msg(fid, 0.0))
        return bus

    monkeypatch.setattr(record_mod, "open_bus", open_then_send)
    out = tmp_path / "sim.log"
    rc = hil(["log", str(out), "-i", "virtual", "-c", channel, "--count", str(len(ids)), "--sim-time"])
    assert rc == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith(f"hil log: {len(ids)} frames in ") and " frames/s) to " in lines[0]
    assert "(count); simulated-time stamps (5 steps of 1 ms); dropped not reported by this interface" in lines[0]
    stamps = [m.timestamp for m in read_log(out)]
    assert np.abs(np.array(stamps) - stamps[0] - 0.001 * np.repeat(np.arange(5), 4)).max() < 2e-6


def test_hil_log_sim_time_needs_a_lockstep_contract(tmp_path, capsys):
    dbc = tmp_path / "other.dbc"
    dbc.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\nBO_ 291 FOO: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] "m" B\n')
    out = tmp_path / "x.log"
    assert hil(["log", str(out), "-i", "virtual", "--count", "1", "--sim-time", "--dbc", str(dbc)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: --sim-time needs the lock-step contract (SENS_FRONT, ACT_CMD) "
                                               f"in its DBC {dbc}: ")
    assert not out.exists()  # nothing opened, nothing written


def test_a_pumped_recorder_writes_the_file_a_frame_by_frame_recorder_writes(tmp_path):
    """BackgroundRecorder without a thread (a queue at a time, every pump_every-th pump) against
    the frame-by-frame Recorder of a plain VirtualBus on the same traffic: the same file, character
    for character (remote, extended, FD and error frames included)."""
    from can.io.canutils import CanutilsLogWriter

    from hil_suspension.canlog.record import Recorder
    from hil_suspension.runtime.virtual import LocalVirtualBus

    channel = f"stamps-pump-{uuid.uuid4().hex[:8]}"
    contract = Contract.load()
    pumped = BackgroundRecorder(BusConfig("virtual", channel), tmp_path / "pumped.log",
                                stamps=SimulatedStamps.for_contract(contract), threaded=False, pump_every=3)
    plain = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    tx = LocalVirtualBus(channel=channel)
    try:
        writer = CanutilsLogWriter(str(tmp_path / "plain.log"))
        one_by_one = Recorder(plain, writer, stamps=SimulatedStamps.for_contract(contract))
        frames = [msg(FRONT, 0.0), msg(REAR, 0.0, remote=True), msg(CMD, 0.0), msg(STATUS, 0.0),
                  can.Message(arbitration_id=0x1ABCDEF, data=b"\x01\x02\x03", is_extended_id=True),
                  can.Message(arbitration_id=FRONT, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                              error_state_indicator=True, is_extended_id=False),
                  can.Message(arbitration_id=0x4, is_error_frame=True, data=b"\x00" * 8),
                  msg(TRUTH_F, 0.0), msg(FRONT, 0.0), msg(CMD, 0.0)]
        counts = []
        for i in range(40):
            tx.send(frames[i % len(frames)])
            counts.append(pumped.pump())
            one_by_one.drain()
        assert counts[:3] == [0, 0, 3] and sum(counts) == 39  # the 40th waits for close()
        one_by_one.flush()
        writer.stop()
        assert pumped.close()["frames"] == 40
    finally:
        plain.shutdown()
        tx.shutdown()
    text = (tmp_path / "pumped.log").read_text()
    assert text == (tmp_path / "plain.log").read_text() and len(text.splitlines()) == 40


def test_restamp_of_a_queue_is_the_frames_stamped_one_by_one():
    seq = [FRONT, REAR, TRUTH_F, CMD, STATUS, FRONT, CMD, TRUTH_R, FRONT, STEP_END, STATUS, CMD, REAR]
    one, batch = stamper(), stamper()
    walls = T0 + 0.0003 * np.arange(len(seq))
    want = [one(msg(fid, w)).timestamp for fid, w in zip(seq, walls)]
    got = batch.restamp([msg(fid, w) for fid, w in zip(seq[:5], walls[:5])])
    got += batch.restamp([]) + batch.restamp([msg(fid, w) for fid, w in zip(seq[5:], walls[5:])])
    assert [m.timestamp for m in got] == want and batch.step == one.step == 3
