"""The whole HIL loop: ``hil run --in-process`` puts the plant and the ECU on python-can's
``virtual`` bus in lock-step (results real, timings not representative).

No test sleeps; every run is a few simulated seconds.
"""

from __future__ import annotations

import gc
import json
import threading
from pathlib import Path

import can
import numpy as np
import pytest

from hil_suspension.dbc import Codec, CommandFrame, SensorFrame
from hil_suspension.runtime import socketcan_available
from hil_suspension.cli import main

pytestmark = [pytest.mark.timeout(90), pytest.mark.usefixtures("no_leaked_threads")]

DURATION = 3.0
STEPS = 3000
TOLERANCE = 0.10  # CAN loop against the offline ideal-state twin
COMPARED = ("body_accel_rms", "tire_deflection_rms_front", "tire_deflection_rms_rear")




def hil_run(out: Path, *argv: str) -> dict:
    rc = main(["run", *argv, "--out", str(out), "--json"])
    assert rc == 0
    return json.loads((out / "report.json").read_text())


def in_process(out: Path, *argv: str, duration: float = DURATION, seed: int = 0) -> dict:
    return hil_run(out, "--in-process", "--duration", str(duration), "--seed", str(seed), *argv)


SKYHOOK = ("--variant", "iwm", "--road", "paper", "--law", "skyhook", "--gain", "c_sky=2500")
GROUNDHOOK = ("--variant", "iwm", "--road", "paper", "--law", "groundhook", "--gain", "c_grd=5000")


@pytest.fixture(scope="module")
def skyhook_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("skyhook")
    return out, in_process(out, *SKYHOOK)


# -- against the offline twin ----------------------------------------------------------------


def _check_against_offline(rep: dict) -> None:
    assert rep["offline_stable"] is True
    assert rep["transport"]["in_process"] is True and rep["transport"]["interface"] == "virtual"
    assert rep["plant"]["steps"] == STEPS and rep["plant"]["commands"] == STEPS
    assert rep["plant"]["command_timeouts"] == 0 and not rep["plant"]["rejected"]
    assert rep["ecu"]["cycles"] == rep["ecu"]["updates"] == STEPS
    assert rep["ecu"]["fallbacks"] == 0 and not rep["ecu"]["rejected"]
    for key in COMPARED:
        m = rep["metrics"][key]
        assert m["offline"] > 0
        rel = m["can"] / m["offline"] - 1
        assert abs(rel) <= TOLERANCE, f"{key}: over CAN {m['can']:.6g}, offline {m['offline']:.6g} ({rel:+.1%})"
        assert m["relative_difference"] == pytest.approx(rel)


def test_skyhook_over_can_within_10_percent_of_offline(skyhook_run):
    _, rep = skyhook_run
    assert rep["scenario"]["law"] == {"law": "skyhook", "c_sky": 2500.0, "semi_active": False, "f_max": None}
    assert rep["scenario"]["vehicle"] == "iwm" and rep["scenario"]["road_spec"] == "paper"
    _check_against_offline(rep)


def test_groundhook_over_can_within_10_percent_of_offline(tmp_path):
    rep = in_process(tmp_path, *GROUNDHOOK)
    assert rep["scenario"]["law"]["law"] == "groundhook" and rep["scenario"]["law"]["c_grd"] == 5000.0
    _check_against_offline(rep)


# -- determinism -----------------------------------------------------------------------------


def test_same_scenario_and_seed_are_bit_identical(skyhook_run, tmp_path):
    out1, rep1 = skyhook_run
    rep2 = in_process(tmp_path, *SKYHOOK)
    can1 = {k: v["can"] for k, v in rep1["metrics"].items()}
    can2 = {k: v["can"] for k, v in rep2["metrics"].items()}
    assert can1 == can2  # exact float equality through JSON
    p1, p2 = np.load(out1 / "plant.npz"), np.load(tmp_path / "plant.npz")
    assert p1["force"].shape == (2, STEPS)
    assert np.array_equal(p1["force"], p2["force"])
    for name in p1.files:
        if name.startswith("out_") or name == "truth":
            assert np.array_equal(p1[name], p2[name]), name
    e1, e2 = np.load(out1 / "ecu.npz"), np.load(tmp_path / "ecu.npz")
    assert np.array_equal(e1["force"], e2["force"]) and np.array_equal(e1["estimate"], e2["estimate"])


