"""``Bench`` from Python: the same numbers as ``hil run --json``, named views, every source of a scenario."""

from __future__ import annotations

import contextlib
import io
import json
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road
from hil_suspension import Bench, RunReport, Scenario
from hil_suspension.bench.api import BenchError
from hil_suspension.dbc.errors import HilError
from hil_suspension.cli import main
from hil_suspension.sim.offline import run_offline

pytestmark = pytest.mark.timeout(60)

DURATION = 1.0
#: report sections that depend on the machine or on the run's random channel name
VOLATILE = ("timing", "transport", "log", "rt", "png")  # png: hil run draws its folder's picture, Bench only if asked


@pytest.fixture(scope="module")
def cli_and_bench(tmp_path_factory) -> tuple[dict, RunReport]:
    out = tmp_path_factory.mktemp("cli")
    cli_out = out / "cli"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["run", "paper-iwm-groundhook", "--in-process", "--duration", str(DURATION),
                     "--out", str(cli_out), "--json"]) == 0
    printed = json.loads(buf.getvalue())
    report = Bench("paper-iwm-groundhook", bus="inprocess", out=out / "bench", duration=DURATION).run()
    return printed, report


def test_bench_gives_the_numbers_of_hil_run_json(cli_and_bench):
    printed, report = cli_and_bench
    data = report.to_dict()
    assert set(data) == set(printed)
    for key in set(data) - set(VOLATILE):
        if key in ("secoc", "diag"):  # each run makes its own key and fault memory in its own folder
            where = "key_file" if key == "secoc" else "memory_file"
            assert {**data[key], where: None} == {**printed[key], where: None}
            continue
        assert data[key] == printed[key], key  # lock-step: bit for bit
    assert set(data["timing"]) == set(printed["timing"])
    assert printed["png"].endswith("response.png") and data["png"] is None
    # and the object is what this run wrote
    assert data == json.loads((report.out_dir / "report.json").read_text())


def test_report_attributes_are_views_of_the_report(cli_and_bench):
    _, report = cli_and_bench
    data = report.to_dict()
    assert report.tire_deflection_rms_front == data["metrics"]["tire_deflection_rms_front"]["can"]
    assert report.body_accel_rms == data["metrics"]["body_accel_rms"]["can"]
    assert report.metrics == {k: v["can"] for k, v in data["metrics"].items()}
    assert report.offline_metrics["body_accel_rms"] == data["metrics"]["body_accel_rms"]["offline"]
    assert report.estimator_error == data["estimator"]["error"]
    assert report.timing == data["timing"] and report.faults == (data.get("faults") or [])
    assert report.in_process is True and report.scenario["law"]["c_grd"] == 5000.0
    assert report.log_path == report.out_dir / "run.log" and report.log_path.stat().st_size > 0
    with pytest.raises(AttributeError, match="tire_deflection_rms_front"):
        report.tire_deflection_rms  # quarter-car name: not a half-car metric
    report.to_dict()["metrics"].clear()  # a copy
    assert report.metrics


