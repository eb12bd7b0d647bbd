"""The loop across real OS processes over real SocketCAN, with peers nobody here wrote.

Marked ``vcan``: run with ``pytest -m vcan`` where ``vcan0`` is up (natively, or
inside ``hil vm``; ``tests/run.sh`` picks).  Peers: can-utils' ``candump``,
``cansend``, ``cangen`` and ``canplayer``, and cantools' own ``decode`` command.

Nothing here depends on how fast the machine is: lock-step runs keep every vehicle
result independent of the (slow, noisy) VM, every wait is for progress (a file that
grows, a process that uses CPU) rather than a fixed guess, and the real-time test
asserts what real time promises (truthful counts, safe degradation), not how much of
the work a busy machine got done.
"""

from __future__ import annotations

from vcan_support import CHANNEL, STALL_S, Candump, assert_lossless, by_sender, frames, node, slow_dbc  # noqa: I001

import json
import re
import subprocess
from pathlib import Path

import can
import numpy as np
import pytest

from hil_suspension.dbc import Axle, Codec, CommandFrame, Contract, SensorFrame
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.dbc.frames import EcuMode
from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.dbc.secoc import generate_key_file
from hil_suspension.runtime import socketcan_available
from hil_suspension.runtime.process import NodeProcess, Stall
from hil_suspension.cli import main as hil
from hil_suspension.bench.report import answered_steps

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(1800)]
pytest_plugins = ["pytester"]

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "suspension.dbc"  # the secured contract (CAN FD frames, SecOC), hil run's default
PLAIN = packaged_dbc(PLAIN_DBC)  # the classical contract (E2E only)
DURATION = "0.6"


@pytest.fixture(scope="module", autouse=True)
def _vcan_up():
    ok, why = socketcan_available(CHANNEL)
    if not ok:
        pytest.skip(f"no {CHANNEL}: {why}")


def _run(out: Path, *extra: str) -> dict:
    rc = hil(["run", "--duration", DURATION, "--out", str(out), "--json", "--no-png", *extra])  # the picture: the unit suite
    assert rc == 0
    return json.loads((out / "report.json").read_text())


def _metrics(rep: dict) -> dict:
    return {k: v["can"] for k, v in rep["metrics"].items()}


def _senders(codec: Codec) -> dict[int, str]:
    return {m.frame_id: m.senders[0] for m in codec.contract.database.messages if m.senders}


@pytest.fixture(scope="module")
def socketcan_run(tmp_path_factory):
    """One lock-step ``hil run`` on its default bus (socketcan vcan0, the nodes as two processes),
    with ``candump -L`` recording beside it."""
    out = tmp_path_factory.mktemp("socketcan")
    with Candump(out / "candump.log") as dump:
        rep = hil(["run", "--duration", DURATION, "--out", str(out), "--json", "--no-png"])
    assert rep == 0
    return out, json.loads((out / "report.json").read_text()), dump


def test_default_run_is_separate_processes_on_vcan0(socketcan_run):
    _, rep, _ = socketcan_run
    assert rep["transport"] == {"interface": "socketcan", "channel": CHANNEL, "in_process": False,
                                "timings_representative": True}
    assert rep["plant"]["commands"] == rep["plant"]["steps"] == 600


def test_processes_over_socketcan_equal_in_process_virtual_bit_for_bit(socketcan_run, tmp_path):
    out, rep, _ = socketcan_run
    virtual = _run(tmp_path, "--in-process")
    assert virtual["transport"]["in_process"]
    assert _metrics(rep) == _metrics(virtual)  # exact equality: transport independence
    a, b = np.load(out / "plant.npz"), np.load(tmp_path / "plant.npz")
    assert np.array_equal(a["force"], b["force"])
    for key in ("body_accel_rms", "tire_deflection_rms_front", "tire_deflection_rms_rear"):
        assert abs(rep["metrics"][key]["relative_difference"]) < 0.10