def test_cooperative_scheduler_is_bit_identical_to_threads(tmp_path):
    """The default in-process lock-step (both nodes stepped by one thread, runtime.coop) against
    the ECU in a thread of its own, on a run whose faults remove sensor frames (the step marker),
    corrupt them and make the ECU fall back and recover: metrics, every command frame sent (the
    ECU's forces, the plant's applied forces, their freshness) and the log's frames."""
    faults = ("--fault", "silent@0.15+0.05", "--fault", "crc@0.3+0.05:axle=rear", "--no-png")
    runs = {}
    for name, extra in (("coop", ()), ("threads", ("--threads",))):
        rep = in_process(tmp_path / name, *GROUNDHOOK, *faults, *extra, duration=0.5)
        runs[name] = rep, np.load(tmp_path / name / "plant.npz"), np.load(tmp_path / name / "ecu.npz")
    (r1, p1, e1), (r2, p2, e2) = runs["coop"], runs["threads"]
    assert {k: v["can"] for k, v in r1["metrics"].items()} == {k: v["can"] for k, v in r2["metrics"].items()}
    assert r1["ecu"]["fallbacks"] >= 1 and r1["ecu"]["fallbacks"] == r2["ecu"]["fallbacks"]
    for name in ("force", "command_fresh", "truth"):
        assert np.array_equal(p1[name], p2[name]), name
    for name in ("force", "estimate", "flags", "mode", "counter"):
        assert np.array_equal(e1[name], e2[name]), name
    assert p1["force"].shape == (2, 500) and len(set(e1["mode"].tolist())) >= 2  # active, fallback, ...

    def commands(out: Path) -> list[bytes]:  # the authentic PDUs (each run signs with a fresh key)
        contract = Codec().contract
        cmd, n = contract.frame_id("ACT_CMD"), contract.secoc("ACT_CMD").authentic
        return [bytes(m.data[:n]) for m in can.LogReader(str(out / "run.log")) if m.arbitration_id == cmd]

    assert commands(tmp_path / "coop") == commands(tmp_path / "threads") and len(commands(tmp_path / "coop")) == 500


def test_another_seed_gives_another_road(skyhook_run, tmp_path):
    _, rep1 = skyhook_run
    rep2 = in_process(tmp_path, *SKYHOOK, duration=1.0, seed=1)
    assert rep2["scenario"]["seed"] == 1
    assert rep2["metrics"]["body_accel_rms"]["can"] != rep1["metrics"]["body_accel_rms"]["can"]


# -- the candump log -------------------------------------------------------------------------


def test_candump_log_holds_the_decodable_loop(skyhook_run):
    out, rep = skyhook_run
    codec = Codec()
    names = {codec.contract.frame_id(n): n for n in codec.contract.message_names}
    frames: dict[str, list] = {"SENS_FRONT": [], "SENS_REAR": [], "ACT_CMD": []}
    for msg in can.LogReader(str(out / "run.log")):
        name = names.get(msg.arbitration_id)
        assert name is not None, f"foreign frame 0x{msg.arbitration_id:X} in the log"
        if name in frames:
            decoded = codec.decode(msg)
            assert decoded.crc_ok and decoded.in_range
            frames[name].append(decoded.frame)
    steps = rep["plant"]["steps"]
    assert len(frames["ACT_CMD"]) == steps == STEPS
    assert len(frames["SENS_FRONT"]) == len(frames["SENS_REAR"]) == steps
    assert all(isinstance(f, SensorFrame) for f in frames["SENS_FRONT"] + frames["SENS_REAR"])
    assert all(isinstance(f, CommandFrame) for f in frames["ACT_CMD"])
    expected = [k & 0xF for k in range(steps)]
    assert [f.counter for f in frames["SENS_FRONT"]] == expected
    assert [f.counter for f in frames["SENS_REAR"]] == expected
    # lock-step: the k-th command answers the k-th sensor sample
    assert [f.sensor_counter for f in frames["ACT_CMD"]] == expected
    assert [f.counter for f in frames["ACT_CMD"]] == expected
    # the plant applied exactly the force on the wire (ideal actuator, no limit)
    wire = np.array([[f.force_front, f.force_rear] for f in frames["ACT_CMD"]]).T
    np.testing.assert_allclose(np.load(out / "plant.npz")["force"], wire, rtol=0, atol=1e-6)
    assert np.any(wire != 0.0)


