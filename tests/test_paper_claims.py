"""hil paper's remaining claims (issue 14, part 5): the paper's half-car gain simulated as a labelled
finite-horizon transient, the gain ranges of the claims on a gain the paper does not give, and enough
of the paper road for its realised std to be within 1 % of nominal.

References built here, not taken from the code under test: the growth rate from a fit of the log of
the windowed RMS of a long simulated run, the stability edge from the loop's own eigenvalues, the
claims' edges recomputed one gain at a time on the single-run path, the road's std from its profiles.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hil_suspension.cli import main
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS, QUARTER_CARS
from hil_suspension.plant.road import PaperRandomRoad, make_road
from hil_suspension.sim import paper
from hil_suspension.sim.offline import close_loop, road_delays, simulate

DT = 0.001
HALF_PAPER_GAIN = paper.Case("iwm_groundhook_paper_gain", "iwm", "groundhook", {"c_grd": 10_000.0})


def paper_gain_loop():
    return close_loop(build_model(HALF_CARS["iwm"]), make_law("groundhook", c_grd=10_000.0), DT)


# ------------------------------------------------------------------------------------------------
# 1. the unstable case: growth rate, modes, stability limit; simulated and labelled


def test_growth_rate_from_the_eigenvalues_is_the_simulated_envelope():
    loop = paper_gain_loop()
    g = paper.growing_modes(loop)
    # the two body modes of the issue: 0.75 and 0.82 Hz, Re lambda +0.0070 and +0.0096 1/s (continuous)
    assert [round(m["freq_hz"], 2) for m in g["continuous"]] == [0.75, 0.82]
    assert [round(m["re_lambda"], 4) for m in g["continuous"]] == [0.0070, 0.0096]
    assert g["continuous_rate"] == pytest.approx(0.0096, abs=5e-5)
    # independent reference: a bump, then 800 s of flat road; the log of the RMS of 20 s windows
    # of the body acceleration grows linearly with the rate of the sampled loop's leading mode
    n = 800_000
    zr = make_road("bump").profiles(DT, n, road_delays(HALF_CARS["iwm"], 20.0))
    y = simulate(loop, zr, ["body_accel"], allow_unstable=True)["body_accel"]
    w = 20_000
    rms = np.sqrt((y.reshape(-1, w) ** 2).mean(axis=1))
    t = (np.arange(rms.size) + 0.5) * w * DT
    late = t > 300.0
    fitted = np.polyfit(t[late], np.log(rms[late]), 1)[0]
    assert g["sampled_rate"] == pytest.approx(fitted, rel=0.02)
    assert g["sampled_rate"] == pytest.approx(0.00902, abs=5e-5)


def test_stability_limit_is_where_the_loop_eigenvalues_cross():
    info = paper.transient_info(paper_gain_loop(), HALF_PAPER_GAIN, 10.0)
    lim = info["stability_limit"]
    assert lim["gain"] == "c_grd" and 9_800.0 < lim["continuous"] < 9_900.0
    model = build_model(HALF_CARS["iwm"])
    for edge, crossed in ((lim["continuous"], lambda st: st.max_real_part >= 0),
                          (lim["sampled"], lambda st: st.spectral_radius >= 1)):
        below = close_loop(model, make_law("groundhook", c_grd=edge * 0.999), DT).stability
        above = close_loop(model, make_law("groundhook", c_grd=edge * 1.001), DT).stability
        assert not crossed(below) and crossed(above)
    assert info["label"] == "unstable: finite-horizon transient of 10 s, grows e-fold every 111 s"
    assert info["simulated"] and info["efolds_over_horizon"] == pytest.approx(10.0 * info["growth_rate"])
    assert info["continuous_growth_time_s"] == pytest.approx(104.2, abs=0.1)


def test_a_loop_growing_too_fast_is_not_simulated():
    info = paper.transient_info(paper_gain_loop(), HALF_PAPER_GAIN, 400.0)  # 3.6 e-folds
    assert not info["simulated"]
    assert info["label"] == "unstable: grows e-fold every 111 s, 3.61 e-folds over 400 s (more than 3), not simulated"


def test_the_paper_gain_is_simulated_labelled_and_its_claims_judged_on_the_transient(tmp_path, monkeypatch):
    seen = {}
    real = paper.write_figures

    def spy(out, figures, roads, runs, window, labels=None, progress=None):
        seen.update(labels or {})
        return real(out, figures, roads, runs, window, labels, progress)

    monkeypatch.setattr(paper, "write_figures", spy)
    rep = paper.reproduce(tmp_path, roads=("paper",), duration=2.0, window=1.0, road_seeds=1,
                          c_sky_sweep=(0.0, 8000.0, 4000.0))
    entry = rep["models"]["half"]["paper"]
    case = entry["cases"]["iwm_groundhook_paper_gain"]
    label = "unstable: finite-horizon transient of 1 s, grows e-fold every 111 s"
    assert case["stability"]["stable"] is False and case["transient"]["label"] == label
    assert case["metrics"] is not None and np.isfinite(case["metrics"]["tire_deflection_rms_front"])
    assert seen == {("half", "paper", "iwm_groundhook_paper_gain"): label}  # the figures' legend
    text = (tmp_path / "paper.txt").read_text()
    assert f"    {label} (0.01 e-folds over it, sampled loop)" in text
    assert "stable up to c_grd = 9860 N s/m (continuous feedback), 9868 N s/m (sampled)" in text
    assert "(unstable: not simulated)" not in text
    saved = json.loads((tmp_path / "paper.json").read_text())
    assert saved["models"]["half"]["paper"]["cases"]["iwm_groundhook_paper_gain"]["transient"]["label"] == label
    # every case of the half car over the same first second, the transient's own metrics included
    horizon = entry["horizon"]
    assert horizon["seconds"] == 1.0 and horizon["metrics"]["iwm_groundhook_paper_gain"] == case["metrics"]
    judged = {c["id"]: c for c in rep["claims"] if c["model"] == "half"}
    for cid in ("groundhook_restores_tire_deflection_paper_gain", "groundhook_worsens_comfort_paper_gain"):
        claim = judged[cid]
        assert claim["judged_on_transient"] == {"iwm_groundhook_paper_gain": label}
        assert claim["reason"] == ("judged on a finite-horizon transient: iwm_groundhook_paper_gain grows e-fold "
                                   "every 111 s; every case over the same first 1 s")
    worse = judged["groundhook_worsens_comfort_paper_gain"]["numbers"]
    assert worse["iwm_passive"] == horizon["metrics"]["iwm_passive"]["body_accel_rms"]
    assert worse["iwm_passive"] != entry["cases"]["iwm_passive"]["metrics"]["body_accel_rms"]
    # the claims at the main gain (stable) are not judged on a transient
    assert "judged_on_transient" not in judged["groundhook_worsens_comfort"]


# ------------------------------------------------------------------------------------------------
# 2. the claims on the sky-hook gain: the range where they hold


def test_holding_ranges():
    assert paper.holding_ranges([0, 1, 2, 3, 4], [False, True, True, False, True]) == [(1.0, 2.0), (4.0, 4.0)]
    assert paper.holding_ranges([0, 1], [False, False]) == []


@pytest.fixture(scope="module")
def swept_report() -> dict:
    """One 5 s run of every case and the c_sky sweep, both models (run_paper always runs both), shared
    by the two models' tests below."""
    setup = paper.PaperSetup(roads=("paper",), duration=5.0, road_seeds=2, c_sky_sweep=(0.0, 8000.0, 200.0))
    return paper.run_paper(setup)[0]