def test_candump_log_decodes_with_cantools_and_matches_our_log(socketcan_run):
    out, rep, dump = socketcan_run
    # neither recorder lost a frame: candump -d counted none, the kernel counted none for ours
    assert_lossless("candump", dump.drops)
    assert_lossless("hil run's recorder", rep["recorder"]["dropped_socket"])
    assert rep["recorder"]["dropped_interface"] == 0
    theirs = frames(out / "candump.log")
    ours = frames(out / "run.log")
    assert rep["recorder"]["frames"] == len(ours) > 1800
    codec = Codec()
    # frame for frame: the same frames, and each sender's frames in the same order; two senders'
    # frames sent at the same instant may reach two sockets in either order (per-CPU delivery)
    assert sorted(theirs) == sorted(ours)
    assert by_sender(theirs, _senders(codec)) == by_sender(ours, _senders(codec))
    # cantools' own decode command, as its own process: `cantools decode --single-line DBC < candump.log`
    decode = NodeProcess("_cantools_decode", [str(out / "candump.log"), "--single-line", str(DBC)],
                         stdout=out / "cantools.out", stderr=out / "cantools.err").start()
    assert decode.wait() == 0, (out / "cantools.err").read_text()
    lines = [ln for ln in (out / "cantools.out").read_text().splitlines() if ln.strip()]
    assert len(lines) == len(theirs)
    for (fid, data), line in zip(theirs, lines):
        name = codec.contract.database.get_message_by_frame_id(fid).name
        assert f":: {name}(" in line, line
        if name == "ACT_CMD":  # a CAN FD frame (with bit-rate switch) on the secured contract
            cmd = codec.decode(can.Message(arbitration_id=fid, data=data, dlc=len(data), is_extended_id=False,
                                           is_fd=True, bitrate_switch=True)).frame
            shown = float(re.search(r"FORCE_F: (-?[0-9.]+)", line).group(1))
            assert shown == cmd.force_front


def test_realtime_mode_reports_truthfully_and_degrades_safely(tmp_path):
    """Real time on a machine of unknown speed: whatever share of the work got done, the counts
    agree with each other and with an independent record (the log), and every missing input
    leads to the safe action: zero force at the plant after its command timeout, passive
    fallback (zero force) in the ECU when the sensors go silent."""
    rep = _run(tmp_path / "rt", "-i", "socketcan", "-c", CHANNEL, "--mode", "realtime",
               "--dbc", str(slow_dbc(DBC, tmp_path / "slow.dbc")), "--duration", "3", "--fault", "silent@1+0.5")
    out = tmp_path / "rt"
    plant, ecu = np.load(out / "plant.npz"), np.load(out / "ecu.npz")
    p, e, t = rep["plant"], rep["ecu"], rep["timing"]
    assert rep["scenario"]["dt"] == pytest.approx(0.02)
    # the plant's clock decides the steps; every step is either a wake-up or a counted skipped period
    assert p["steps"] == 150
    assert t["plant_lateness"]["count"] + p["loop"]["skipped_steps"] == p["steps"]
    assert t["ecu_lateness"]["count"] == e["cycles"] == len(ecu["force"])
    evaluated = plant["send_time_ns"] > 0  # the steps the plant woke for (skipped ones send nothing)
    assert evaluated.sum() == t["plant_lateness"]["count"]
    # the log (an independent recorder, which lost nothing) against what each node says it did
    assert_lossless("hil run's recorder", rep["recorder"]["dropped_socket"])
    log = frames(out / "run.log")
    commands_on_bus = sum(fid == 0x200 for fid, _ in log)
    assert commands_on_bus == e["cycles"]  # the ECU answers every cycle, and says so
    assert p["commands"] + p["superseded"] + sum(p["rejected"].values()) <= commands_on_bus
    # plant: after command_timeout periods without a command, zero force; each such outage counted
    fresh, force = plant["command_fresh"][evaluated], plant["force"][:, evaluated]
    timeout = 3  # the plant's --command-timeout default
    since, outages = 0, 0
    for k in range(len(fresh)):
        since = 0 if fresh[k] else since + 1
        outages += since == timeout
        if since >= timeout:
            assert np.all(force[:, k] == 0.0), f"force {force[:, k]} after {since} periods without a command"
    assert outages == p["command_timeouts"]
    # ECU: whenever it ran cycles while its sensors were silent, it detected that and fell back to
    # passive, with zero force meanwhile (a starved machine may give it too few cycles in the window:
    # then the report says so through its missed periods, and nothing is claimed detected)
    (silent,) = rep["faults"]
    (injected,) = json.loads(str(plant["report"]))["faults"]
    step = answered_steps(plant["send_time_ns"], ecu["time_ns"])
    in_window = int(np.sum((step >= injected["start_step"]) & (step < injected["end_step"])))
    timeout_cycles = 3  # the ECU's sensor timeout, ecu.core
    if in_window > timeout_cycles:  # one cycle may still use the last set sent before the silence
        assert silent["detected_s"] is not None and silent["fallback"], (in_window, silent)
        assert e["fallbacks"] >= 1 and e["detected"].get("sensor_timeout", 0) >= 1
    else:  # too few ECU cycles in the silence: one of the nodes missed periods, and says so
        assert p["loop"]["missed"] + e["loop"]["missed"] > 0, (in_window, silent, p["loop"], e["loop"])
        assert silent["detected_s"] is None or silent["fallback"]
    passive = ecu["mode"] == EcuMode.PASSIVE_FALLBACK
    assert np.all(ecu["force"][passive] == 0.0)
    # timing is recorded, also against the kernel's receive time stamps (CLOCK_REALTIME on both ends)
    assert {"plant_lateness", "ecu_lateness", "plant_sensor_to_command"} <= set(t)
    assert t["plant_sensor_to_command_kernel"]["count"] > 0 and t["plant_sensor_to_command_kernel"]["min_us"] >= 0
    assert "ecu_kernel_rx_to_tx" in t  # recorded (their accuracy in the emulated guest is not asserted)