# -- the command line ------------------------------------------------------------------------


def test_named_socketcan_channel_that_does_not_exist_is_one_error_line(tmp_path, capsys):
    rc = main(["run", "-i", "socketcan", "-c", "vcan_nope", "--duration", "0.1", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert "vcan_nope" in lines[0] or "SocketCAN" in lines[0]
    assert "Traceback" not in captured.err + captured.out
    assert not (tmp_path / "report.json").exists()


@pytest.mark.skipif(socketcan_available("vcan0")[0], reason="this host has vcan0: hil run would use it")
def test_without_bus_flags_notes_vcan0_and_runs_in_process(tmp_path, capsys):
    rc = main(["run", "--duration", "1", "--out", str(tmp_path), "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("note: ") and err[0].endswith("; running in-process"), captured.err
    assert "SocketCAN" in err[0] and len(err[0]) <= 125, err[0]
    rep = json.loads(captured.out)
    assert rep == json.loads((tmp_path / "report.json").read_text())
    assert rep["transport"]["interface"] == "virtual" and rep["transport"]["in_process"] is True
    assert rep["transport"]["timings_representative"] is False
    assert rep["plant"]["steps"] == 1000


def test_in_process_refuses_a_real_interface(tmp_path, capsys):
    rc = main(["run", "--in-process", "-i", "socketcan", "--duration", "0.1", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ")


def test_user_law_by_import_path_runs(tmp_path):
    rep = in_process(tmp_path, "--law", "_user_law:HalfSkyhook", "--gain", "c=1000", duration=2.0)
    assert rep["scenario"]["law"] == {"law": "_user_law:HalfSkyhook"}
    assert rep["plant"]["steps"] == rep["plant"]["commands"] == 2000
    assert rep["ecu"]["fallbacks"] == 0
    force = np.load(tmp_path / "plant.npz")["force"]
    assert np.any(force != 0.0)
    m = rep["metrics"]["body_accel_rms"]
    assert m["offline"] is not None and abs(m["relative_difference"]) <= TOLERANCE


def _stop_leaked_recorders(leaked: list[threading.Thread]) -> None:
    """Stop python-can notifiers (and their buses and log writers) running ``leaked`` threads,
    so one leak does not spill into the tests after it."""
    if not leaked:
        return
    for obj in gc.get_objects():
        try:
            notifier = isinstance(obj, can.Notifier)
        except ReferenceError:  # a weak proxy whose object is gone (another library's, from an earlier test)
            continue
        if notifier and any(t in leaked for t in getattr(obj, "_readers", [])):
            obj.stop()
            for listener in obj.listeners:
                listener.stop()
            buses = obj.bus
            for bus in buses if isinstance(buses, (list, tuple)) else [buses]:
                bus.shutdown()


def test_unknown_law_is_one_error_line_and_leaks_nothing(tmp_path, capsys):
    before = set(threading.enumerate())
    rc = main(["run", "--in-process", "--law", "nope", "--duration", "0.1", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error: ") and "nope" in err[0]
    leaked = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    _stop_leaked_recorders(leaked)
    # tools/run.py run_in_process opens the Recorder (bus, Notifier thread, run.log) before
    # EcuNode(...) raises LawError, outside the try/finally that closes it
    assert not leaked, f"a failed run left its recorder running: {leaked}"


def test_report_keeps_the_ecu_operating_mode(skyhook_run):
    """EcuCore.report() has the operating mode (ACTIVE, ...); the run's mode (lockstep) is in
    the scenario. ecu/node.py's report() overwrites the first with the second."""
    _, rep = skyhook_run
    assert rep["scenario"]["mode"] == "lockstep"
    assert "ACTIVE" in rep["ecu"].values(), rep["ecu"]


def test_realtime_mode_reports_timing_structure(tmp_path):
    rep = in_process(tmp_path, "--mode", "realtime", duration=1.0)
    assert rep["scenario"]["mode"] == "realtime"
    assert rep["transport"]["timings_representative"] is False
    assert rep["plant"]["steps"] == 1000  # missed periods are steps too
    for side, keys in (("plant", {"missed", "overruns", "skipped_steps"}), ("ecu", {"missed", "overruns"})):
        loop = rep[side]["loop"]
        assert set(loop) == keys, side
        assert all(isinstance(v, int) and v >= 0 for v in loop.values())
    # every step is a wake-up or a skipped period the plant advanced through (at most the missed ones)
    assert rep["timing"]["plant_lateness"]["count"] + rep["plant"]["loop"]["skipped_steps"] == 1000
    assert rep["plant"]["loop"]["skipped_steps"] <= rep["plant"]["loop"]["missed"]
    timing = rep["timing"]
    assert {"plant_lateness", "ecu_lateness", "ecu_compute"} <= set(timing)
    for name, summary in timing.items():
        assert summary["name"] == name
        assert {"count", "dropped", "min_us", "mean_us", "p50_us", "p99_us", "max_us"} <= set(summary)
        assert summary["count"] > 0
        assert summary["min_us"] <= summary["p50_us"] <= summary["max_us"]
    assert rep["ecu"]["cycles"] > 0


def test_kernel_time_stamp_latencies_use_the_realtime_clock_on_both_ends(secoc_key: str):
    # Nodes configured for socketcan record a second latency against the received frame's time stamp
    # (python-can's socketcan stamps are CLOCK_REALTIME), so their send time is taken from time.time_ns(),
    # never from the monotonic clock. Here the nodes get lent virtual buses, whose messages carry
    # time.time() of the send: the "kernel" figures are then sender-to-receiver on the realtime clock,
    # which must be positive and no longer than the same interval measured on the monotonic clock.
    import uuid

    from hil_suspension.ecu.node import EcuConfig, EcuNode
    from hil_suspension.plant.node import PlantConfig, PlantNode
    from hil_suspension.runtime import BusConfig, StopFlag

    channel = f"kts-{uuid.uuid4().hex[:8]}"
    socketcan = BusConfig("socketcan", "vcan0")
    ecu_bus = can.Bus(interface="virtual", channel=channel)
    plant_bus = can.Bus(interface="virtual", channel=channel)
    # the secured default contract: both nodes of the pair share one key
    ecu = EcuNode(EcuConfig(secoc_key=secoc_key), socketcan, bus=ecu_bus)
    plant = PlantNode(PlantConfig(duration=0.3, secoc_key=secoc_key), socketcan, bus=plant_bus)
    stop, ready = StopFlag(), threading.Event()
    t = threading.Thread(target=lambda: ecu.run(stop, ready=ready.set))
    try:
        with ecu:
            t.start()
            assert ready.wait(30)
            with plant:
                plant.run(StopFlag())
            stop.set()
            t.join(10)
    finally:
        ecu_bus.shutdown()
        plant_bus.shutdown()
    n = plant.core.k
    assert n == 300
    kernel, mono = plant.kernel_latency.samples(), plant.latency.samples()
    assert len(kernel) == len(mono) == n
    # the command's stamp is its send time, before the plant's monotonic receive time
    assert (kernel > 0).all() and np.median(kernel) <= np.median(mono)
    assert ecu.kernel_rx_to_tx.count == n and (ecu.kernel_rx_to_tx.samples() > 0).all()
    assert "plant_sensor_to_command_kernel" in plant.report()["timing"]
    assert "ecu_kernel_rx_to_tx" in ecu.report()["timing"]
    assert plant.guard is not None and ecu.guard is not None  # every frame was signed and verified
    assert not plant.report()["rejected"] and not any(r.startswith("secoc_") for r in ecu.core.rejected)