@pytest.mark.parametrize("model", ["quarter", "half"])
def test_gain_range_edges_bracket_the_threshold_on_the_single_run_path(model, swept_report):
    claim = next(c for c in swept_report["claims"] if c["model"] == model and c["id"] == "skyhook_improves_comfort")
    g = claim["gain_range"]
    (lo, hi), = g["ranges"]
    assert 0.0 < lo and hi == 8000.0  # a lower edge inside the swept span, holding to its end
    assert claim["holds"] is True and claim["verdict"] == (
        f"holds for c_sky in {lo:g}..8000 N s/m (0..8000 N s/m swept, step 200)")
    roads, _ = paper.road_seeds("paper", 5.0, DT, 20.0, 0, 2)
    params = (QUARTER_CARS if model == "quarter" else HALF_CARS)["iwm"]
    passive = paper.run_case(params, paper.Case("iwm_passive", "iwm", "passive", {}), roads, 5.0, DT)[1]
    for c_sky, expected in ((lo, True), (lo - 200.0, False)):
        sky = paper.run_case(params, paper.Case("iwm_skyhook", "iwm", "skyhook", {"c_sky": c_sky}), roads, 5.0, DT)[1]
        holds, numbers = paper.claim_holds("skyhook_improves_comfort", model, {"iwm_passive": passive, "iwm_skyhook": sky})
        assert holds is expected, (c_sky, numbers)
        assert (numbers["ratio"] < 0.95) is expected
    # the chosen gain's own verdict is kept beside the range
    assert g["chosen"] == 2500.0 and g["holds_at_chosen"] is (lo <= 2500.0)


