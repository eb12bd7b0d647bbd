"""``hil run`` as a user sees it: progress and the live view from the nodes' status files, the
response picture, a clean stop on SIGTERM/SIGINT, the fallback note after the checks, and a
node's real error in one line (issue 15)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil_suspension.bench import runner
from hil_suspension.bench.live import LiveLine, Progress, StatusWatcher
from hil_suspension.bench.scenario import RunSettings
from hil_suspension.cli import main
from hil_suspension.dbc import FaultFlag
from hil_suspension.dbc.contract import PLAIN_DBC, packaged_dbc
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.ecu.node import EcuNode
from hil_suspension.plant.config import PlantConfig
from hil_suspension.plant.node import PlantNode
from hil_suspension.runtime import BusConfig, FakeClock, Node, socketcan_available
from hil_suspension.runtime.node import STATUS_INTERVAL_NS

ROOT = Path(__file__).resolve().parents[1]
HIL = str(Path(sys.executable).with_name("hil"))
BUS = BusConfig("virtual", "test-run-ux")
MS = 1_000_000
PLAIN = str(packaged_dbc(PLAIN_DBC))  # no key needed


# -- user laws that fail (found as test_run_ux:Name: tests/ is on sys.path) -----------------------


class RaisingLaw:
    def __call__(self, est):
        raise ZeroDivisionError("my law divided by zero")


class ThreeForces:
    def __call__(self, est):
        return np.zeros(3)


def one_error(capsys, argv: list[str]) -> str:
    """Run ``hil ARGV``: exit status 2, nothing on stdout, exactly one stderr line; that line."""
    rc = main(argv)
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert rc == 2 and captured.out == "" and len(err) == 1, captured.err
    return err[0]


# -- the status hook -----------------------------------------------------------------------------


def test_the_plant_writes_its_status_only_when_due_on_its_clock(tmp_path):
    plant = PlantNode(PlantConfig(dbc=PLAIN, duration=1.0, result=str(tmp_path / "plant.npz")), BUS)
    plant.clock = clock = FakeClock(start_ns=STATUS_INTERVAL_NS * 10 + 3 * MS)
    status = tmp_path / "plant.status.json"
    assert plant.status_file == status
    plant.write_status()  # the loop's first
    first = json.loads(status.read_text())
    assert first["node"] == "plant" and first["slot"] == 10 and first["since_s"] == 0.0 and first["done"] is False
    assert first["step"] == 0 and first["steps"] == 1000 and first["sim_time_s"] == 0.0 and first["duration_s"] == 1.0
    assert set(first["truth"]) >= {"body_vel_front", "body_vel_rear", "wheel_vel_front", "wheel_vel_rear"}
    assert first["lateness_p99_us"] is None and first["rejected"] == 0
    status.unlink()
    clock.advance(STATUS_INTERVAL_NS - 3 * MS - 1)  # 1 ns before the next whole slot
    plant.tick_status()
    assert not status.exists()
    clock.advance(1)  # due at the slot's start, whatever the phase of the first write
    plant.core.advance(np.zeros(2))
    plant.tick_status()
    second = json.loads(status.read_text())
    assert second["slot"] == 11 and second["step"] == 1 and second["sim_time_s"] == pytest.approx(1e-3)
    assert second["since_s"] == pytest.approx(0.247)
    assert not list(tmp_path.glob("*.tmp"))  # written beside, then replaced


def test_the_ecu_status_is_its_latest_cycle(tmp_path):
    ecu = EcuNode(EcuConfig(dbc=PLAIN, result=str(tmp_path / "ecu.npz")), BUS)
    assert ecu.status() == {"cycle": -1, "rejected": 0, "lateness_p99_us": None}
    ecu.rec_force[0] = (120.0, -45.5)
    ecu.rec_est[0] = (0.1, 0.2, 0.3, 0.4)
    ecu.rec_flags[0] = 0
    ecu.n = 1
    ecu.lateness.record(10_000)
    ecu.lateness.record(30_000)
    st = ecu.status()
    assert st["cycle"] == 0 and st["mode"] == "INIT" and st["faults"] == []
    assert st["force_N"] == [120.0, -45.5]
    assert st["estimate"] == {"body_vel_front": 0.1, "body_vel_rear": 0.2, "wheel_vel_front": 0.3, "wheel_vel_rear": 0.4}
    assert st["lateness_p99_us"] == 30.0
    ecu.rec_flags[0] = 0b101
    assert ecu.status()["faults"] == [f.name for f in FaultFlag if f and f & 0b101]


def test_a_status_that_cannot_be_written_stops_the_status_not_the_node(tmp_path):
    plant = PlantNode(PlantConfig(dbc=PLAIN, duration=0.1, result=str(tmp_path / "gone" / "plant.npz")), BUS)
    plant.write_status()
    assert plant.status_file is None and "gone" in plant.status_error


# -- the live view and the progress --------------------------------------------------------------


def plant_status(slot=49, sim=12.3, since=24.6, late=None) -> dict:
    return {"node": "plant", "slot": slot, "since_s": since, "sim_time_s": sim, "duration_s": 30.0,
            "truth": {"body_vel_front": 0.100, "body_vel_rear": -0.200, "wheel_vel_front": 0.5,
                      "wheel_vel_rear": 0.0}, "lateness_p99_us": late, "rejected": 0}


def ecu_status(slot=49, rejected=0) -> dict:
    return {"node": "ECU", "slot": slot, "cycle": 12300, "mode": "ACTIVE", "faults": [],
            "force_N": [123.4, -45.0], "estimate": {"body_vel_front": 0.103, "body_vel_rear": -0.204,
                                                      "wheel_vel_front": 0.51, "wheel_vel_rear": -0.02},
            "lateness_p99_us": 35.2, "rejected": rejected}


def test_the_live_line_reads_as_text_with_units():
    line = LiveLine().line(Progress(plant_status(), ecu_status()))
    assert line == ("t  12.30/30 s  ACTIVE  faults -  F +123/-45 N  "
                    "est-truth body +0.003/-0.004 wheel +0.010/-0.020 m/s  late p99 -/35 us")


def test_the_estimator_error_comes_only_from_statuses_of_one_slot():
    view = LiveLine()
    assert view.estimator_error(Progress(plant_status(slot=7), ecu_status(slot=8))) is None
    assert "est-truth" not in view.line(Progress(plant_status(slot=7), ecu_status(slot=8)))
    assert view.estimator_error(Progress(plant_status(), ecu_status())) == pytest.approx([0.003, -0.004, 0.01, -0.02])
    later = ecu_status(slot=50)
    later["estimate"]["body_vel_front"] = 9.0  # not comparable with the plant's slot 49: the last pair stands
    assert view.estimator_error(Progress(plant_status(), later)) == pytest.approx([0.003, -0.004, 0.01, -0.02])


def test_the_live_line_before_the_nodes_and_with_faults():
    assert LiveLine().line(Progress(None, None)) == "t -  ECU -  late p99 -/- us"
    e = ecu_status(rejected=3)
    e.update(mode="FALLBACK", faults=["TIMEOUT", "WRONG_CRC"])
    line = LiveLine().line(Progress(plant_status(late=41.6), e))
    assert "FALLBACK  faults TIMEOUT|WRONG_CRC" in line and line.endswith("late p99 42/35 us  rejected 3")


def test_progress_is_the_plants_simulated_time_and_its_real_time_factor():
    p = Progress(plant_status(sim=12.3, since=24.6), None)
    assert (p.sim_s, p.total_s, p.real_time_factor) == (12.3, 30.0, 0.5)
    assert Progress(None, None).total_s is None and Progress(None, None).real_time_factor is None


def test_the_watcher_shows_the_final_statuses_and_raises_what_its_callback_hit(tmp_path):
    (tmp_path / "plant.status.json").write_text(json.dumps(plant_status()))
    seen = []
    watcher = StatusWatcher(tmp_path, seen.append, interval_s=3600.0).start()
    watcher.close()
    assert seen == [Progress(plant_status(), None)]

    def broken(progress):
        raise RuntimeError("the terminal went away")

    watcher = StatusWatcher(tmp_path, broken, interval_s=3600.0).start()
    with pytest.raises(RuntimeError, match="terminal"):
        watcher.close()


# -- the real error in one line -------------------------------------------------------------------


@pytest.mark.parametrize("law, says", [
    ("test_run_ux:RaisingLaw", "error: ECU: control law 'test_run_ux:RaisingLaw' failed at cycle 0: "
                               "ZeroDivisionError: my law divided by zero"),
    ("test_run_ux:ThreeForces", "error: ECU: control law 'test_run_ux:ThreeForces' returned 3 values, "
                                "expected 2 (front and rear force, N)"),
])
def test_a_law_failing_at_its_first_cycle_is_the_error(law, says, tmp_path, capsys):
    assert one_error(capsys, ["run", "--in-process", "--duration", "1", "--law", law,
                              "--out", str(tmp_path)]) == says
    rep = json.loads(str(np.load(tmp_path / "plant.npz")["report"]))
    assert rep["steps"] == 0 and rep["metrics"] == {}  # no metrics computed on zero steps


def test_a_plant_failing_at_its_first_step_is_the_error(tmp_path, capsys, monkeypatch):
    def broken(self, bus, k):
        raise ValueError("the accelerometer model broke")

    monkeypatch.setattr(PlantNode, "_send_step", broken)
    assert one_error(capsys, ["run", "--in-process", "--duration", "1", "--out", str(tmp_path)]) == (
        "error: plant: ValueError: the accelerometer model broke")
    rep = json.loads(str(np.load(tmp_path / "plant.npz")["report"]))
    assert rep["steps"] == 0 and rep["metrics"] == {}


def test_a_nan_bias_is_refused_before_anything_runs(tmp_path, capsys):
    line = one_error(capsys, ["run", "--in-process", "--bias-mg", "nan", "--out", str(tmp_path / "out")])
    assert line.startswith("error: ") and line.endswith("bias_mg must be a finite number of mg, got nan"), line
    assert not (tmp_path / "out").exists()


def test_a_dbc_scale_of_zero_is_refused_naming_the_signal(tmp_path, capsys):
    dbc = tmp_path / "zero.dbc"
    text = (ROOT / "dbc" / "suspension.dbc").read_text()
    dbc.write_text(text.replace("SG_ FORCE_F : 16|16@1- (0.5,0)", "SG_ FORCE_F : 16|16@1- (0,0)"))
    line = one_error(capsys, ["run", "--dbc", str(dbc), "--duration", "1", "--out", str(tmp_path / "out")])
    assert line == (f"error: DBC {dbc}: signal FORCE_F of ACT_CMD has a scale of 0, so no value can be sent in it; "
                    "give it its resolution (the factor in (factor,offset))")


def test_a_node_process_failure_is_the_line_it_printed(tmp_path):
    out = tmp_path / "ecu.stderr"
    out.write_text("some warning\nhil ecu: error: control law 'x:Y' returned 3 values, expected 2\n")
    assert str(runner.node_failure("ECU", 2, out)) == "ECU: control law 'x:Y' returned 3 values, expected 2"
    out.write_text("error: hil ecu: control law 'skyhook' has no gain 'k'; its gains: c_sky\n")  # runtime.cli's form
    assert str(runner.node_failure("ECU", 2, out)) == "ECU: control law 'skyhook' has no gain 'k'; its gains: c_sky"
    out.write_text("Traceback (most recent call last):\n  File ...\nZeroDivisionError: float division by zero\n")
    assert str(runner.node_failure("plant", 1, out)) == "plant: ZeroDivisionError: float division by zero"
    out.write_text("")
    assert str(runner.node_failure("plant", -9, out)) == f"plant process exited with status -9 (no output; see {out})"


def test_a_failing_shutdown_does_not_replace_the_error_that_ended_the_block():
    class Failing(Node):
        def _shutdown(self):
            raise ValueError("signal of 0 samples")

    with pytest.raises(KeyError, match="the real cause") as info:
        with Failing():
            raise KeyError("the real cause")
    assert "signal of 0 samples" in " ".join(info.value.__notes__)
    with pytest.raises(ValueError, match="signal of 0 samples"):  # alone, it is the error
        with Failing():
            pass


# -- the fallback note ----------------------------------------------------------------------------


@pytest.mark.skipif(socketcan_available("vcan0")[0], reason="this host has vcan0: no fallback, no note")
def test_a_bad_value_without_vcan_is_one_line_with_no_note_before_it(tmp_path, capsys):
    line = one_error(capsys, ["run", "--dbc", str(tmp_path / "none.dbc"), "--out", str(tmp_path / "out")])
    assert line.startswith("error: ") and "none.dbc" in line


@pytest.mark.skipif(socketcan_available("vcan0")[0], reason="this host has vcan0: no fallback, no note")
def test_the_fallback_note_is_short_and_kept_for_later():
    notes: list[str] = []
    bus, in_process = runner.choose_bus(RunSettings(), notes)
    assert in_process and bus.interface == "virtual"
    assert len(notes) == 1 and notes[0].startswith("note: ") and notes[0].endswith("; running in-process")
    assert len(notes[0]) <= 125, notes[0]


# -- whole runs -----------------------------------------------------------------------------------


def test_live_run_shows_live_lines_and_writes_the_picture(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([HIL, "run", "--live", "--interface", "virtual", "--duration", "1", "--out", str(out)],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    live = [line for line in proc.stderr.splitlines() if line.startswith("t ")]
    assert live and live[-1].startswith("t   1.00/1 s  ACTIVE  faults -  F "), proc.stderr
    assert all(line.endswith(" us") for line in live)
    # before the ECU's first cycle its status has no mode yet ("ECU -", a slow host's first lines);
    # from its first line with a mode on, every line has the forces
    first = next(i for i, line in enumerate(live) if " N  " in line)
    assert all("  ECU -  " in line for line in live[:first]), proc.stderr
    assert all(" N  " in line for line in live[first:]), proc.stderr
    assert any("est-truth body " in line and " m/s" in line for line in live)
    assert f"  response plot: {out / 'response.png'}" in proc.stdout.splitlines()
    assert (out / "response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "  run.log stamps: simulated time (lock-step)" in proc.stdout.splitlines()
    assert json.loads((out / "report.json").read_text())["png"] == str(out / "response.png")
    assert json.loads((out / "ecu.status.json").read_text())["done"] is True


def test_no_png_writes_no_picture_and_no_progress_off_a_terminal(tmp_path, capsys):
    assert main(["run", "--in-process", "--duration", "0.5", "--no-png", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""  # no progress bar: stderr is not a terminal
    assert "response plot" not in captured.out and not (tmp_path / "response.png").exists()
    # 0.5 s is inside the estimator's settle time: said so, not an empty table
    assert "  estimator error: not measured (the run is not longer than the estimator's 10 s settle time)" in \
        captured.out.splitlines()
    assert json.loads((tmp_path / "report.json").read_text())["png"] is None


def _wait_for_progress(proc: subprocess.Popen, status: Path, steps: int) -> None:
    """Until the plant's status shows ``steps`` steps (the run has made progress), however long
    that takes on a busy machine; fails only when the run ends first."""
    while True:
        assert proc.poll() is None, proc.communicate()
        try:
            if json.loads(status.read_text())["step"] >= steps:
                return
        except (OSError, ValueError, KeyError):
            pass
        time.sleep(0.05)


@pytest.mark.parametrize("sig, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_stops_the_run_cleanly_with_the_report_of_what_ran(sig, status, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([HIL, "run", "--interface", "virtual", "--duration", "30", "--no-png", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    try:
        _wait_for_progress(proc, out / "plant.status.json", 300)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == status, stderr
    name = sig.name
    rep = json.loads((out / "report.json").read_text())
    ran = rep["stopped"]["after_s"]
    assert rep["stopped"] == {"reason": name, "after_s": ran, "of_s": 30.0} and 0.3 <= ran < 30.0
    assert stderr.splitlines()[-1] == f"hil run: stopped by {name} after {ran:.1f} s of 30 s"
    lines = stdout.splitlines()
    assert lines[1] == f"  STOPPED EARLY: stopped by {name} after {ran:.1f} s of 30 s; the report covers what ran"
    assert rep["plant"]["steps"] == round(ran * 1000) and rep["metrics"]["body_accel_rms"]["can"] > 0
    log = (out / "run.log").read_text()
    assert log.endswith("\n") and len(log.splitlines()) == rep["recorder"]["frames"] > 0  # intact to its last line
