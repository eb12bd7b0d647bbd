"""Estimator consistency that means something (issue 14, part 2): NIS per accelerometer channel with
its bounds and a verdict, heavy-tailed innovations flagged and judged by the median, and the NEES of
the ECU's estimates against the plant's truth frames."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.stats import chi2, laplace, norm, t as student_t

from hil_suspension.bench.report import consistency_lines, estimator_nees
from hil_suspension.dbc import Contract
from hil_suspension.ecu.estimator import CHANNELS, CHI2_1_MEDIAN, QUANTITIES, ChannelNis, Estimator, verdict

pytestmark = pytest.mark.timeout(60)

N = 20000
SMALL = 8000  # fewer than the reservoir holds


def quantiles(dist, n: int = N) -> np.ndarray:
    """``n`` values with exactly the shape of ``dist`` (its quantiles at (i + 1/2)/n), shuffled: a
    synthetic sample whose statistics are deterministic."""
    v = dist.ppf((np.arange(n) + 0.5) / n)
    return np.random.default_rng(0).permutation(v)


def channels_of(y: np.ndarray, s: float = 1.0) -> dict:
    """Feed innovations ``y`` (n, 4) with ``S_ii = s`` through :class:`ChannelNis`."""
    acc = ChannelNis()
    inv = np.full(4, 1.0 / s)
    for row in y:
        acc.add(row, inv)
    return acc.consistency()


def four(v: np.ndarray) -> np.ndarray:
    return np.stack([np.roll(v, 1000 * i) for i in range(4)], axis=1)


# --------------------------------------------------------------------- the verdict's words
def test_verdict_words_the_variance_ratio_against_its_bounds():
    assert verdict(1.0, 0.98, 1.02, "innovation") == ("matches", 0.0, "the filter's uncertainty matches its errors")
    word, pct, text = verdict(0.64, 0.98, 1.02, "innovation")
    assert word == "overstates" and pct == pytest.approx(36.0)
    assert text == "the filter overstates its uncertainty by 36 % (innovation variance 0.64 of what it assumes)"
    word, pct, text = verdict(1.5, 0.98, 1.02, "estimate error")
    assert word == "understates" and pct == pytest.approx(50.0)
    assert text == "the filter understates its uncertainty by 50 % (estimate error variance 1.50 of what it assumes)"


# --------------------------------------------------------------------- synthetic innovations
def test_gaussian_innovations_of_the_assumed_size_match():
    s = 0.3  # any S: the innovations are drawn with that variance
    out = channels_of(four(quantiles(norm(scale=np.sqrt(s)))), s=s)
    assert list(out) == list(CHANNELS)
    for c in out.values():
        assert c["updates"] == N and c["gaussian"] and c["measure"] == "mean"
        lo, hi = chi2.ppf([0.025, 0.975], N) / N
        assert c["nis_mean_bounds"] == pytest.approx([lo, hi])
        assert c["nis_mean"] == pytest.approx(1.0, abs=2e-3)
        assert abs(c["excess_kurtosis"]) < 0.05
        mlo, mhi = c["median_ratio_bounds"]  # the median of the reservoir's sample of the run
        assert mlo <= c["median_ratio"] <= mhi and mlo < 1 < mhi and c["median_samples"] == 5000
        assert c["verdict"] == "matches" and c["text"] == "the filter's uncertainty matches its errors"


def test_gaussian_innovations_scaled_by_0_8_overstate_by_36_percent():
    out = channels_of(four(0.8 * quantiles(norm())))
    for c in out.values():
        assert c["gaussian"] and c["measure"] == "mean"
        assert c["nis_mean"] == pytest.approx(0.64, abs=2e-3)
        assert c["verdict"] == "overstates" and round(c["by_percent"]) == 36
        assert c["text"] == "the filter overstates its uncertainty by 36 % (innovation variance 0.64 of what it assumes)"


def test_gaussian_innovations_scaled_by_1_2_understate_by_44_percent():
    c = channels_of(four(1.2 * quantiles(norm())))["wheel_f"]
    assert c["verdict"] == "understates" and round(c["by_percent"]) == 44


@pytest.mark.parametrize("dist, kurtosis", [(laplace(scale=1 / np.sqrt(2)), 3.0),  # unit variance
                                            (student_t(6, scale=np.sqrt(4 / 6)), 3.0)])
def test_heavy_tailed_innovations_are_flagged_and_judged_by_the_median(dist, kurtosis):
    y = quantiles(dist, SMALL)  # the reservoir holds them all: its median is the sample's
    assert np.mean(y ** 2) == pytest.approx(1.0, abs=0.02)  # the variance the filter assumes...
    c = channels_of(np.stack([np.roll(y, 100 * i) for i in range(4)], axis=1))["body_r"]
    assert c["nis_mean"] == pytest.approx(1.0, abs=0.02)  # ...so the mean alone would call it consistent
    assert not c["gaussian"] and c["excess_kurtosis"] == pytest.approx(kurtosis, rel=0.3)
    assert c["excess_kurtosis"] > c["kurtosis_limit"] == 1.0
    median = float(np.median(y ** 2)) / CHI2_1_MEDIAN
    assert c["measure"] == "median" and c["ratio"] == pytest.approx(median, rel=1e-12) and median < 0.8
    lo, hi = c["bounds"]
    assert lo < 1 < hi and c["median_ratio_bounds"] == [lo, hi]
    assert c["verdict"] == "overstates" and round(c["by_percent"]) == round(100 * (1 - median))
    assert c["text"] == (f"the filter overstates its uncertainty by {100 * (1 - median):.0f} % "
                         f"(typical innovation variance {median:.2f} of what it assumes)")


def test_a_short_run_needs_more_kurtosis_to_count_as_heavy_tailed():
    c = channels_of(four(quantiles(norm(), 200)))["body_f"]
    assert c["kurtosis_limit"] == pytest.approx(5 * np.sqrt(24 / 200)) and c["gaussian"]


def test_non_finite_innovations_are_left_out_of_the_channel_sums():
    acc = ChannelNis(block=8, reservoir=32)
    for k in range(20):
        acc.add(np.array([1.0, np.nan if k == 3 else 1.0, 1.0, np.inf if k == 5 else 1.0]), np.ones(4))
    n, s1, s2, samples = acc.sums()
    assert n.tolist() == [20, 19, 20, 19] and s1.tolist() == [20, 19, 20, 19] and s2.tolist() == [20, 19, 20, 19]
    assert [len(s) for s in samples] == [20, 19, 20, 19] and all(np.all(s == 1.0) for s in samples)


def test_the_reservoir_is_a_uniform_sample_of_the_whole_run_in_bounded_memory():
    acc = ChannelNis(block=4, reservoir=8)
    for k in range(100):
        acc.add(np.ones(4), np.full(4, float(k)))  # q = k
    n, s1, _, samples = acc.sums()
    assert n[0] == 100 and s1[0] == sum(range(100))  # the sums see every value
    kept = samples[0]
    stride = int(kept[1] - kept[0])
    assert 4 <= kept.size <= 8 and kept.tolist() == list(range(0, 100, stride)), kept  # every stride-th, from 0


# --------------------------------------------------------------------- the estimator's bookkeeping
def test_the_estimator_keeps_each_channels_nis_through_both_gains_and_the_report_keeps_the_old_fields():
    est = Estimator(dt=1e-3, steady_tol=10.0, steady_cycles=5)  # steady after ~200 updates
    rng = np.random.default_rng(1)
    S_ss = np.diag(np.linalg.inv(est._SI_ss))
    q = []
    for _ in range(2500):  # over two folds of the block
        est.update(rng.normal(0, 0.05, 4), np.zeros(2))
        S = S_ss if est.steady else np.diag(est.kf.S)
        q.append(est.kf.y[:, 0] ** 2 / S)
        est.predict(np.zeros(2))
    assert est.steady and 0 < est.steady_at < 2500
    q = np.array(q)
    c = est.consistency()
    for key in ("nis_mean", "nis_mean_bounds", "nis_mean_consistent", "fraction_inside_single_bounds"):
        assert key in c  # nothing that read the total NIS breaks
    assert list(c["channels"]) == list(CHANNELS)
    for i, name in enumerate(CHANNELS):
        ch = c["channels"][name]
        assert ch["updates"] == 2500
        assert ch["nis_mean"] == pytest.approx(q[:, i].mean(), rel=1e-9)
        assert ch["excess_kurtosis"] == pytest.approx(np.mean(q[:, i] ** 2) / q[:, i].mean() ** 2 - 3, rel=1e-9)


def test_the_estimators_quantity_covariance_is_the_steady_posterior_projected_on_the_truths_quantities():
    est = Estimator(dt=1e-3)
    est.steady = True  # as after the switch
    cov = est.quantity_covariance()
    assert cov["quantities"] == list(QUANTITIES) and cov["source"] == "steady state"
    C = np.asarray(cov["covariance"])
    m = est.model
    rows = np.vstack([m.C_body_vel, m.C_wheel_vel, m.C_tire, m.C_defl])
    np.testing.assert_allclose(C, rows @ est._P_ss[:8, :8] @ rows.T, rtol=1e-12, atol=1e-18)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    x = np.arange(14.0)
    est.kf.x[:, 0] = x
    est.corner_estimate()
    np.testing.assert_allclose(est.last_quantities, rows @ x[:8])


def test_after_predictions_without_update_the_quantity_covariance_is_the_propagated_posterior():
    # a dropped frame: the estimate a node records is the prior, whose covariance is F P F' + Q
    est = Estimator(dt=1e-3)
    est.steady = True
    m = est.model
    rows = np.hstack([np.vstack([m.C_body_vel, m.C_wheel_vel, m.C_tire, m.C_defl]), np.zeros((8, 6))])
    F, Q, P = est.kf.F, est.kf.Q, est._P_ss
    est.update(np.zeros(4), np.zeros(2))
    est.predict(np.zeros(2))
    est.predict(np.zeros(2))
    two = F @ (F @ P @ F.T + Q) @ F.T + Q
    cov = est.quantity_covariance()
    assert cov["source"] == "steady state, then 2 prediction(s) without update"
    np.testing.assert_allclose(np.asarray(cov["covariance"]), rows @ two @ rows.T, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(np.asarray(est.quantity_covariance(predictions=0)["covariance"]), rows @ P @ rows.T,
                               rtol=1e-9, atol=1e-15)  # the corrected estimates' covariance, which hil run's NEES uses
    assert np.trace(np.asarray(cov["covariance"])) > np.trace(rows @ P @ rows.T)


# --------------------------------------------------------------------- NEES against truth frames
def _fake_results(scale: float, steps: int = 30000, seed: int = 2):
    """Plant and ECU results of ``steps`` lock-step cycles whose estimate errors are Gaussian with
    ``scale^2`` times the covariance the ECU reports."""
    contract = Contract.load()
    rng = np.random.default_rng(seed)
    d = len(QUANTITIES)
    A = rng.normal(size=(d, d))
    cov = (A @ A.T + d * np.eye(d)) * 1e-6
    send = 1000 + 1000 * np.arange(steps, dtype=np.int64)
    k = np.arange(steps)
    plant = {"send_time_ns": send}
    for name in QUANTITIES:  # truth on the frames' grid: no rounding in this test
        lsb = 1e-4 if "vel" in name else 1e-5
        plant[f"out_{name}"] = np.round(rng.normal(0, 0.01, steps) / lsb) * lsb
    truth = np.stack([plant[f"out_{n}"] for n in QUANTITIES], axis=1)
    est = truth + scale * rng.multivariate_normal(np.zeros(d), cov, steps)
    ecu = {"time_ns": send + 500, "counter": (k & 0xF).astype(np.int8), "estimate": est[:, :4], "deflection": est[:, 4:]}
    covariance = {"quantities": list(QUANTITIES), "covariance": cov.tolist(), "source": "steady state"}
    return plant, ecu, covariance, contract


def test_nees_of_errors_of_the_assumed_size_matches():
    plant, ecu, cov, contract = _fake_results(1.0)
    n = estimator_nees(plant, ecu, cov, 1e-3, contract, settle=10.0)
    assert n["matched"] == 2000 and n["dof"] == 8  # the truth frames (every 10 ms) after 10 s of 30
    lo, hi = chi2.ppf([0.025, 0.975], 2000 * 8) / 2000
    assert n["nees_mean_bounds"] == pytest.approx([lo, hi])
    assert lo <= n["nees_mean"] <= hi and n["consistent"] and n["verdict"] == "matches"
    assert all(0.9 < r < 1.1 for r in n["per_quantity_ratio"].values())
    assert 0 < n["quantisation_share"] < 0.01  # the truth's lsb^2/12: included, and small


def test_nees_of_errors_scaled_by_0_8_overstates_by_36_percent():
    plant, ecu, cov, contract = _fake_results(0.8)
    n = estimator_nees(plant, ecu, cov, 1e-3, contract, settle=10.0)
    assert n["verdict"] == "overstates" and n["by_percent"] == pytest.approx(36, abs=2)
    assert n["text"].startswith("the filter overstates its uncertainty by 3")


def test_nees_without_the_ecus_deflection_records_says_why():
    plant, ecu, cov, contract = _fake_results(1.0, steps=12000)
    del ecu["deflection"]
    n = estimator_nees(plant, ecu, cov, 1e-3, contract, settle=10.0)
    assert n == {"matched": 0, "settle_s": 10.0,
                 "reason": "the ECU results have no deflection estimates or covariance (an older ECU)"}
    assert consistency_lines({"consistency": {}, "nees": n}) == [
        "  estimate errors vs the plant's truth frames (NEES): not measured (the ECU results have no deflection "
        "estimates or covariance (an older ECU))"]


# --------------------------------------------------------------------- the report's lines
def test_report_lines_give_each_channel_a_verdict_and_the_median_where_innovations_are_not_gaussian():
    gauss, lap = 0.8 * quantiles(norm(), SMALL), quantiles(laplace(scale=1 / np.sqrt(2)), SMALL)
    y = np.stack([gauss, np.roll(gauss, 100), lap, np.roll(lap, 100)], axis=1)
    channels = channels_of(y)
    cons = {"updates": SMALL, "nis_mean": 3.0, "nis_mean_bounds": [3.9, 4.1], "nis_mean_consistent": False,
            "channels": channels}
    lines = consistency_lines({"consistency": cons, "nees": {"matched": 0, "settle_s": 10.0}})
    assert lines[0] == (f"  innovations vs the filter's own variance ({SMALL} updates; NIS = innovation^2 / its "
                        f"variance, 1 on average when the filter's uncertainty is right):")
    assert len(lines) == 5 and not any("NOT consistent" in line for line in lines)
    lo, hi = chi2.ppf([0.025, 0.975], SMALL) / SMALL
    assert lines[1] == (f"    body_f   NIS mean 0.640 (95% bounds {lo:.3f}..{hi:.3f}): the filter overstates its "
                        f"uncertainty by 36 % (innovation variance 0.64 of what it assumes)")
    assert lines[3].startswith("    wheel_f  NIS mean 0.999, but not Gaussian (excess kurtosis 3, a Gaussian's 0: "
                               "rare large innovations), so by the median: median NIS 0.528 times chi-square's 0.455 "
                               "(95% bounds 0.9")
    assert lines[3].endswith("the filter overstates its uncertainty by 47 % (typical innovation variance 0.53 of "
                             "what it assumes)")


def test_a_report_from_before_the_channels_still_prints_its_total_nis():
    cons = {"updates": 10, "nis_mean": 3.0, "nis_mean_bounds": [3.9, 4.1], "nis_mean_consistent": False}
    assert consistency_lines({"consistency": cons}) == ["  NIS mean 3.000 (95% bounds 3.900..4.100, NOT consistent)"]


def test_hil_run_reports_nees_against_the_truth_frames(tmp_path):
    from hil_suspension.bench.runner import execute
    from hil_suspension.bench.scenario import Scenario

    data = {"run": {"duration": 2.0, "settle": 1.0}}
    report = execute(Scenario.from_dict(data).with_values(in_process=True, out=str(tmp_path / "run")))
    est = report.estimator
    n = est["nees"]
    assert n["matched"] == 100 and n["dof"] == 8  # 1 s of 10 ms truth frames
    assert n["verdict"] in ("matches", "overstates", "understates") and np.isfinite(n["nees_mean"])
    assert set(est["consistency"]["channels"]) == set(CHANNELS)
    text = report.format()
    assert "estimate errors vs the plant's truth frames (NEES, 8 quantities, 100 frames after 1 s): mean " in text
    assert text.count("of what it assumes") + text.count("matches its errors") == 5