# ------------------------------------------------------------------------------------------------
# 3. the paper road: enough seeds for its realised std


def test_paper_road_takes_seeds_until_its_std_is_within_one_percent():
    n = 60_000
    one = PaperRandomRoad(seed=0).profiles(DT, n)[0, :n]
    assert one.std() == pytest.approx(0.009778, abs=1e-6)  # one 60 s seed: 2.2 % low
    roads, info = paper.road_seeds("paper", 60.0, DT, 20.0, 0)
    assert info["seeds"] == [0, 1, 2] and info["road_length_s"] == 180.0
    pooled = np.concatenate([PaperRandomRoad(seed=s).profiles(DT, n)[0, :n] for s in (0, 1, 2)]).std()
    assert info["realised_std"] == pytest.approx(pooled, rel=1e-12)
    assert abs(pooled / 0.01 - 1) <= 0.01 and info["within_tolerance"] is True
    two = np.concatenate([one, PaperRandomRoad(seed=1).profiles(DT, n)[0, :n]]).std()
    assert abs(two / 0.01 - 1) > 0.01  # two seeds are not enough
    assert paper.road_line(info) == ("  road: 3 seed(s) (0, 1, 2) of 60 s, 180 s in all; realised std 9.932 mm "
                                     "(nominal 10 mm, -0.68%, within 1%); metrics are RMS over all seeds")
    # asked for one seed: it says the std is not within 1 %
    _, fixed = paper.road_seeds("paper", 60.0, DT, 20.0, 0, 1)
    assert fixed["seeds"] == [0] and fixed["within_tolerance"] is False
    # a road's own seed is the first one; a road without a nominal std runs once
    assert paper.road_seeds("paper:seed=7", 1.0, DT, 20.0, 0, 2)[1]["seeds"] == [7, 8]
    _, iso = paper.road_seeds("iso:C", 1.0, DT, 20.0, 0)
    assert iso["seeds"] == [0] and iso["nominal_std"] is None and "within_tolerance" not in iso


def test_pooled_metrics_are_the_rms_over_all_seeds():
    runs = [paper.run_case(QUARTER_CARS["iwm"], paper.Case("p", "iwm", "passive", {}), [PaperRandomRoad(seed=s)],
                           2.0, DT)[0] for s in (0, 1)]
    _, pooled, _ = paper.run_case(QUARTER_CARS["iwm"], paper.Case("p", "iwm", "passive", {}),
                                  [PaperRandomRoad(seed=0), PaperRandomRoad(seed=1)], 2.0, DT)
    both = np.concatenate([r.result["tire_deflection_wheel"] for r in runs])
    assert pooled["tire_deflection_rms"] == pytest.approx(np.sqrt(np.mean(both ** 2)), rel=1e-12)


def test_hil_paper_reports_the_road_and_refuses_a_bad_seed_count(capsys, tmp_path):
    assert main(["paper", "--road", "paper", "--duration", "0.5", "--road-seeds", "0", "--out", str(tmp_path)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and cap.err == "error: road_seeds must be >= 1, got 0\n"
    assert main(["paper", "--road", "paper", "--duration", "0.5", "--window", "0.2", "--road-seeds", "2",
                 "--json", "--out", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["roads"]["paper"]["seeds"] == [0, 1]
    assert rep["models"]["quarter"]["paper"]["cases"]["iwm_passive"]["seeds"] == [0, 1]