def _ecu(tmp: Path, *contract: str) -> object:
    """The ECU as its own process on vcan0; ``contract``: ``--key FILE`` (the secured default) or ``--dbc PLAIN``."""
    return node("hil_suspension.ecu.__main__", ["-i", "socketcan", "-c", CHANNEL, "--result", str(tmp / "ecu.npz"),
                                                 *contract], tmp, "ecu")


def _text(msg: can.Message) -> str:
    """``msg`` as cansend (and candump -L) write a frame: ``ID#DATA``, CAN FD ``ID##<flags>DATA`` (BRS = 1)."""
    data = bytes(msg.data).hex().upper()
    if msg.is_fd:
        return f"{msg.arbitration_id:03X}##{int(bool(msg.bitrate_switch)) | 2 * bool(msg.error_state_indicator):X}{data}"
    return f"{msg.arbitration_id:03X}#{data}"


def _cansend(frame: str) -> None:
    subprocess.run(["cansend", CHANNEL, frame], check=True)


def _fault_frames(codec: Codec, sign, k: int, last_front: bytes | None, last_sent: can.Message | None) -> list[str]:
    """What the cansend test injects before step ``k`` (as cansend arguments), by contract:

    - step 20: a foreign ID; a ``SENS_FRONT`` of 4 bytes (plain: ``bad_length``; secured: it cannot
      carry a MAC, ``secoc_bad_length``); a signed ``SENS_FRONT`` with a bad E2E CRC (``wrong_crc``);
      secured only: one whose MAC was altered (``secoc_bad_mac``, never a fault);
    - step 30: the previous step's counter again (plain: the frame as encoded; secured: signed anew,
      a fresh FV: ``repeated``); secured only: the previous step's signed frame verbatim (``secoc_replayed``).

    ``sign``: the plant's :meth:`SecOcGuard.sign` (secured) or the identity (plain).
    """
    secured = codec.contract.secured
    out = []
    if k == 20:
        out.append("7A5#DEADBEEF")  # foreign ID
        out.append("100##100112233" if secured else "100#00112233")  # SENS_FRONT, wrong DLC
        bad = codec.encode(SensorFrame(Axle.FRONT, (k + 1) & 0xF, 0.0, 0.0))
        bad.data[0] ^= 0xFF
        out.append(_text(sign(bad)))  # bad CRC (signed after the corruption: authentic, so E2E judges it)
        if secured:
            forged = sign(codec.encode(SensorFrame(Axle.FRONT, (k + 1) & 0xF, 0.0, 0.0)))
            forged.data[codec.contract.secoc("SENS_FRONT").secured_end - 1] ^= 0x01  # the MAC's last byte
            out.append(_text(forged))
    if k == 30:
        if secured:
            out.append(_text(last_sent))  # a replay: its FV is not newer than the latest accepted
            out.append(_text(sign(codec.encode(SensorFrame(Axle.FRONT, (k - 1) & 0xF, 0.0, 0.0)))))  # repeated
        else:
            out.append(f"100#{last_front.hex().upper()}")  # repeated
    return out


#: what the ECU counts of the cansend test's injections, by contract
FAULT_REJECTIONS = {
    "plain": {"bad_length": 1, "wrong_crc": 1, "repeated": 1},
    "secured": {"secoc_bad_length": 1, "wrong_crc": 1, "repeated": 1, "secoc_bad_mac": 1, "secoc_replayed": 1},
}


