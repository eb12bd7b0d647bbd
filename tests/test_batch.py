"""The vectorised batch equals the one-loop offline path, and skips unstable loops."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.metrics import vehicle_metrics
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS, QUARTER_CARS
from hil_suspension.plant.road import make_road
from hil_suspension.plant.actuator import Actuator
from hil_suspension.plant.weighting import wk_rms
from hil_suspension.sim import closed_form, compiled
from hil_suspension.sim.batch import (BatchError, batch_metrics, closed_loop_matrices, metric_outputs,
                                      output_matrices, simulate_batch)
from hil_suspension.sim.offline import close_loop, road_delays, simulate

DT = 1e-3
N = 3000
LAWS = [("groundhook", {"c_grd": 3000.0}), ("skyhook", {"c_sky": 2000.0}),
        ("groundhook_road", {"c_grd": 2000.0}), ("passive", {}), ("groundhook", {"c_grd": 14000.0})]


def _loops(cars):
    return [close_loop(build_model(cars[v]), make_law(name, **g), DT)
            for v in ("normal", "iwm") for name, g in LAWS]


@pytest.mark.parametrize("cars", [QUARTER_CARS, HALF_CARS], ids=["quarter", "half"])
@pytest.mark.parametrize("spec", ["paper", "iso:C"])
def test_batch_equals_offline_per_loop(cars, spec):
    loops = _loops(cars)
    zr = make_road(spec, speed=20.0, seed=3).profiles(DT, N, road_delays(cars["iwm"], 20.0))
    outs = metric_outputs(loops[0])
    res = simulate_batch(loops, zr, outs, chunk=701, method="stepped")  # chunk not dividing N: carried state, zi
    got = batch_metrics(loops, res)
    for i, loop in enumerate(loops):
        assert res["stable"][i] == loop.stability.stable
        if not loop.stability.stable:
            continue
        ref = simulate(loop, zr, outs)
        want = vehicle_metrics(ref.outputs, ref.corners, ref.static_loads, DT)
        for key, value in got[i].items():
            assert value == pytest.approx(want[key], rel=1e-9), (i, key)
        for name in outs:
            assert res[name][i] == pytest.approx(np.sqrt(np.mean(ref[name] ** 2)), rel=1e-9)


def test_unstable_loops_are_nan_and_not_simulated():
    loops = _loops(HALF_CARS)
    unstable = [i for i, lp in enumerate(loops) if not lp.stability.stable]
    assert unstable, "c_grd = 14000 should be unstable on the half car"
    zr = make_road("iso:C", speed=20.0, seed=0).profiles(DT, 500, road_delays(HALF_CARS["iwm"], 20.0))
    res = simulate_batch(loops, zr, ["body_accel", "tire_deflection_front"])
    assert not res["stable"][unstable].any()
    assert np.isnan(res["body_accel"][unstable]).all() and np.isnan(res["body_accel_wk_rms"][unstable]).all()
    stable = [i for i in range(len(loops)) if i not in unstable]
    assert np.isfinite(res["body_accel"][stable]).all()
    assert batch_metrics(loops, res)[unstable[0]] is None
    # all unstable: nothing to run, still a full answer
    only = simulate_batch([loops[i] for i in unstable], zr, ["body_accel"])
    assert np.isnan(only["body_accel"]).all() and not only["stable"].any()


def test_progress_counts_every_sample():
    loops = _loops(QUARTER_CARS)[:2]
    zr = make_road("paper", speed=20.0, seed=0).profiles(DT, 1234, [0.0])
    done = []
    simulate_batch(loops, zr, ["body_accel"], chunk=500, progress=done.append, method="stepped")
    assert done == [500, 500, 234]
    done.clear()
    simulate_batch(loops, zr, ["body_accel"], chunk=500, progress=done.append)  # closed form: all at once
    assert done == [1234]


def test_mixed_shapes_and_bad_road_are_rejected():
    q = close_loop(build_model(QUARTER_CARS["iwm"]), make_law("passive"), DT)
    h = close_loop(build_model(HALF_CARS["iwm"]), make_law("passive"), DT)
    with pytest.raises(BatchError, match="expected 4 states"):
        simulate_batch([q, h], np.zeros((1, 10)), ["body_accel"])
    with pytest.raises(BatchError, match="road profiles"):
        simulate_batch([h], np.zeros((1, 10)), ["body_accel"])
    semi = close_loop(build_model(QUARTER_CARS["iwm"]), make_law("skyhook", semi_active=True), DT)
    for method in ("stepped", "closed_form"):
        with pytest.raises(BatchError, match="linear"):
            simulate_batch([semi], np.zeros((1, 10)), ["body_accel"], method=method)
    with pytest.raises(BatchError, match="method 'fast'"):
        simulate_batch([q], np.zeros((1, 10)), ["body_accel"], method="fast")
    with pytest.raises(BatchError, match="unknown output"):
        simulate_batch([q], np.zeros((1, 10)), ["nope"])


def _relative(res, ref, keys, idx):
    return max(abs(res[k][i] / ref[k][i] - 1) for k in keys for i in idx)


@pytest.mark.parametrize("cars", [QUARTER_CARS, HALF_CARS], ids=["quarter", "half"])
def test_closed_form_equals_simulate(cars):
    """Linear loops in closed form (the road's autocorrelation, the window's end through the final
    state) give the single-run path's RMS and Wk RMS to 1e-9 (the unstable one is skipped)."""
    loops = _loops(cars)
    zr = make_road("iso:C", speed=20.0, seed=5).profiles(DT, 2500, road_delays(cars["iwm"], 20.0))
    outs = metric_outputs(loops[0])
    res = simulate_batch(loops, zr, outs)
    stable = [i for i, lp in enumerate(loops) if lp.stability.stable]
    assert [res["method"][i] for i in stable] == ["closed_form"] * len(stable) and not res["notes"]
    assert all(res["method"][i] == "" for i in range(len(loops)) if i not in stable)
    for i in stable:
        ref = simulate(loops[i], zr, outs)
        for name in outs:
            assert res[name][i] == pytest.approx(np.sqrt(np.mean(ref[name] ** 2)), rel=1e-9), (i, name)
        assert res["body_accel_wk_rms"][i] == pytest.approx(wk_rms(ref["body_accel"], 1 / DT, settle=0.0), rel=1e-9)


