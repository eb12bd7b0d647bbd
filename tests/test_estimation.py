"""``hil estimate`` (hil_suspension.sim.estimation): the bus effects on a synthetic reading stream,
one case's numbers recomputed by an independent loop, determinism over processes, the command
line's one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_suspension.cli import main
from hil_suspension.dbc import Contract
from hil_suspension.ecu.estimator import CHANNELS, QUANTITIES, Estimator
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.core import TRUTH, PlantCore
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road, wheel_delays
from hil_suspension.plant.sensors import SensorConfig
from hil_suspension.sim import estimation as est_mod
from hil_suspension.sim.estimation import (Case, Effect, EstimationError, Settings, apply_effects, delivery,
                                           parse_effects, run_case, run_cases)

pytestmark = pytest.mark.timeout(120)

N = 20000


# ------------------------------------------------------------------------------------------------
# effects on a synthetic stream


def test_no_effect_delivers_every_reading_at_once():
    d = delivery(100, Effect())
    assert d.source.tolist() == list(range(100)) and d.use.all() and not d.repeated.any()


def test_drop30_loses_about_30_percent_and_predicts_only_there():
    d = delivery(N, Effect("drop30", drop=0.3), seed=4)
    lost = d.source < 0
    assert abs(lost.mean() - 0.3) < 0.015
    assert np.array_equal(d.use, ~lost)
    assert np.array_equal(d.source[~lost], np.flatnonzero(~lost))  # a kept reading comes at its own step
    again = delivery(N, Effect("drop30", drop=0.3), seed=4)
    assert np.array_equal(again.source, d.source)  # seeded


def test_fixed_delay_delivers_the_reading_of_k_minus_n():
    d = delivery(50, parse_effects("delay3")[0])
    assert d.source[:3].tolist() == [-1, -1, -1] and not d.use[:3].any()
    assert d.source[3:].tolist() == list(range(47)) and d.use[3:].all()


def test_random_delay_as_current_is_within_its_range_newest_first_and_never_twice():
    (e,) = parse_effects("delay1-5-as-current")
    assert e.delay == (1, 5) and e.as_current and not e.stamped
    d = delivery(N, e, seed=2)
    assert d.applied is None
    k = np.flatnonzero(d.source >= 0)
    lag = k - d.source[k]
    assert lag.min() >= 1 and lag.max() <= 5 and set(lag.tolist()) == {1, 2, 3, 4, 5}
    assert np.all(np.diff(d.source[k]) > 0)  # an older reading after a newer one is discarded
    assert 0.5 < len(k) / N < 1.0  # some steps get nothing (or only a stale reading)


def test_stamped_delay_applies_every_sent_reading_once_at_its_arrival():
    stamped, current = parse_effects("delay1-5,delay1-5-as-current")
    assert stamped.stamped and not stamped.as_current and stamped.name == "delay1-5"
    d, c = delivery(N, stamped, seed=2), delivery(N, current, seed=2)
    pairs = [(k, j) for k, js in enumerate(d.applied) for j in js]
    samples = [j for _, j in pairs]
    assert len(set(samples)) == len(samples) > 0.99 * (N - 5)  # each once; only the last steps' are still in flight
    lag = np.array([k - j for k, j in pairs])
    assert lag.min() == 1 and lag.max() == 5
    assert all(list(js) == sorted(js) for js in d.applied)  # oldest first
    assert np.array_equal(d.use, np.array([bool(js) for js in d.applied]))
    assert not any(d.current(k) for k in range(N))  # at least one step late: every cycle predicts only
    got = c.source >= 0
    assert np.array_equal(c.source[got], d.source[got])  # the same arrivals; as-current keeps the newest only
    assert all(c.source[k] in d.applied[k] for k in np.flatnonzero(got))
    assert c.use.sum() < d.use.sum()  # as-current discards the ones older than a reading already used


@pytest.mark.parametrize("spec", ["delay3", "delay1-5"])
def test_late_readings_give_the_on_time_estimate_once_all_are_in(spec):
    """The harness's stamped delay through Estimator.update_late: once every reading has arrived, the
    filter is the on-time one (the same state; with a constant delay, in sequence, also the same
    per-channel NIS sums; out of sequence a reading's NIS is against a prior that lacks the earlier
    readings still in flight); used as current readings instead, the same arrivals give another estimate."""
    dt, n, tail = 1e-3, 600, 5
    params = HALF_CARS["iwm"]
    road = make_road("paper", speed=20.0, seed=0)
    plant = PlantCore(params, road.profiles(dt, n + tail, wheel_delays(params.wheelbase, 20.0)), dt,
                      sensors=SensorConfig(seed=1))
    lsb, lo, hi = est_mod._wire_limits()
    forces = np.zeros((n + tail, 2))  # open loop: no force, so every filter sees the same plant
    readings = np.zeros((n + tail, 4))
    for k in range(n + tail):
        readings[k] = est_mod.wire(plant.sense(), lsb, lo, hi)
        plant.advance(forces[k])
    on_time, late, as_current = Estimator(dt=dt), Estimator(dt=dt), Estimator(dt=dt)
    stamped, current = parse_effects(f"{spec},{spec}-as-current")
    d, c = delivery(n + tail, stamped, seed=3), delivery(n + tail, current, seed=3)
    sent = [tuple(j for j in js if j < n) for js in d.applied]  # the readings after step n are never sent
    d = est_mod.Delivery(d.source, d.repeated, d.use, tuple(sent))
    assert sorted(j for js in sent for j in js) == list(range(n))  # all in by the last step
    for k in range(n + tail):
        if k < n:
            on_time.update(readings[k], forces[k - 1] if k else np.zeros(2))
        est_mod.deliver(late, d, k, readings, forces)
        est_mod.deliver(as_current, c, k, readings, forces)
        for e in (on_time, late, as_current):
            e.predict(forces[k])
    assert late.late_applied == n and late.late_rejected == 0
    scale = np.abs(on_time.x).max()
    np.testing.assert_allclose(late.x, on_time.x, rtol=0, atol=1e-9 * scale)
    late_sums, on_time_sums = late.channels.sums(), on_time.channels.sums()
    np.testing.assert_array_equal(late_sums[0], on_time_sums[0])  # every reading's NIS kept once
    if spec == "delay3":
        np.testing.assert_allclose(late_sums[1], on_time_sums[1], rtol=1e-9)
    assert np.abs(as_current.x - on_time.x).max() > 1e3 * np.abs(late.x - on_time.x).max()


@pytest.mark.parametrize("applied", [False, True])
def test_repeat_is_the_previous_delivery_again_rejected_or_applied(applied):
    effects = parse_effects("repeat")
    assert [e.name for e in effects] == ["repeat30-rejected", "repeat30-applied"]
    e = effects[int(applied)]
    d = delivery(N, e, seed=7)
    r = np.flatnonzero(d.repeated)
    assert abs(len(r) / N - 0.3) < 0.015
    assert np.all(d.source[r] == d.source[r - 1])  # the previous delivery once more
    assert np.array_equal(d.use, d.source >= 0) if applied else np.array_equal(d.use, ~d.repeated)


def test_apply_effects_on_a_synthetic_stream():
    readings = np.arange(12, dtype=float)[:, None] * [1.0, 10.0, 100.0, 1000.0]
    out, use = apply_effects(readings, parse_effects("delay2")[0])
    assert np.isnan(out[:2]).all() and not use[:2].any()
    np.testing.assert_array_equal(out[2:], readings[:10])
    out, use = apply_effects(readings, Effect("drop50", drop=0.5), seed=1)
    d = delivery(12, Effect("drop50", drop=0.5), seed=1)
    np.testing.assert_array_equal(out[use], readings[d.source[use]])
    assert np.isnan(out[~use]).all()


@pytest.mark.parametrize("spec, message", [
    ("drop", "unknown effect 'drop'; expected none, drop<percent>"),
    ("drop100", "effect 'drop100': the percentage must be above 0 and below 100, got 100"),
    ("delay5-1", "effect 'delay5-1': the delay range 5-1 runs from high to low; give 1-5"),
    ("", "effects: expected at least one of none"),
])
def test_bad_effects_name_the_spec(spec, message):
    with pytest.raises(EstimationError) as info:
        parse_effects(spec)
    assert str(info.value).startswith(message)


def test_error_and_nis_limits_with_and_without_effects():
    assert (Effect().error_limit, Effect().nis_tolerance) == (0.10, 0.10)
    e = parse_effects("drop30")[0]
    assert (e.error_limit, e.nis_tolerance) == (0.15, 0.20)


# ------------------------------------------------------------------------------------------------
# one case recomputed by an independent loop


SETTINGS = Settings(duration=2.0, settle=1.0, keep_arrays=True)


def _mini_loop(road_spec: str, law_name: str, gains: dict, use: np.ndarray | None = None):
    """The test_estimator pattern, written again: plant, estimator, law; DBC-rounded readings."""
    dt = 1e-3
    n, k0 = 2000, 1000
    contract = Contract.load()
    lsb = np.array([contract.signal_resolution(s) for s in ("BODY_ACC_F", "BODY_ACC_R", "WHEEL_ACC_F", "WHEEL_ACC_R")])
    params = HALF_CARS["iwm"]
    road = make_road(road_spec, speed=20.0, seed=0)
    plant = PlantCore(params, road.profiles(dt, n, wheel_delays(params.wheelbase, 20.0)), dt,
                      sensors=SensorConfig(seed=1))
    est = Estimator(dt=dt)
    law = make_law(law_name, **gains)
    m = est.model
    pad = np.zeros((2, est.kf.x.shape[0] - m.A.shape[0]))
    rows = {"body_vel": m.C_body_vel, "wheel_vel": m.C_wheel_vel, "tire_deflection": m.C_tire,
            "susp_deflection": m.C_defl}
    C = np.vstack([np.hstack([rows[q.rsplit("_", 1)[0]][["front", "rear"].index(q.rsplit("_", 1)[1])][None], pad[:1]])
                   for q in QUANTITIES])
    estimate, truth, q, nees = [], [], [], []
    u = np.zeros(2)
    for k in range(n):
        z = np.round(plant.sense() / lsb) * lsb
        if use is None or use[k]:
            est.update(z, u)
            if k >= k0:
                assert not est.steady  # 2 s: still the full recursion, kf.S is this update's
                q.append(est.kf.y[:, 0] ** 2 / np.diag(est.kf.S))
        c = est.corner_estimate()
        if k >= k0:
            t = plant.truth()
            estimate.append(np.r_[c.body_vel, c.wheel_vel])
            truth.append(t[:4])
            if (k - k0) % 10 == 0:
                e = C @ est.kf.x[:, 0] - t[[TRUTH.index(name) for name in QUANTITIES]]
                nees.append(e @ np.linalg.solve(C @ est.kf.P_post @ C.T, e))
        u = np.asarray(law(c), dtype=float)
        est.predict(u)
        plant.advance(u)
    return np.array(estimate), np.array(truth), np.array(q), np.array(nees)


@pytest.fixture(scope="module")
def skyhook_paper():
    return run_case(Case("paper", 20.0, "skyhook"), SETTINGS)


def test_row_errors_match_an_independent_loop(skyhook_paper):
    row = skyhook_paper
    assert TRUTH[:4] == est_mod.VELOCITIES
    estimate, truth, q, nees = _mini_loop("paper", "skyhook", {"c_sky": 2500.0})
    np.testing.assert_allclose(row["arrays"]["estimate"], estimate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(row["arrays"]["truth"], truth, rtol=0, atol=1e-12)
    err = np.sqrt(np.mean((estimate - truth) ** 2, axis=0))
    rel = 100 * err / np.sqrt(np.mean(truth ** 2, axis=0))
    np.testing.assert_allclose(row["body_err_pct"] + row["wheel_err_pct"], rel, rtol=1e-9)
    np.testing.assert_allclose(row["body_err_abs_mm_s"] + row["wheel_err_abs_mm_s"], 1e3 * err, rtol=1e-9)
    assert row["error_pass"] == bool(np.all((rel <= 10.0) | (err <= 1e-3)))
    assert row["window_s"] == [1.0, 2.0] and row["window_steps"] == 1000


def test_row_nis_and_nees_match_an_independent_loop(skyhook_paper):
    row = skyhook_paper
    _, _, q, nees = _mini_loop("paper", "skyhook", {"c_sky": 2500.0})
    means = q.mean(axis=0)
    for i, ch in enumerate(CHANNELS):
        c = row["nis"][ch]
        assert c["updates"] == 1000 and c["dof"] == 1
        assert c["mean"] == pytest.approx(means[i], rel=1e-9)
        assert c["pass"] == (abs(means[i] - 1) <= 0.10)
        assert c["run_verdict"] in ("matches", "overstates", "understates")
    assert row["nees"]["samples"] == len(nees) == 100
    assert row["nees"]["mean"] == pytest.approx(nees.mean(), rel=1e-6)
    assert row["nees"]["ratio"] == pytest.approx(nees.mean() / 8, rel=1e-6)
    assert row["passed"] == (row["error_pass"] and all(row["nis"][c]["pass"] for c in CHANNELS))


def test_drop_case_skips_exactly_the_dropped_updates():
    case = Case("paper", 20.0, "passive", parse_effects("drop30")[0])
    row = run_case(case, SETTINGS)
    d = delivery(2000, case.effect, est_mod.case_seed(case, 0))
    assert row["updates"] == int(d.use.sum()) and row["nis"]["body_f"]["updates"] == int(d.use[1000:].sum())
    sampled = d.use[1000::10]  # NEES every 10th step of the window, split by update / predict only
    assert row["nees"]["predict_only_samples"] == int((~sampled).sum()) > 0
    assert row["nees"]["mean_updated_steps"] < row["nees"]["mean_predict_only_steps"]
    estimate, truth, _, _ = _mini_loop("paper", "passive", {}, use=d.use)
    np.testing.assert_allclose(row["arrays"]["estimate"], estimate, rtol=0, atol=1e-12)


def test_bump_is_measured_around_the_event():
    row = run_case(Case("bump", 20.0, "passive"), SETTINGS)
    assert row["window_s"] == pytest.approx([0.9, 2.0])  # event at settle = 1 s; cut at the run's end
    assert row["label"].startswith("bump 50 mm") and row["window_steps"] == 1100
    # one deterministic event: its NIS is shown, not judged, and the row passes on its errors
    assert all(row["nis"][c]["pass"] is None and row["nis"][c]["updates"] == 1100 for c in CHANNELS)
    assert row["passed"] == row["error_pass"] and row["nis"]["wheel_f"]["after_mean"] is None  # no road after it


def test_cases_product_and_determinism_over_processes():
    todo = est_mod.cases(["paper", "iso:C"], [10.0, 20.0], ["passive"], [Effect()])
    # no variant given: the ECU's defaults ("after")
    assert [c.key for c in todo] == ["paper@20/passive/none/after", "iso:C@10/passive/none/after",
                                     "iso:C@20/passive/none/after"]
    two = todo[:2]
    s = Settings(duration=1.0, settle=0.5)
    assert run_cases(two, s, jobs=2) == run_cases(two, s, jobs=1)


# ------------------------------------------------------------------------------------------------
# command line


@pytest.mark.parametrize("argv, message", [
    (["--effects", "drop"], "error: unknown effect 'drop'; expected none, drop<percent>"),
    (["--variant", "x"], "error: --variant 'x': expected NAME=JSON"),
    (["--variant", "x={road_tau: 1}"], "error: --variant x: its settings are not JSON (Expecting property name "
                                       "enclosed in double quotes at character 2): '{road_tau: 1}'"),
    (["--variant", "x=[1]"], "error: --variant x: expected a JSON object such as {\"road_tau\": 0.5}, got '[1]'"),
    (["--variant", 'x={"tau": 1}'], "error: variant 'x': the estimator has no setting 'tau'; choose from"),
    (["--variant", 'x={"road_tau": -1}'], "error: variant 'x': road_tau must be > 0 s, got -1"),
    (["--settle", "3", "--duration", "2"], "error: settle 3 s must be shorter than the duration 2 s"),
    (["--speeds", "20,fast"], "error: --speeds must be a number, got 'fast'"),
    (["--roads", "gravel"], "error: unknown road 'gravel'"),
    (["--laws", "skyhook:c_sky=-1"], "error: gain c_sky must be a finite number >= 0 N s/m, got -1.0"),
    (["--jobs", "0"], "error: --jobs must be at least 1, got 0"),
    (["--vehicle", "truck"], "error: unknown vehicle 'truck'; choose from ['iwm', 'normal']"),
])
def test_cli_bad_input_is_one_line_and_exit_2(capsys, argv, message):
    assert main(["estimate", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and err.startswith(message), err


def test_cli_table_json_and_files(capsys, tmp_path):
    argv = ["estimate", "--roads", "paper", "--laws", "passive", "--effects", "none,repeat10-applied",
            "--duration", "1", "--settle", "0.5", "--jobs", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert err == ""
    assert lines[0].split()[:5] == ["road", "m/s", "law", "effects", "variant"]
    assert lines[1].split()[:5] == ["paper", "20", "passive", "none", "after"]  # the default variant: the ECU's
    assert lines[2].split()[:5] == ["paper", "20", "passive", "repeat10-applied", "after"]
    assert any(line.startswith("variant after (no effects): ") and "of 1 cases pass" in line for line in lines)
    assert any(line.startswith("variant after (effect repeat10-applied): ") and "of 1 cases pass" in line
               and "worst error" in line and "(paper@20 passive)" in line for line in lines)
    rep = json.loads((tmp_path / "estimate.json").read_text())
    assert [r["effects"] for r in rep["rows"]] == ["none", "repeat10-applied"]
    assert (tmp_path / "estimate.txt").read_text().splitlines() == lines[:-1]
    assert main(argv[:-2] + ["--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["rows"] == rep["rows"] and printed["settings"]["duration"] == 1.0
