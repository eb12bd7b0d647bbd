"""The compute benchmarks (timings measured, never asserted in unit tests).

:func:`bench_offline`
    A half-car run (IWM, ground-hook ``c_grd = 5000``, paper road, ``dt`` the DBC's sensor
    cycle, 1 ms) with :mod:`hil_suspension.sim.offline` (``close_loop`` + ``simulate`` +
    metrics), against ``scipy.integrate.solve_ivp`` (RK45, ``max_step = dt``, road velocity held
    per step; timed on a slice and scaled linearly when the run is long) and
    ``scipy.signal.lsim`` (ZOH input) on the same continuous closed loop and road; then a batch
    of scenarios (gains x variants x roads) through :func:`hil_suspension.sim.batch.simulate_batch`.
    Real-time factors, PASS/MISS per target and each method's metrics so they can be seen to agree.

The ECU's per-cycle benchmark is :mod:`hil_suspension.benchmarks.ecu`.
Each returns ``(report, lines)``: a JSON-ready dict and the text ``hil bench`` prints.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.metrics import rms, vehicle_metrics
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS
from hil_suspension.plant.road import make_road
from hil_suspension.plant.weighting import wk_rms

from hil_suspension.dbc import Contract
from hil_suspension.sim.batch import metric_outputs, output_matrices, simulate_batch
from hil_suspension.sim.offline import close_loop, road_delays, road_velocity, simulate

from hil_suspension.benchmarks.common import BenchArgumentError, Limit, check_limits, verdict

#: targets of ``hil bench offline``
TARGET_RTF = 2000.0
TARGET_IVP_RATIO = 50.0
TARGET_BATCH_RTF = 100_000.0
AGREE_TOL = 0.01  # relative difference of body accel RMS counted as agreement

CHECK_OUTPUTS = ("body_accel", "tire_deflection_front", "tire_deflection_rear")

#: ranges of :func:`bench_offline`'s arguments
OFFLINE_LIMITS = {
    "duration": Limit(0.0, 3600.0, "s", whole=False, above=True),
    "batch": Limit(1, 4096, "scenarios"),
    "dt": Limit(1e-4, 0.1, "s", whole=False),
    "repeats": Limit(1, 100, "runs"),
    "ivp_slice": Limit(0.0, 3600.0, "s", whole=False, above=True),
}
#: most steps of one offline run: its outputs (some 20 series of 8 bytes a step) are kept in memory
MAX_OFFLINE_STEPS = 4_000_000

def _best_of(fn: Callable[[], Any], repeats: int, budget: float) -> tuple[float, Any]:
    """Best wall time (time.perf_counter) of up to ``repeats`` calls; stops after ``budget`` s."""
    best, out, spent = float("inf"), None, 0.0
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        el = time.perf_counter() - t0
        best, spent = min(best, el), spent + el
        if spent > budget:
            break
    return best, out


def _summary(y: dict[str, np.ndarray], fs: float) -> dict[str, float]:
    return {
        "body_accel_rms": rms(y["body_accel"]),
        "body_accel_wk_rms": wk_rms(y["body_accel"], fs, settle=0.0),
        "tire_deflection_rms_front": rms(y["tire_deflection_front"]),
        "tire_deflection_rms_rear": rms(y["tire_deflection_rear"]),
    }


def _fmt_metrics(m: dict[str, float]) -> str:
    return (f"body acc {m['body_accel_rms']:.5f} m/s², Wk {m['body_accel_wk_rms']:.5f} m/s², "
            f"tyre defl front {m['tire_deflection_rms_front'] * 1e3:.4f} mm, "
            f"rear {m['tire_deflection_rms_rear'] * 1e3:.4f} mm")


def sensor_cycle_s(dbc: str | Path | None = None) -> float:
    """The DBC's sensor cycle time (``SENS_FRONT``), s: the step of the offline benchmark."""
    return Contract.load(dbc).cycle_time_s("SENS_FRONT")