def _stop(proc) -> None:
    assert proc.stop() == 0


@pytest.mark.parametrize("contract", ["plain", "secured"])
def test_cansend_faults_are_rejected_by_reason_and_the_ecu_keeps_controlling(tmp_path, contract):
    # plain: the classical contract, frames as encoded; secured (the default contract): the ECU has the
    # pair's key, and this test speaks for the plant with its own guard (the plant's freshness store)
    secured = contract == "secured"
    c = Contract.load() if secured else Contract.load_plain()
    codec = Codec(c)
    if secured:
        key = str(generate_key_file(tmp_path / "secoc.key"))
        sign, ecu = SecOcGuard(c, "PLANT", key).sign, _ecu(tmp_path, "--key", key)
    else:
        sign, ecu = (lambda m: m), _ecu(tmp_path, "--dbc", str(PLAIN))
    # fd=True: the secured contract's frames are CAN FD (a socket without it neither sends nor receives them)
    bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=c.receive_ids("PLANT"), ignore_config=True,
                  fd=True)
    rng = np.random.default_rng(3)
    forces = []
    try:
        def step(k: int) -> tuple[CommandFrame, can.Message]:
            front = sign(codec.encode(SensorFrame(Axle.FRONT, k & 0xF, *rng.normal(0, 1, 2))))
            rear = sign(codec.encode(SensorFrame(Axle.REAR, k & 0xF, *rng.normal(0, 1, 2))))
            bus.send(front)
            bus.send(rear)
            stall = Stall(STALL_S)
            while True:
                msg = bus.recv(timeout=0.5)
                if msg is None:  # a busy machine: waited for while the ECU lives and works
                    assert ecu.alive(), f"ECU process died (status {ecu.returncode}) at step {k}"
                    assert not stall.check(ecu.used_cpu()), f"no answer to step {k}, ECU idle for {STALL_S:g} s"
                    continue
                frame = codec.decode(msg).frame
                if isinstance(frame, CommandFrame) and frame.sensor_counter == k & 0xF:
                    return frame, front

        last_front, last_sent = None, None
        for k in range(60):
            for text in _fault_frames(codec, sign, k, last_front, last_sent):
                _cansend(text)
            cmd, last_sent = step(k)
            forces.append((cmd.force_front, cmd.force_rear))
            last_front = bytes(codec.encode(SensorFrame(Axle.FRONT, k & 0xF, 0.0, 0.0)).data)
    finally:
        bus.shutdown()
        _stop(ecu)
    rep = json.loads(str(np.load(tmp_path / "ecu.npz")["report"]))
    for reason, n in FAULT_REJECTIONS[contract].items():
        assert rep["rejected"].get(reason) == n, (reason, rep["rejected"])
    if secured:  # a frame SecOC refuses never reaches the E2E and length checks
        assert "bad_length" not in rep["rejected"]
    assert "unknown_id" not in rep["rejected"]  # the kernel filter kept the foreign ID away
    assert rep["mode"] == "ACTIVE" and rep["fallbacks"] == 0  # also the forged and replayed frames: no fallback
    assert any(f != (0.0, 0.0) for f in forces[40:])  # still controlling after the faults


