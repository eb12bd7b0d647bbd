"""``hil sweep`` end to end on a short run, and a smoke run of ``hil bench offline``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS, QUARTER_CARS
from hil_suspension.cli import main
from hil_suspension.cli.sweep import parse_values
from hil_suspension.dbc.values import ConfigError
from hil_suspension.sim import sweep
from hil_suspension.sim.offline import close_loop, contract_dt

VALUES = [0.0, 2000.0, 5000.0, 14000.0]


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    out = {}
    for model in ("quarter", "half"):
        d = tmp_path_factory.mktemp(model)
        rc = main(["sweep", "--model", model, "--values", ",".join(f"{v:g}" for v in VALUES),
                   "--duration", "2", "--out", str(d), "--no-progress"])
        assert rc == 0
        out[model] = (d, json.loads((d / "sweep_groundhook_c_grd.json").read_text()))
    return out


@pytest.mark.parametrize("model", ["quarter", "half"])
def test_sweep_json_stability_matches_close_loop(sweeps, model):
    d, rep = sweeps[model]
    assert (d / "sweep_groundhook_c_grd.png").stat().st_size > 0
    cars = {"quarter": QUARTER_CARS, "half": HALF_CARS}[model]
    assert rep["values"] == VALUES and set(rep["roads"]) == {"paper", "iso:C"}
    for entry in rep["roads"].values():
        assert set(entry["variants"]) == {"normal", "iwm"}
        for v, data in entry["variants"].items():
            for p in data["points"]:
                st = close_loop(build_model(cars[v]), make_law("groundhook", c_grd=p["value"]), contract_dt()).stability
                assert p["stable"] == st.stable
                assert p["max_real_part"] == pytest.approx(st.max_real_part)
                assert (p["metrics"] is None) == (not st.stable)
            assert data["passive"]["stable"] and data["passive"]["metrics"] is not None
            assert data["unstable_values"] == [p["value"] for p in data["points"] if not p["stable"]]


def test_half_car_unstable_gain_reported(sweeps):
    _, rep = sweeps["half"]
    for entry in rep["roads"].values():
        for data in entry["variants"].values():
            assert 14000.0 in data["unstable_values"]
            assert 2000.0 not in data["unstable_values"]


def test_sweep_physics(sweeps):
    _, rep = sweeps["quarter"]
    iwm = rep["roads"]["paper"]["variants"]["iwm"]
    m = {p["value"]: p["metrics"] for p in iwm["points"]}
    # ground-hook lowers the IWM quarter car's tyre deflection on the paper road ...
    assert m[2000.0]["tire_deflection_rms"] < m[0.0]["tire_deflection_rms"]
    # ... and costs comfort
    assert m[0.0]["body_accel_rms"] < m[2000.0]["body_accel_rms"] < m[5000.0]["body_accel_rms"]
    # c_grd = 0 is the passive car
    assert m[0.0]["body_accel_rms"] == pytest.approx(iwm["passive"]["metrics"]["body_accel_rms"], rel=1e-12)
    # the motor's extra wheel mass worsens passive tyre deflection
    normal = rep["roads"]["paper"]["variants"]["normal"]["passive"]["metrics"]
    assert iwm["passive"]["metrics"]["tire_deflection_rms"] > normal["tire_deflection_rms"]


def test_values_spec():
    assert np.allclose(parse_values("0:8000:41")[[0, 1, -1]], [0.0, 200.0, 8000.0])
    assert parse_values("5").tolist() == [5.0]


@pytest.mark.parametrize("spec", ["1:2", "0:1:0", "a,b", "", "0:1:x"])
def test_bad_values_one_line_error(tmp_path, capsys, spec):
    rc = main(["sweep", "--values", spec, "--duration", "0.1", "--out", str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: --values") and err.count("\n") == 1


def test_sweep_library_takes_typed_values_and_reports_progress():
    bars = []

    class Bar:
        def __init__(self, total):
            self.total, self.done, self.closed = total, 0, False
            bars.append(self)

        def update(self, n):
            self.done += n

        def close(self):
            self.closed = True

    rep = sweep.sweep([0.0, 2000.0], ["paper"], ["iwm", "iwm"], model="half", duration=0.5, progress=Bar)
    assert rep["dt"] == contract_dt() and rep["values"] == [0.0, 2000.0] and rep["variants"] == ["iwm"]
    assert [(b.total, b.done, b.closed) for b in bars] == [(500, 500, True)]
    lines = sweep.summary(rep)
    assert len(lines) == 3 and lines[0].startswith("hil sweep: groundhook c_grd over 2 values")
    # three stable loops (two gains and the passive car), each solved in closed form, and said so
    assert rep["methods"] == {"closed_form": 3} and lines[-1] == "simulated by closed_form (3 loops)"
    assert [p["method"] for p in rep["roads"]["paper"]["variants"]["iwm"]["points"]] == ["closed_form"] * 2
    for kwargs, match in [({"values": []}, "gain values"), ({"values": [1.0], "roads": []}, "roads"),
                          ({"values": [1.0], "variants": []}, "variants"), ({"values": ["x"]}, "must be a number"),
                          ({"values": [1.0], "model": "full"}, "unknown model")]:
        with pytest.raises(ConfigError, match=match):
            sweep.sweep(**kwargs)


def test_bench_offline_smoke(capsys):
    rc = main(["bench", "offline", "--duration", "2", "--batch", "4", "--repeats", "1"])
    out = capsys.readouterr().out
    assert rc == 0
    for field in ("sim.offline", "real-time factor", "solve_ivp", "signal.lsim", "reference simulate_batch",
                  "linear    auto [closed_form]", "nonlinear auto [", "the reference", "body accel RMS vs offline"):
        assert field in out
    assert "PASS" in out or "MISS" in out


def test_bench_offline_json(capsys):
    rc = main(["bench", "offline", "--duration", "1", "--batch", "4", "--repeats", "1", "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and rep["bench"] == "offline"
    assert set(rep["targets"]) == {"offline_rtf", "solve_ivp_ratio", "batch_linear_rtf", "batch_nonlinear_rtf"}
    assert rep["batch"]["methods"]["linear"] == ["closed_form"] and rep["batch"]["agreement"]["linear"] < 1e-9
    assert rep["batch"]["agreement"]["nonlinear"] < 1e-9
    assert rep["agreement"]["body_accel_rms_rel_diff_lsim"] < 0.02
