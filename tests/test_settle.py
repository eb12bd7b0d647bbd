"""The settle time (issue 14): the loop's and the offline twin's metrics leave out the same start.

Both are :func:`plant.metrics.vehicle_metrics` over the samples ``k >= round(settle / dt)`` of
outputs indexed alike; the Wk filter runs over the whole signal, only its RMS window starts at
the settle time. ``hil run --settle`` / ``run.settle`` sets it (default 10 s: the estimator's
start-up), the report says what the metrics are over.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_suspension.bench.report import ESTIMATOR_SETTLE_S
from hil_suspension.bench.runner import execute
from hil_suspension.bench.scenario import Scenario, ScenarioError
from hil_suspension.dbc.values import ConfigError
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.config import DEFAULT_SETTLE_S, PlantConfig
from hil_suspension.plant.core import PlantCore
from hil_suspension.plant.metrics import metrics_settle, rms, vehicle_metrics
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road, wheel_delays
from hil_suspension.plant.weighting import wk_filter, wk_rms
from hil_suspension.sim.offline import run_offline
from test_bench_cli import one_error  # exit 2, nothing on stdout, one stderr line

pytestmark = [pytest.mark.usefixtures("no_leaked_threads"), pytest.mark.timeout(120)]

DT = 1e-3
IWM = HALF_CARS["iwm"]


# ---------------------------------------------------------------------------------------------
# the same samples, for the plant (the loop) and the twin


def test_metrics_start_exactly_at_the_settle_sample():
    n, k0 = 1000, 300  # settle 0.3 s at 1 ms: samples 300.. only
    model = build_model(IWM)
    outs = {}
    for name in ("body_accel", "pitch_accel", *(f"{q}_{c}" for q in ("body_accel", "tire_deflection", "tire_load",
                                                                      "susp_deflection") for c in model.corners)):
        x = np.full(n, 100.0)
        x[k0:] = 1.0  # a window one sample early or late would not give exactly 1
        outs[name] = x
    m = vehicle_metrics(outs, model.corners, model.static_loads, DT, settle=0.3)
    assert m["body_accel_rms"] == m["susp_travel_rms_front"] == m["tire_deflection_rms_rear"] == 1.0
    assert m["dynamic_tire_load_ratio_front"] == 1.0 / model.static_loads[0]


def test_wk_metrics_filter_the_whole_signal_and_window_its_rms():
    road = make_road("paper", speed=20.0, seed=3)
    run = run_offline(IWM, make_law("passive"), road, 3.0, DT, settle=1.5)
    acc = run.result.outputs["body_accel_front"]
    k0 = 1500
    assert run.metrics["body_accel_wk_rms_front"] == rms(wk_filter(acc, 1 / DT)[k0:])
    assert run.metrics["body_accel_wk_rms_front"] == pytest.approx(wk_rms(acc, 1 / DT, settle=1.5), rel=1e-12)
    # not the filter restarted at the settle time (what the metrics did before)
    restarted = rms(wk_filter(acc[k0:], 1 / DT))
    assert abs(run.metrics["body_accel_wk_rms_front"] / restarted - 1) > 1e-3
    assert run.metrics["body_accel_rms_front"] == rms(acc[k0:])


def test_plant_core_and_offline_twin_use_the_same_steps():
    """The passive law needs no estimate: the plant stepped with zero force is the twin, sample
    for sample, so with the same settle time their metrics are equal (an index off by one is not)."""
    road = make_road("paper", speed=20.0, seed=1)
    n, settle = 2000, 0.7
    core = PlantCore(IWM, road.profiles(DT, n, wheel_delays(IWM.wheelbase, road.speed)), DT, Actuator(None, 0.0))
    while not core.done:
        core.advance(np.zeros(2))
    twin = run_offline(IWM, make_law("passive"), road, n * DT, DT, Actuator(None, 0.0), settle=settle)
    loop = core.metrics(settle)
    assert set(loop) == set(twin.metrics)
    for key, value in loop.items():
        assert value == pytest.approx(twin.metrics[key], rel=1e-9), key
    shifted = vehicle_metrics(core.outputs(), core.model.corners, core.model.static_loads, DT, settle + DT)
    assert abs(shifted["susp_travel_rms_front"] / twin.metrics["susp_travel_rms_front"] - 1) > 1e-6


def test_a_settle_time_that_leaves_no_sample_is_refused_and_a_short_run_covers_all():
    model = build_model(IWM)
    outs = {name: np.ones(100) for name in ("body_accel", "pitch_accel", *(
        f"{q}_{c}" for q in ("body_accel", "tire_deflection", "tire_load", "susp_deflection") for c in model.corners))}
    with pytest.raises(ConfigError, match=r"^settle must be shorter than the run \(0.1 s\) for its metrics to have a "
                                          r"sample, got 0.1 s$"):
        vehicle_metrics(outs, model.corners, model.static_loads, DT, settle=0.1)
    assert metrics_settle(10.0, 12000, DT) == 10.0
    assert metrics_settle(10.0, 10000, DT) == 0.0  # not longer than the settle time: the whole run
    assert PlantConfig().settle_s() == DEFAULT_SETTLE_S == ESTIMATOR_SETTLE_S == 10.0
    assert PlantConfig(settle=2.5, duration=3.0).settle_s() == 2.5


# ---------------------------------------------------------------------------------------------
# the flag, the key, their checks


def test_settle_flag_is_checked_naming_it(capsys):
    assert one_error(capsys, ["run", "--settle", "12", "--duration", "12"]) == (
        "error: --settle: settle must be less than the duration (12 s, --duration): the metrics are over the "
        "time after it, got 12 s")
    assert one_error(capsys, ["run", "--settle", "40"]) == (
        "error: --settle: settle must be less than the duration (30 s): the metrics are over the time after it, "
        "got 40 s")
    assert one_error(capsys, ["run", "--settle", "-1"]) == "error: --settle: settle must be >= 0 s, got -1.0"
    assert one_error(capsys, ["run", "--settle", "nan"]) == (
        "error: --settle: settle must be a finite number of s, got nan")


def test_settle_key_of_a_scenario_file(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("duration = 5.0\n[run]\nsettle = 5.0\n")
    with pytest.raises(ScenarioError) as exc:
        Scenario.load(path)
    assert str(exc.value) == (f"{path}: run.settle: settle must be less than the duration (5 s, {path}: duration): "
                              f"the metrics are over the time after it, got 5 s")
    path.write_text("[run]\nsettle = 4.0\nduration = 6.0\n")
    assert Scenario.load(path).plant.settle == 4.0
    assert Scenario().plant.settle is None and Scenario().with_keys(settle=2).plant.settle == 2.0
    assert "--settle=2.0" in Scenario().with_keys(settle=2).to_argv()


def test_hil_plant_refuses_a_settle_not_shorter_than_its_duration(capsys):
    from hil_suspension.plant.__main__ import main as plant_main

    assert plant_main(["--settle", "3", "--duration", "2"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["error: hil plant: settle must be less than the duration (2 s): the metrics are over the time "
                   "after it, got 3 s"]


# ---------------------------------------------------------------------------------------------
# the case: ground-hook with 5 mg of accelerometer bias, over CAN beside the twin


def _groundhook_bias_run(tmp_path, duration: float, settle: float | None):
    # the estimator of issue 14 (its start-up is what the settle time leaves out): today's, pinned (the
    # ECU's default, learnt from the velocity model, starts up differently: whole run -2.7 %, after 6 s
    # -0.01 % in front suspension travel; the settle time then has less to remove)
    today = {"road_model": "displacement", "road_adapt_every": 0, "model_psd": 1e-6, "fade": 0.0}
    data = {"law": {"name": "groundhook", "gains": {"c_grd": 5000.0}}, "sensors": {"bias_mg": 5.0, "height": False},
            "ecu": today,
            "run": {"duration": duration, **({"settle": settle} if settle is not None else {})}}
    scenario = Scenario.from_dict(data).with_values(in_process=True, out=str(tmp_path / "run"))
    return execute(scenario)


def test_groundhook_with_bias_compares_like_with_like_after_the_settle_time(tmp_path):
    duration, settle = 8.0, 6.0
    report = _groundhook_bias_run(tmp_path, duration, settle)
    rep = report.to_dict()
    assert rep["metrics_settle_s"] == report.metrics_settle_s == settle and rep["settle_s"] == settle
    assert rep["estimator"]["error"]["settle_s"] == settle  # one settle time for both
    text = report.format().splitlines()
    assert text[2] == "  metrics over t >= 6 s              unit        over CAN  offline ideal     diff"
    assert json.loads((tmp_path / "run" / "report.json").read_text())["metrics_settle_s"] == settle

    # over CAN: the plant's metrics of its own records from the same step; offline: the twin's
    plant = np.load(tmp_path / "run" / "plant.npz")
    outs = {k[4:]: plant[k] for k in plant.files if k.startswith("out_")}
    model = build_model(IWM)
    road = make_road("paper", speed=20.0, seed=0)
    steps = rep["plant"]["steps"]
    assert steps == 8000
    for s in (settle, 0.0):
        loop = vehicle_metrics(outs, model.corners, model.static_loads, DT, s)
        twin = run_offline(IWM, make_law("groundhook", c_grd=5000.0), road, steps * DT, DT,
                           Actuator(None, 0.0), settle=s).metrics
        if s == settle:
            assert loop == report.metrics and twin == report.offline_metrics
        else:
            whole = {k: loop[k] / twin[k] - 1 for k in loop}
    after = {k: v["relative_difference"] for k, v in rep["metrics"].items()}
    for corner in ("front", "rear"):
        key = f"susp_travel_rms_{corner}"
        # measured: front +19.7 % over the whole run, +11.6 % after 6 s; rear +14.0 %, +7.3 %
        assert whole[key] > 1.5 * abs(after[key]), (key, whole[key], after[key])
    assert max(abs(v) for v in after.values()) < max(abs(v) for v in whole.values())


def test_a_run_not_longer_than_the_default_settle_has_metrics_over_all_of_it_and_says_so(tmp_path):
    report = _groundhook_bias_run(tmp_path, 0.3, None)
    rep = report.to_dict()
    assert rep["metrics_settle_s"] == 0.0 and rep["settle_s"] == DEFAULT_SETTLE_S
    assert report.metrics["body_accel_rms"] > 0
    text = report.format().splitlines()
    assert text[2].startswith("  metrics over t >= 0 s ")
    assert text[3] == ("  (the run is not longer than the 10 s settle time: the metrics include the estimator's "
                       "start-up; --settle sets it)")
    assert rep["estimator"]["error"] == {"matched": 0, "settle_s": DEFAULT_SETTLE_S}
