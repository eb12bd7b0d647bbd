"""The loop across real OS processes over real SocketCAN, with peers nobody here wrote.

Marked ``vcan``: run with ``pytest -m vcan`` where ``vcan0`` is up (natively, or
inside ``hil vm``; ``tests/run.sh`` picks).  Peers: can-utils' ``candump``,
``cansend``, ``cangen`` and ``canplayer``, and cantools' own ``decode`` command.
Lock-step runs keep every vehicle result independent of the (slow, noisy) VM.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import Axle, Codec, CommandFrame, SensorFrame
from runtime import socketcan_available
from tools.cli import main as hil

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(900)]

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "suspension.dbc"
CHANNEL = "vcan0"
DURATION = "0.6"


@pytest.fixture(scope="module", autouse=True)
def _vcan_up():
    ok, why = socketcan_available(CHANNEL)
    if not ok:
        pytest.skip(f"no {CHANNEL}: {why}")
    for tool in ("candump", "cansend", "cangen", "canplayer"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found; install can-utils (apt-get install -y can-utils)")


def _run(out: Path, *extra: str) -> dict:
    rc = hil(["run", "--duration", DURATION, "--out", str(out), "--json", *extra])
    assert rc == 0
    return json.loads((out / "report.json").read_text())


def _metrics(rep: dict) -> dict:
    return {k: v["can"] for k, v in rep["metrics"].items()}


def _frames(path: Path) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


@pytest.fixture(scope="module")
def socketcan_run(tmp_path_factory):
    """One lock-step `hil run` as two processes on vcan0, with candump -L recording beside it."""
    out = tmp_path_factory.mktemp("socketcan")
    dump = (out / "candump.log").open("w")
    candump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=dump)
    time.sleep(0.5)  # let candump bind before the first frame (a peer process, not a unit under test)
    try:
        rep = _run(out, "-i", "socketcan", "-c", CHANNEL)
    finally:
        time.sleep(0.5)
        candump.send_signal(signal.SIGINT)
        candump.wait(10)
        dump.close()
    return out, rep


def test_processes_over_socketcan_equal_in_process_virtual_bit_for_bit(socketcan_run, tmp_path):
    out, rep = socketcan_run
    assert rep["transport"] == {"interface": "socketcan", "channel": CHANNEL, "in_process": False,
                                "timings_representative": True}
    virtual = _run(tmp_path, "--in-process")
    assert virtual["transport"]["in_process"]
    assert _metrics(rep) == _metrics(virtual)  # exact equality: transport independence
    a, b = np.load(out / "plant.npz"), np.load(tmp_path / "plant.npz")
    assert np.array_equal(a["force"], b["force"])
    assert rep["plant"]["commands"] == rep["plant"]["steps"] == 600
    for key in ("body_accel_rms", "tire_deflection_rms_front", "tire_deflection_rms_rear"):
        assert abs(rep["metrics"][key]["relative_difference"]) < 0.10


def test_candump_log_decodes_with_cantools_and_matches_our_log(socketcan_run):
    out, _ = socketcan_run
    theirs = _frames(out / "candump.log")
    ours = _frames(out / "run.log")
    assert len(ours) > 1800
    assert theirs == ours  # frame for frame, in order
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
                             stdin=(out / "candump.log").open(), capture_output=True, text=True, check=True)
    lines = [ln for ln in decoded.stdout.splitlines() if ln.strip()]
    assert len(lines) == len(theirs)
    codec = Codec()
    for (fid, data), line in zip(theirs, lines):
        name = codec.contract.database.get_message_by_frame_id(fid).name
        assert f":: {name}(" in line, line
        if name == "ACT_CMD":
            cmd = codec.decode(can.Message(arbitration_id=fid, data=data, dlc=len(data), is_extended_id=False)).frame
            shown = float(re.search(r"FORCE_F: (-?[0-9.]+)", line).group(1))
            assert shown == cmd.force_front


def test_realtime_mode_runs_and_reports(tmp_path):
    slow = tmp_path / "slow.dbc"
    text = DBC.read_text()
    for fid, ms in ((256, 20), (257, 20), (512, 20), (272, 100), (768, 100), (2032, 100), (2033, 100)):
        text, n = re.subn(rf'BA_ "GenMsgCycleTime" BO_ {fid} \d+;', f'BA_ "GenMsgCycleTime" BO_ {fid} {ms};', text)
        assert n == 1
    slow.write_text(text)
    rep = _run(tmp_path / "rt", "-i", "socketcan", "-c", CHANNEL, "--mode", "realtime", "--dbc", str(slow),
               "--duration", "3")
    assert rep["scenario"]["dt"] == pytest.approx(0.02)
    assert rep["plant"]["steps"] == 150
    assert rep["plant"]["commands"] > 100
    assert {"plant_lateness", "ecu_lateness", "plant_sensor_to_command"} <= set(rep["timing"])
    # on socketcan also against the kernel's receive time stamps (CLOCK_REALTIME on both ends)
    t = rep["timing"]
    assert t["plant_sensor_to_command_kernel"]["count"] > 0 and t["plant_sensor_to_command_kernel"]["min_us"] >= 0
    assert "ecu_kernel_rx_to_tx" in t  # recorded (their accuracy in the emulated guest is not asserted)
    # the ECU outlives the plant: once the sensors stop it falls back to passive, as it must
    assert rep["ecu"]["updates"] > 100
    assert rep["ecu"]["mode"] in ("ACTIVE", "PASSIVE_FALLBACK")


def _ecu_process(result: Path, ready: Path) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "ecu", "-i", "socketcan", "-c", CHANNEL, "--result", str(result),
                             "--ready-file", str(ready)])
    t0 = time.monotonic()
    while not ready.exists():
        assert proc.poll() is None, "ECU process died"
        assert time.monotonic() - t0 < 300
        time.sleep(0.1)
    return proc


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(60) == 0


def test_cansend_faults_are_rejected_by_reason_and_the_ecu_keeps_controlling(tmp_path):
    codec = Codec()
    ecu = _ecu_process(tmp_path / "ecu.npz", tmp_path / "ready")
    bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=codec.contract.receive_ids("PLANT"),
                  ignore_config=True)
    rng = np.random.default_rng(3)
    forces = []
    try:
        def step(k: int) -> CommandFrame:
            front = codec.encode(SensorFrame(Axle.FRONT, k & 0xF, *rng.normal(0, 1, 2)))
            rear = codec.encode(SensorFrame(Axle.REAR, k & 0xF, *rng.normal(0, 1, 2)))
            bus.send(front)
            bus.send(rear)
            while True:
                msg = bus.recv(timeout=30)
                assert msg is not None, f"no command for step {k}"
                frame = codec.decode(msg).frame
                if isinstance(frame, CommandFrame) and frame.sensor_counter == k & 0xF:
                    return frame

        last_front = None
        for k in range(60):
            if k == 20:
                subprocess.run(["cansend", CHANNEL, "7A5#DEADBEEF"], check=True)  # foreign ID
                subprocess.run(["cansend", CHANNEL, "100#00112233"], check=True)  # SENS_FRONT, wrong DLC
                bad = bytearray(codec.encode(SensorFrame(Axle.FRONT, (k + 1) & 0xF, 0.0, 0.0)).data)
                bad[0] ^= 0xFF
                subprocess.run(["cansend", CHANNEL, f"100#{bad.hex().upper()}"], check=True)  # bad CRC
            if k == 30:
                subprocess.run(["cansend", CHANNEL, f"100#{last_front.hex().upper()}"], check=True)  # repeated
            cmd = step(k)
            forces.append((cmd.force_front, cmd.force_rear))
            last_front = bytes(codec.encode(SensorFrame(Axle.FRONT, k & 0xF, 0.0, 0.0)).data)
    finally:
        bus.shutdown()
        _stop(ecu)
    rep = json.loads(str(np.load(tmp_path / "ecu.npz")["report"]))
    assert rep["rejected"].get("bad_length") == 1
    assert rep["rejected"].get("wrong_crc") == 1
    assert rep["rejected"].get("repeated") == 1
    assert "unknown_id" not in rep["rejected"]  # the kernel filter kept the foreign ID away
    assert rep["mode"] == "ACTIVE" and rep["fallbacks"] == 0
    assert any(f != (0.0, 0.0) for f in forces[40:])  # still controlling after the faults


def test_cangen_flood_of_foreign_ids_does_not_disturb_the_loop(socketcan_run, tmp_path):
    _, clean = socketcan_run
    # full speed (-g 0), niced so the emulated VM's two CPUs still start our processes
    flood = subprocess.Popen(["nice", "-n", "19", "cangen", CHANNEL, "-g", "0", "-I", "7A0", "-L", "8", "-D", "r"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rep = _run(tmp_path, "-i", "socketcan", "-c", CHANNEL)
    finally:
        flood.terminate()
        flood.wait(10)
    assert _metrics(rep) == _metrics(clean)  # lock-step: the flood changes nothing
    assert "unknown_id" not in rep["ecu"]["rejected"]
    frames = _frames(tmp_path / "run.log")
    assert sum(fid == 0x7A0 for fid, _ in frames) > 100  # the flood was really on the bus


def test_canplayer_replay_of_recorded_sensors_reproduces_the_commands(socketcan_run, tmp_path):
    out, _ = socketcan_run
    steps = 200
    lines = [ln for ln in (out / "candump.log").read_text().splitlines() if " 100#" in ln or " 101#" in ln]
    # the recorded sensor frames, re-timed to one frame every 10 ms: the ECU in an emulated VM
    # takes ~10 ms a cycle, and at the original 1 kHz its socket queue would overflow
    # (canplayer's -t sends everything at once, whatever -g says)
    retimed = [f"({1000.0 + 0.01 * i:.6f}) {ln.split(' ', 1)[1]}" for i, ln in enumerate(lines[: 2 * steps])]
    (tmp_path / "sensors.log").write_text("\n".join(retimed) + "\n")
    codec = Codec()
    ecu = _ecu_process(tmp_path / "ecu.npz", tmp_path / "ready")
    listen = can.Bus(interface="socketcan", channel=CHANNEL, ignore_config=True,
                     can_filters=[{"can_id": codec.contract.frame_id("ACT_CMD"), "can_mask": 0x7FF, "extended": False}])
    try:
        # canplayer keeps the log's timing; the commands are read while it plays
        player = subprocess.Popen(["canplayer", "-I", str(tmp_path / "sensors.log")])
        answered = 0
        while answered < steps and listen.recv(timeout=60) is not None:  # every replayed pair answered
            answered += 1
        assert player.wait(60) == 0
    finally:
        listen.shutdown()
        _stop(ecu)
    rep = json.loads(str(np.load(tmp_path / "ecu.npz")["report"]))
    assert answered == steps, f"{answered} of {steps} commands came back; ECU: {rep}"
    original = np.load(out / "ecu.npz")["force"][:steps]
    replay = np.load(tmp_path / "ecu.npz")["force"]
    assert replay.shape == original.shape
    assert np.array_equal(replay, original)