def test_scenario_from_file_dict_and_keywords_agree(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[law]\nname = "groundhook"\ngains = { c_grd = 4000 }\n[road]\nspec = "iso:C"\n')
    as_dict = {"law": {"name": "groundhook", "gains": {"c_grd": 4000}}, "road": {"spec": "iso:C"}}
    def configs(bench):
        s = bench.resolved()
        return s.plant, s.ecu, s.run

    from_file = configs(Bench(path, out=tmp_path))
    assert configs(Bench(as_dict, out=tmp_path)) == from_file
    assert configs(Bench(out=tmp_path, law="groundhook", gain={"c_grd": 4000}, road="iso:C")) == from_file
    assert configs(Bench(Scenario.from_file(path), out=tmp_path)) == from_file
    assert from_file[1].gains == {"c_grd": 4000.0} and from_file[0].road == "iso:C"
    # keywords on top of the file; repeatable options add, the later gain wins
    s = Bench(path, out=tmp_path, duration=2.0, law={"gains": {"c_grd": 3000}}).resolved()
    assert s.plant.duration == 2.0 and s.ecu.law == "groundhook" and s.ecu.gains == {"c_grd": 3000.0}
    with pytest.raises(ValueError, match="unknown keys"):
        Bench(path, durations=2.0)
    with pytest.raises(ValueError, match="must be > 0 s"):
        Bench(path, ecu={"road_tau": -1})


def test_bench_bus_choice_sets_the_transport(tmp_path):
    s = {"bus": {"interface": "socketcan", "channel": "vcan3"}}
    run = Bench(s, bus="inprocess", out=tmp_path).resolved().run
    assert run.in_process and run.interface is None and run.channel is None
    run = Bench(s, bus="vcan", out=tmp_path).resolved().run
    assert not run.in_process and (run.interface, run.channel) == ("socketcan", "vcan3")
    assert Bench(bus="vcan", out=tmp_path).resolved().run.channel == "vcan0"
    assert Path(Bench().resolved().run.out).name.startswith("hil-bench-")
    with pytest.raises(BenchError, match=r"unknown bus 'can0'; choose from \['inprocess', 'vcan', 'vm'\]"):
        Bench(bus="can0")


def test_vm_bus_runs_hil_run_inside_hil_vm_and_reads_its_report(tmp_path, monkeypatch):
    from hil_suspension.bench import vm

    calls = []
    fake = {"metrics": {"body_accel_rms": {"can": 1.0, "offline": 1.0, "relative_difference": 0.0}},
            "log": str(tmp_path / "run.log")}

    def fake_run_in_vm(command, interfaces, workdir=None, **kwargs):
        calls.append((command, interfaces, workdir))
        out = Path(command[command.index("--out") + 1])
        (out / "report.json").write_text(json.dumps(fake))
        (workdir / "out" / "vm").mkdir(parents=True)  # the guest script's scratch folder
        return 0

    monkeypatch.setattr(vm, "run_in_vm", fake_run_in_vm)
    report = Bench("paper-iwm-skyhook", bus="vm", out=tmp_path, duration=2.0).run()
    ((command, interfaces, workdir),) = calls
    assert command[:2] == [str(Path(sys.executable).with_name("hil")), "run"]
    assert command[-3:] == ["--json", "--out", str(tmp_path.resolve())]
    for flag in ("--law=skyhook", "--gain=c_sky=2500.0", "--duration=2.0", "--interface=socketcan",
                 "--channel=vcan0"):
        assert flag in command
    assert "--in-process" not in command
    assert interfaces == ["vcan0"] and workdir == tmp_path.resolve()  # the run folder is writable in the VM
    assert not (tmp_path / "out").exists()
    assert report.body_accel_rms == 1.0

    monkeypatch.setattr(vm, "run_in_vm", lambda *a, **kw: 3)
    with pytest.raises(BenchError, match="exited with status 3"):
        Bench(bus="vm", out=tmp_path / "b").run()


def test_vehicle_values_reach_the_plant_and_the_offline_twin(tmp_path):
    # passive: no force, so the plant over CAN and its twin must agree to rounding
    ms = 1500.0
    rep = Bench(bus="inprocess", out=tmp_path, duration=DURATION, law="passive",
                vehicle={"variant": "iwm", "ms": ms}).run()
    road = make_road("paper", speed=20.0, seed=0)
    off = run_offline(replace(HALF_CARS["iwm"], ms=ms), make_law("passive"), road, DURATION, 1e-3, Actuator(None, 0.0))
    base = run_offline(HALF_CARS["iwm"], make_law("passive"), road, DURATION, 1e-3, Actuator(None, 0.0))
    for key in ("body_accel_rms", "tire_deflection_rms_front", "susp_travel_rms_rear"):
        assert rep.offline_metrics[key] == pytest.approx(off.metrics[key], rel=1e-12), key
        assert rep.metrics[key] == pytest.approx(off.metrics[key], rel=1e-6), key
    assert abs(off.metrics["body_accel_rms"] / base.metrics["body_accel_rms"] - 1) > 0.03  # the change shows


def test_report_from_a_folder_without_report_is_a_clear_error(tmp_path):
    with pytest.raises(HilError, match="no report at"):
        RunReport.from_out(tmp_path)