def test_cangen_flood_of_foreign_ids_does_not_disturb_the_loop(socketcan_run, tmp_path):
    _, clean, _ = socketcan_run
    # a foreign frame every 0.5 ms (2 kHz, beside the loop's 3 frames a millisecond), niced. Full speed
    # (-g 0) kept both of the emulated VM's CPUs busy for the whole run, with the recorder taking every
    # frame it could: 97 s of the suite's 427 s in pytest, the CI budget's largest single item
    flood = subprocess.Popen(["nice", "-n", "19", "cangen", CHANNEL, "-g", "0.5", "-I", "7A0", "-L", "8", "-D", "r"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        rep = _run(tmp_path, "-i", "socketcan", "-c", CHANNEL)
    finally:
        flood.terminate()
        flood.wait(60)
    assert _metrics(rep) == _metrics(clean)  # lock-step: the flood changes nothing
    assert "unknown_id" not in rep["ecu"]["rejected"]
    log = frames(tmp_path / "run.log")
    assert sum(fid == 0x7A0 for fid, _ in log) > 100  # the flood was really on the bus
    # the recorder may lose flood frames on a slow machine, but never silently: every ECU command
    # is in the log or among the frames the kernel counted as dropped
    lost = rep["recorder"]["dropped_socket"] + rep["recorder"]["dropped_interface"]
    commands = sum(fid == 0x200 for fid, _ in log)
    assert commands <= rep["ecu"]["cycles"] <= commands + lost


def test_canplayer_replay_of_recorded_sensors_reproduces_the_commands(socketcan_run, tmp_path):
    out, _, _ = socketcan_run
    steps = 200
    # SENS_FRONT, SENS_HEIGHT (every 10th step, before its step's SENS_REAR) and SENS_REAR lines of the
    # first `steps` steps: CAN FD on the secured contract (" 100##1...", which " 100#" matches)
    lines, rears = [], 0
    for ln in (out / "candump.log").read_text().splitlines():
        if rears < steps and any(f" {fid}#" in ln for fid in ("100", "110", "101")):
            lines.append(ln)
            rears += " 101#" in ln
    # the recorded sensor frames, re-timed to one frame every 10 ms: the ECU in an emulated VM
    # takes ~10 ms a cycle, and at the original 1 kHz its socket queue would overflow
    # (canplayer's -t sends everything at once, whatever -g says)
    retimed = [f"({1000.0 + 0.01 * i:.6f}) {ln.split(' ', 1)[1]}" for i, ln in enumerate(lines)]
    (tmp_path / "sensors.log").write_text("\n".join(retimed) + "\n")
    codec = Codec()
    # the run's key (its frames are signed with it), without the run's freshness files: a fresh ECU
    # of the pair accepts the recording from its first frame, as the run's ECU did (one that kept the
    # run's freshness would refuse every replayed frame)
    key = tmp_path / "secoc.key"
    key.touch(mode=0o600)
    key.write_bytes((out / "secoc.key").read_bytes())
    ecu = _ecu(tmp_path, "--key", str(key))
    listen = can.Bus(interface="socketcan", channel=CHANNEL, ignore_config=True, fd=True,  # ACT_CMD is CAN FD
                     can_filters=[{"can_id": codec.contract.frame_id("ACT_CMD"), "can_mask": 0x7FF, "extended": False}])
    try:
        # canplayer keeps the log's timing; the commands are read while it plays
        player = subprocess.Popen(["canplayer", "-I", str(tmp_path / "sensors.log")])
        answered, stall = 0, Stall(STALL_S)
        while answered < steps:  # every replayed pair answered, however slowly, while the ECU works
            if listen.recv(timeout=0.5) is not None:
                answered += 1
                stall.check(moved=True)
            elif player.poll() is not None and player.returncode != 0:
                break
            else:
                assert ecu.alive(), f"ECU process died (status {ecu.returncode})"
                assert not stall.check(ecu.used_cpu()), f"{answered} of {steps} answered, ECU idle for {STALL_S:g} s"
        assert player.wait(60) == 0
    finally:
        listen.shutdown()
        _stop(ecu)
    rep = json.loads(str(np.load(tmp_path / "ecu.npz")["report"]))
    assert answered == steps, f"{answered} of {steps} commands came back; ECU: {rep}"
    assert not any(r.startswith("secoc_") for r in rep["rejected"]), rep["rejected"]
    original = np.load(out / "ecu.npz")["force"][:steps]
    replay = np.load(tmp_path / "ecu.npz")["force"]
    assert replay.shape == original.shape
    assert np.array_equal(replay, original)


def test_pytest_plugin_runs_an_example_user_test_on_vcan(pytester):
    """What a user with vcan runs: a test of the example folder with ``--hil-bus vcan`` (its scenario
    as two processes on socketcan vcan0), through the installed plugin. The inner pytest runs in
    this process (pytester), so the slow guest does not import everything a third time; the unit
    suite runs the whole example folder in a pytest process of its own."""
    result = pytester.runpytest_inprocess(str(ROOT / "examples" / "user_tests"), "-p", "no:cacheprovider",
                                          "-p", "no:hypothesispytest",
                                          "--hil-bus", "vcan", "-k", "falls_back", "-o", "timeout=0")
    result.assert_outcomes(passed=1)


def test_cansend_forged_commands_never_move_the_plant(tmp_path):
    # the secured contract: the plant has the pair's key; this test answers for the ECU with its own
    # guard, and before five of its answers cansend puts forged ACT_CMD frames on the bus first: a
    # flipped MAC, a replay of the previous genuine answer, a classical and a remote frame on 0x200
    c = Contract.load()
    codec = Codec(c)
    key = str(generate_key_file(tmp_path / "secoc.key"))
    ecu_guard = SecOcGuard(c, "ECU", key)
    bus = can.Bus(interface="socketcan", channel=CHANNEL, can_filters=c.receive_ids("ECU"), ignore_config=True,
                  fd=True)
    steps, forged_steps = 100, range(10, 15)
    plant = node("hil_suspension.plant.__main__",
                 ["-i", "socketcan", "-c", CHANNEL, "--key", key, "--duration", str(steps / 1000),
                  "--lockstep-timeout", str(STALL_S), "--result", str(tmp_path / "plant.npz")], tmp_path, "plant")
    enders = {c.frame_id("SENS_REAR"), c.frame_id("STEP_END")}
    previous = None
    try:
        k, stall = 0, Stall(STALL_S)
        while k < steps:
            msg = bus.recv(timeout=0.5)
            if msg is None:
                assert plant.alive() or k == steps, f"plant process ended (status {plant.returncode}) at step {k}"
                assert not stall.check(plant.used_cpu()), f"no step {k} from the plant for {STALL_S:g} s"
                continue
            if msg.arbitration_id not in enders or ecu_guard.verify(msg) is not None:
                continue
            answer = ecu_guard.sign(codec.encode(CommandFrame(k & 0xF, k & 0xF, 100.0, -100.0)))
            if k in forged_steps:
                bad = bytearray(answer.data)
                bad[9] ^= 0x01
                flipped = can.Message(arbitration_id=answer.arbitration_id, is_extended_id=False, dlc=12,
                                      data=bytes(bad), is_fd=True, bitrate_switch=True)
                for text in (_text(flipped), _text(previous), f"200#{bytes(answer.data[:8]).hex().upper()}",
                             "200#R"):
                    _cansend(text)
            bus.send(answer)
            previous, k = answer, k + 1
    finally:
        bus.shutdown()
        status = plant.wait(STALL_S)
        if status is None:
            _stop(plant)
    rep = json.loads(str(np.load(tmp_path / "plant.npz")["report"]))
    n = len(forged_steps)
    assert rep["rejected"] == {"secoc_bad_mac": n, "secoc_replayed": n, "secoc_bad_length": 2 * n}, rep["rejected"]
    assert rep["commands"] == steps and rep["command_timeouts"] == 0  # every step took the genuine answer
    force = np.load(tmp_path / "plant.npz")["force"]
    assert np.all(force[:, 1:] == np.array([[100.0], [-100.0]]))  # never the forged frames' values


def test_sigterm_stops_the_node_processes_cleanly_with_the_report_of_what_ran(tmp_path, capsys):
    # the separate-processes path of hil run (socketcan): SIGTERM stops both node processes, which
    # write their results, and the report covers what ran (the in-process path: test_run_ux). hil run
    # runs here, in this process (its node server already started), and a thread sends the signal
    # once the plant's status file shows progress
    import os
    import signal
    import threading
    import time

    out = tmp_path / "run"
    status = out / "plant.status.json"
    sent = threading.Event()

    def terminate_after_progress() -> None:
        while not sent.is_set():
            try:
                if json.loads(status.read_text())["step"] >= 200:
                    sent.set()
                    os.kill(os.getpid(), signal.SIGTERM)
                    return
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.05)

    watcher = threading.Thread(target=terminate_after_progress, daemon=True)
    watcher.start()
    try:
        rc = hil(["run", "--duration", "30", "--no-png", "--out", str(out)])  # far longer than the wait
    finally:
        sent.set()
        watcher.join()
    assert rc == 143
    stdout = capsys.readouterr().out
    rep = json.loads((out / "report.json").read_text())
    assert rep["transport"]["in_process"] is False
    ran = rep["stopped"]["after_s"]
    assert rep["stopped"] == {"reason": "SIGTERM", "after_s": ran, "of_s": 30.0} and 0.2 <= ran < 30.0
    assert "STOPPED EARLY: stopped by SIGTERM" in stdout.splitlines()[1]
    assert rep["plant"]["steps"] >= 200 and rep["metrics"]["body_accel_rms"]["can"] > 0
    log = (out / "run.log").read_text()
    assert log.endswith("\n") and len(log.splitlines()) == rep["recorder"]["frames"] > 0