def bench_offline(duration: float = 600.0, batch: int = 256, dt: float | None = None, repeats: int = 3,
                  ivp_slice: float = 20.0, names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """``duration`` simulated seconds at step ``dt`` (default :func:`sensor_cycle_s`), the best of
    ``repeats`` where cheap, solve_ivp timed on at most ``ivp_slice`` s; a batch of ``batch``
    scenarios. Returns the report and its lines.

    Each argument is checked against :data:`OFFLINE_LIMITS` first (a
    :class:`~hil_suspension.benchmarks.common.BenchArgumentError` naming it, as ``names`` calls it)."""
    from scipy.integrate import solve_ivp
    from scipy.signal import lsim

    given = check_limits(OFFLINE_LIMITS, dict(duration=duration, batch=batch, dt=dt, repeats=repeats,
                                              ivp_slice=ivp_slice), names)
    duration, batch, repeats, ivp_slice = given["duration"], given["batch"], given["repeats"], given["ivp_slice"]
    dt = float(sensor_cycle_s() if given["dt"] is None else given["dt"])
    n = int(round(duration / dt))
    if n > MAX_OFFLINE_STEPS or n < 2:
        name = (names or {}).get
        raise BenchArgumentError(f"{name('duration', 'duration')} {duration:g} s at {name('dt', 'dt')} {dt:g} s "
                                 f"is {n} steps; allowed: 2 to {MAX_OFFLINE_STEPS} (each step's outputs are "
                                 f"kept in memory)")
    fs = 1.0 / dt
    params = HALF_CARS["iwm"]
    law = make_law("groundhook", c_grd=5000.0)
    road = make_road("paper", speed=20.0, seed=0)
    zr = road.profiles(dt, n, road_delays(params, road.speed))
    model = build_model(params)
    lines = [f"hil bench offline: half car, IWM, groundhook c_grd = 5000 N s/m, {road.label}, {duration:g} s "
             f"at dt = {dt * 1e3:g} ms; batch of {batch} scenarios"]
    rep: dict[str, Any] = {"duration": duration, "dt": dt, "scenario": "half/iwm/groundhook c_grd=5000/paper"}

    # --- ours: close_loop + simulate + metrics
    def ours_once():
        loop = close_loop(model, law, dt)
        res = simulate(loop, zr)
        return loop, res, vehicle_metrics(res.outputs, res.corners, res.static_loads, dt)

    t_ours, (loop, res, m_ours) = _best_of(ours_once, repeats, budget=10.0)
    rtf = duration / t_ours
    ours = _summary({k: res[k] for k in CHECK_OUTPUTS}, fs)
    rep["offline"] = {"seconds": t_ours, "rtf": rtf, "metrics": ours}
    lines.append(f"sim.offline    {t_ours:8.3f} s   real-time factor {rtf:10.0f}x   "
                 f"(target >= {TARGET_RTF:g}x: {verdict(rtf >= TARGET_RTF)})")
    lines.append(f"  metrics: {_fmt_metrics(ours)}")

    # --- the same loop in continuous time: x' = (A + Bc K) x + (Br + Bc Kr) w, w held per step
    plant = loop.plant
    Ac = plant.A + plant.Bc @ loop.K
    Bc = plant.Br + plant.Bc @ loop.Kr
    Cy, Dy = output_matrices(loop, CHECK_OUTPUTS)
    W = road_velocity(zr, dt)  # (nw, n)
    t = np.arange(n) * dt

    t0 = time.perf_counter()
    _, y_lsim, _ = lsim((Ac, Bc, Cy, Dy), W.T, t, interp=False)
    t_lsim = time.perf_counter() - t0
    y_lsim = np.atleast_2d(y_lsim.T) if y_lsim.ndim > 1 else y_lsim[None]
    lsim_m = _summary(dict(zip(CHECK_OUTPUTS, y_lsim)), fs)
    rep["lsim"] = {"seconds": t_lsim, "rtf": duration / t_lsim, "ratio": t_lsim / t_ours, "metrics": lsim_m}

    # solve_ivp in the coordinates xa = x - Br zr (tyre deflection -> wheel position), so that
    # the right-hand side sees the piecewise-linear road zr(t) (continuous) rather than its
    # velocity, which jumps every step and would be smeared by RK45 steps that straddle a jump:
    #   xa' = Ac xa + (Ac Br) zr(t) + (Bc Kr) w(t),   x = xa + Br zr   (Br: plant road input)
    n_ivp = max(2, min(n, int(round(float(ivp_slice) / dt))))  # at least two samples to integrate between
    Wt, Zt = W[:, :n_ivp], zr[:, :n_ivp + 1]
    Br = plant.Br
    AcBr, BcKr = Ac @ Br, plant.Bc @ loop.Kr
    has_kr = bool(np.any(BcKr))

    def rhs(tt: float, xa: np.ndarray) -> np.ndarray:
        k = min(int(tt * fs + 1e-9), n_ivp - 1)
        z = Zt[:, k] + (tt - k * dt) * Wt[:, k]  # road held at velocity w_k over step k
        dx = Ac @ xa + AcBr @ z
        return dx + BcKr @ Wt[:, k] if has_kr else dx

    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, t[n_ivp - 1]), np.zeros(plant.n_states), method="RK45",
                    t_eval=t[:n_ivp], max_step=dt)
    t_ivp_slice = time.perf_counter() - t0
    x_ivp = sol.y + Br @ Zt[:, :n_ivp]
    scaled = n_ivp < n
    t_ivp = t_ivp_slice * n / n_ivp
    y_ivp = Cy @ x_ivp + Dy @ Wt
    ivp_m = _summary(dict(zip(CHECK_OUTPUTS, y_ivp)), fs)
    ours_slice = _summary({k: res[k][:n_ivp] for k in CHECK_OUTPUTS}, fs)
    ratio_ivp = t_ivp / t_ours
    rep["solve_ivp"] = {"seconds": t_ivp, "measured_seconds": t_ivp_slice, "simulated": n_ivp * dt,
                        "scaled": scaled, "ratio": ratio_ivp, "metrics": ivp_m,
                        "offline_metrics_same_slice": ours_slice, "status": sol.message}
    lines.append(f"solve_ivp RK45 {t_ivp:8.3f} s   ours is {ratio_ivp:8.1f}x faster   "
                 f"(target >= {TARGET_IVP_RATIO:g}x: {verdict(ratio_ivp >= TARGET_IVP_RATIO)})"
                 + (f"   [measured {t_ivp_slice:.3f} s over the first {n_ivp * dt:g} s, "
                    f"scaled linearly to {duration:g} s]" if scaled else ""))
    lines.append(f"  metrics{' (first %g s)' % (n_ivp * dt) if scaled else ''}: {_fmt_metrics(ivp_m)}")
    if scaled:
        lines.append(f"  offline, same {n_ivp * dt:g} s: {_fmt_metrics(ours_slice)}")
    lines.append(f"signal.lsim    {t_lsim:8.3f} s   ours is {t_lsim / t_ours:8.1f}x faster")
    lines.append(f"  metrics: {_fmt_metrics(lsim_m)}")
    d_ivp = abs(ivp_m["body_accel_rms"] / ours_slice["body_accel_rms"] - 1)
    d_lsim = abs(lsim_m["body_accel_rms"] / ours["body_accel_rms"] - 1)
    agree = d_ivp <= AGREE_TOL and d_lsim <= AGREE_TOL
    rep["agreement"] = {"body_accel_rms_rel_diff_solve_ivp": d_ivp, "body_accel_rms_rel_diff_lsim": d_lsim,
                        "tolerance": AGREE_TOL, "agree": agree}
    lines.append(f"  body accel RMS vs offline: solve_ivp {d_ivp * 100:.3f} %, lsim {d_lsim * 100:.3f} % "
                 f"(continuous feedback vs 1 kHz sampled; within {AGREE_TOL * 100:g} %: {verdict(agree)})")

    # --- batch: gains x variants x roads
    n_gains = max(1, batch // 4)
    gains = np.linspace(0.0, 8000.0, n_gains)
    roads = ("paper", "iso:C")
    t0 = time.perf_counter()
    loops = [close_loop(build_model(HALF_CARS[v]), make_law("groundhook", c_grd=float(g)), dt)
             for v in ("normal", "iwm") for g in gains]
    t_build = time.perf_counter() - t0
    t_batch, n_sim = 0.0, 0
    for spec in roads:
        rd = make_road(spec, speed=20.0, seed=0)
        zb = rd.profiles(dt, n, road_delays(params, rd.speed))
        t0 = time.perf_counter()
        out = simulate_batch(loops, zb, metric_outputs(loops[0]))
        t_batch += time.perf_counter() - t0
        n_sim += int(out["stable"].sum())
    agg = n_sim * duration / t_batch
    rep["batch"] = {"scenarios": len(loops) * len(roads), "simulated": n_sim, "gains": n_gains,
                    "seconds": t_batch, "build_seconds": t_build, "aggregate_rtf": agg,
                    "per_scenario_step_ns": t_batch / (n_sim * n) * 1e9 if n_sim else None}
    lines.append(f"batch {len(loops) * len(roads)} scenarios ({n_gains} gains x 2 variants x 2 roads, "
                 f"{n_sim} stable) in {t_batch:.3f} s (+{t_build:.3f} s closing the loops): "
                 f"aggregate real-time factor {agg:10.0f}x   (target >= {TARGET_BATCH_RTF:g}x: "
                 f"{verdict(agg >= TARGET_BATCH_RTF)}); "
                 f"{rep['batch']['per_scenario_step_ns']:.1f} ns per scenario-step")
    rep["targets"] = {
        "offline_rtf": {"target": TARGET_RTF, "measured": rtf, "pass": rtf >= TARGET_RTF},
        "solve_ivp_ratio": {"target": TARGET_IVP_RATIO, "measured": ratio_ivp, "pass": ratio_ivp >= TARGET_IVP_RATIO},
        "batch_aggregate_rtf": {"target": TARGET_BATCH_RTF, "measured": agg, "pass": agg >= TARGET_BATCH_RTF},
    }
    return rep, lines