def test_closed_form_matches_scipy_dlsim_on_a_short_window():
    """Independent reference: the loop's outputs by scipy.signal.dlsim from the closed-loop matrices,
    on a window shorter than the slowest mode's memory (the final-state term matters most)."""
    from scipy.signal import dlsim

    loop = close_loop(build_model(QUARTER_CARS["normal"]), make_law("groundhook", c_grd=3000.0), DT)
    zr = make_road("paper", speed=20.0, seed=1).profiles(DT, 300, [0.0])
    W = np.diff(zr, axis=1) / DT
    A, B = closed_loop_matrices(loop)
    C, D = output_matrices(loop, ["tire_deflection_wheel", "body_accel"])
    _, y, _ = dlsim((A, B, C, D, DT), W.T)
    res = simulate_batch([loop], zr, ["tire_deflection_wheel", "body_accel"], method="closed_form")
    assert res["tire_deflection_wheel"][0] == pytest.approx(np.sqrt(np.mean(y[:, 0] ** 2)), rel=1e-9)
    assert res["body_accel"][0] == pytest.approx(np.sqrt(np.mean(y[:, 1] ** 2)), rel=1e-9)


def _nonlinear(cars):
    return [close_loop(build_model(cars["iwm"]), make_law("groundhook", c_grd=3000.0, semi_active=True), DT),
            close_loop(build_model(cars["normal"]), make_law("skyhook", c_sky=2500.0, f_max=100.0), DT),
            close_loop(build_model(cars["iwm"]), make_law("groundhook", c_grd=4000.0), DT, Actuator(limit=200.0))]


@pytest.mark.skipif(not compiled.AVAILABLE, reason="numba (the fast extra) is not installed")
def test_compiled_nonlinear_equals_simulate():
    """Semi-active clipping, a law's force limit and a saturating actuator, compiled in modal form,
    give simulate()'s stepped results to 1e-9; the clipping is active (not a linear loop in disguise)."""
    loops = _nonlinear(HALF_CARS)
    zr = make_road("paper", speed=20.0, seed=2).profiles(DT, 1500, road_delays(HALF_CARS["iwm"], 20.0))
    outs = metric_outputs(loops[0])
    res = simulate_batch(loops, zr, outs)
    assert list(res["method"]) == ["compiled"] * 3 and not res["notes"]
    for i, loop in enumerate(loops):
        ref = simulate(loop, zr, outs)
        assert np.max(np.abs(ref.forces)) == pytest.approx([None, 100.0, 200.0][i] or np.max(np.abs(ref.forces)))
        for name in outs:
            assert res[name][i] == pytest.approx(np.sqrt(np.mean(ref[name] ** 2)), rel=1e-9), (i, name)
        assert res["body_accel_wk_rms"][i] == pytest.approx(wk_rms(ref["body_accel"], 1 / DT, settle=0.0), rel=1e-9)
    many = simulate_batch(loops * 12, zr, outs)  # two tiles, the second padded: no loop sees another's lanes
    for name in outs + ["body_accel_wk_rms"]:
        assert many[name] == pytest.approx(np.tile(res[name], 12), rel=1e-12), name


def test_fallbacks_are_reported(monkeypatch):
    """Without numba nonlinear loops are stepped in Python and the note says why; a user's own law is
    never compiled; an ill-conditioned eigenbasis sends a linear loop to the stepped path."""
    zr = make_road("iso:C", speed=20.0, seed=0).profiles(DT, 400, [0.0])
    loops = _nonlinear(QUARTER_CARS)[:1]
    want = simulate_batch(loops, zr, ["body_accel"], method="python")
    monkeypatch.setattr(compiled, "AVAILABLE", False)
    res = simulate_batch(loops, zr, ["body_accel"])
    assert list(res["method"]) == ["python"] and "numba is not installed" in res["notes"][0]
    assert res["body_accel"][0] == want["body_accel"][0]
    with pytest.raises(BatchError, match="numba is not installed"):
        simulate_batch(loops, zr, ["body_accel"], method="compiled")
    monkeypatch.undo()
    user = replace(loops[0], law=lambda est: -1000.0 * est.body_vel)
    res = simulate_batch([user], zr, ["body_accel"])
    assert list(res["method"]) == ["python"] and "not a built-in gain law" in res["notes"][0]
    linear = close_loop(build_model(QUARTER_CARS["normal"]), make_law("passive"), DT)
    monkeypatch.setattr(closed_form, "CONDITION_LIMIT", 1.0)
    res = simulate_batch([linear], zr, ["body_accel"])
    ref = simulate_batch([linear], zr, ["body_accel"], method="stepped")
    assert list(res["method"]) == ["stepped"] and "ill-conditioned" in res["notes"][0]
    assert res["body_accel"][0] == ref["body_accel"][0]


def test_the_compiled_kernel_goes_on_without_numbas_disk_cache_where_it_has_no_place(monkeypatch):
    """numba raises at decoration when no cache locator is writable (hil vm's guest): compiled
    without the cache instead of failing the import."""
    numba = pytest.importorskip("numba")
    from hil_suspension.sim import compiled

    calls = []
    real = numba.njit

    def njit(*args, cache=False, **kw):
        calls.append(cache)
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x.py'")
        return real(*args, cache=cache, **kw)

    monkeypatch.setattr(numba, "njit", njit)
    f = compiled._njit()(lambda x: x + 1)
    assert calls == [True, False] and f(41) == 42
