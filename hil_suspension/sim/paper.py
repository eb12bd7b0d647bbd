"""``hil paper``: the reference paper's figures and claims, regenerated offline.

Four cases per model (quarter car, half car): ``normal_passive``, ``iwm_passive``,
``iwm_groundhook``, ``iwm_skyhook``, each with ideal state feedback sampled at the
DBC's sensor rate (1 kHz), on each road asked for (by default the paper-faithful
random road and ISO 8608 class C at 20 m/s).  Writes the figures IV, V, VII, VIII,
XII, XIII and XIV as PNGs, a readable table and ``paper.json`` with every case and
every claim.

Road.  The paper's random road is run on consecutive seeds (each run as long as
--duration) until the realised standard deviation of all of them together is within
1 % of its nominal value (10 mm), at most 10 seeds, or on --road-seeds seeds; every
metric is the RMS over all seeds, the figures show the first seed.  The realised
standard deviation is in the table and the JSON.

Gains.  The paper gives ``c_grd = 5000`` (quarter car) and ``10000`` (half car)
and no sky-hook gain.  The half car at ``c_grd = 10000`` is just unstable in the
re-derived model: two body modes (near 0.75 and 0.82 Hz) get slightly negative
damping from the actuator's reaction and grow e-fold about every 110 s.  So the
half-car ground-hook case runs at the quarter car's 5000, and the paper's gain is
its own case, simulated as a finite-horizon transient over the seconds the figures
show (--window, 10 s, as long as the paper's figures) and labelled with its growth
rate, its growing modes and the gain where stability ends; the claims judged on it
compare every case over those same seconds and say so.  The sky-hook gain ``c_sky = 2500`` N s/m is this
project's choice, so the claims on sky-hook are also swept over c_sky from 0 to
8000 N s/m and reported with the gain range(s) where they hold.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from hil_suspension.dbc.values import ConfigError, check_int, check_number
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.metrics import vehicle_metrics
from hil_suspension.plant.params import HALF_CARS, QUARTER_CARS
from hil_suspension.plant.road import PaperRandomRoad, make_road

from hil_suspension.sim.batch import closed_loop_matrices
from hil_suspension.sim.figures import write_figures
from hil_suspension.sim.offline import ClosedLoop, OfflineRun, check_run, road_delays, run_offline, simulate
from hil_suspension.sim.sweep import check_steps, pool, stability_limit, sweep_gain

DEFAULT_ROADS = ("paper", "iso:C")
PAPER_HALF_CAR_C_GRD = 10_000.0
#: most steps of one case: every case's outputs (some 30 series of 8 bytes a step) are kept until the
#: figures are drawn, a dozen cases or more, so 500 000 steps (500 s at 1 ms) are some 1.5 GB
MAX_CASE_STEPS = 500_000

#: claim thresholds: "barely changes" = within 10 %, "near normal" = at most 10 % above,
#: "worsens" / "improves" = by more than 5 %.
BARELY = 0.10
NEAR = 0.10
CHANGE = 0.05

#: a road with a nominal standard deviation (the paper's) is run on consecutive seeds until the
#: realised std of all of them is within this fraction of the nominal, on at most MAX_AUTO_SEEDS
ROAD_STD_TOLERANCE = 0.01
MAX_AUTO_SEEDS = 10
MAX_ROAD_SEEDS = 100
#: an unstable linear case is still simulated, as a finite-horizon transient, when its sampled loop
#: grows by at most this many e-folds over the run; beyond, its numbers would be the growth only
MAX_TRANSIENT_EFOLDS = 3.0
#: the gain the paper does not give, by claim role: (gain, unit); swept over PaperSetup.c_sky_sweep
SWEPT_ROLES = {"sky": ("c_sky", "N s/m")}


@dataclass(frozen=True)
class Case:
    name: str
    variant: str  # 'normal' or 'iwm'
    law: str
    gains: dict[str, float]


def cases(c_grd_quarter: float, c_grd_half: float, c_sky: float) -> dict[str, list[Case]]:
    def four(c_grd: float) -> list[Case]:
        return [
            Case("normal_passive", "normal", "passive", {}),
            Case("iwm_passive", "iwm", "passive", {}),
            Case("iwm_groundhook", "iwm", "groundhook", {"c_grd": c_grd}),
            Case("iwm_skyhook", "iwm", "skyhook", {"c_sky": c_sky}),
        ]

    half = four(c_grd_half)
    if c_grd_half != PAPER_HALF_CAR_C_GRD:
        half.append(Case("iwm_groundhook_paper_gain", "iwm", "groundhook", {"c_grd": PAPER_HALF_CAR_C_GRD}))
    return {"quarter": four(c_grd_quarter), "half": half}


def _tire_keys(model: str) -> list[str]:
    return ["tire_deflection_rms"] if model == "quarter" else ["tire_deflection_rms_front", "tire_deflection_rms_rear"]


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b else float("nan")


# ------------------------------------------------------------------------------------------------
# the claims: each a test on the metrics of the cases playing its roles

ACC = "body_accel_rms"
ROLES = {"normal": "normal_passive", "iwm": "iwm_passive", "gh": "iwm_groundhook", "sky": "iwm_skyhook"}
Metrics = dict[str, dict[str, float]]


def _barely(m: Metrics, n: dict[str, str], tires: list[str]):
    a, b = m[n["iwm"]][ACC], m[n["normal"]][ACC]
    r = _ratio(a, b)
    return abs(r - 1) <= BARELY, {n["normal"]: b, n["iwm"]: a, "ratio": r, "tolerance": BARELY}


def _tyres(a: str, b: str, pred: Callable[[float], bool]):
    def test(m: Metrics, n: dict[str, str], tires: list[str]):
        nums, ok = {}, True
        for t in tires:
            r = _ratio(m[n[a]][t], m[n[b]][t])
            nums[t] = {n[a]: m[n[a]][t], n[b]: m[n[b]][t], "ratio": r}
            ok &= pred(r)
        return ok, nums
    return test


def _gh_restores(m: Metrics, n: dict[str, str], tires: list[str]):
    nums, ok = {}, True
    for t in tires:
        gh, nn, ip = m[n["gh"]][t], m[n["normal"]][t], m[n["iwm"]][t]
        r = _ratio(gh, nn)
        nums[t] = {n["gh"]: gh, n["normal"]: nn, n["iwm"]: ip, "ratio_to_normal": r}
        ok &= r <= 1 + NEAR and gh < ip
    return ok, nums


def _acc(a: str, b: str, pred: Callable[[float], bool]):
    def test(m: Metrics, n: dict[str, str], tires: list[str]):
        r = _ratio(m[n[a]][ACC], m[n[b]][ACC])
        return pred(r), {n[a]: m[n[a]][ACC], n[b]: m[n[b]][ACC], "ratio": r}
    return test


#: (id, text, roles, test, threshold in words)
CLAIMS = [
    ("iwm_barely_changes_body_accel", "the in-wheel motor barely changes body acceleration", ("normal", "iwm"),
     _barely, f"ratio within {BARELY:.0%} of 1"),
    ("iwm_worsens_tire_deflection", "the in-wheel motor worsens tyre deflection", ("normal", "iwm"),
     _tyres("iwm", "normal", lambda r: r > 1 + CHANGE), f"ratio > {1 + CHANGE:g}"),
    ("groundhook_restores_tire_deflection", "ground-hook brings IWM tyre deflection back near normal passive",
     ("normal", "iwm", "gh"), _gh_restores, f"ratio to normal <= {1 + NEAR:g} and below IWM passive"),
    ("groundhook_worsens_comfort", "ground-hook worsens comfort (body acceleration)", ("iwm", "gh"),
     _acc("gh", "iwm", lambda r: r > 1 + CHANGE), f"ratio > {1 + CHANGE:g}"),
    ("skyhook_improves_comfort", "sky-hook improves comfort (body acceleration)", ("iwm", "sky"),
     _acc("sky", "iwm", lambda r: r < 1 - CHANGE), f"ratio < {1 - CHANGE:g}"),
    ("skyhook_no_road_holding_gain", "sky-hook does not improve road holding (tyre deflection)", ("iwm", "sky"),
     _tyres("sky", "iwm", lambda r: r >= 1 - CHANGE), f"ratio >= {1 - CHANGE:g}"),
]


def claim_holds(cid: str, model: str, metrics: Metrics, roles: dict[str, str] | None = None) -> tuple[bool, dict]:
    """Whether claim ``cid`` holds on ``metrics`` (case name -> metrics), with its numbers; ``roles``
    maps the claim's roles (normal, iwm, gh, sky) to case names (default :data:`ROLES`)."""
    _, _, _, test, _ = next(c for c in CLAIMS if c[0] == cid)
    holds, numbers = test(metrics, {**ROLES, **(roles or {})}, _tire_keys(model))
    return bool(holds), numbers


def _span(values: np.ndarray, unit: str) -> str:
    step = f", step {values[1] - values[0]:g}" if len(values) > 1 else ""
    return f"{values[0]:g}..{values[-1]:g} {unit} swept{step}"


def holding_ranges(values: Sequence[float], holds: Sequence[bool]) -> list[tuple[float, float]]:
    """The runs of consecutive swept values where the claim holds, as (first, last) values."""
    out: list[tuple[float, float]] = []
    start = None
    for i, ok in enumerate(list(holds) + [False]):
        if ok and start is None:
            start = i
        elif not ok and start is not None:
            out.append((float(values[start]), float(values[i - 1])))
            start = None
    return out


def _gain_verdict(cid: str, model: str, role: str, swept: dict[str, Any], chosen: float) -> dict[str, Any]:
    gain, unit = SWEPT_ROLES[role]
    values = np.asarray(swept["values"])
    holds = [m is not None and claim_holds(cid, model, {ROLES["iwm"]: swept["passive"], ROLES[role]: m})[0]
             for m in swept["metrics"]]
    ranges = holding_ranges(values, holds)
    where = ", ".join(f"{a:g}" if a == b else f"{a:g}..{b:g}" for a, b in ranges)
    text = (f"holds for {gain} in {where} {unit}" if ranges else f"holds for no {gain}") + f" ({_span(values, unit)})"
    return {"gain": gain, "unit": unit, "values": values.tolist(), "holds": holds, "ranges": ranges,
            "chosen": chosen, "verdict": text}


def evaluate_claims(model: str, road: str, res: dict[str, dict[str, Any]],
                    swept: dict[str, dict[str, Any]] | None = None,
                    horizon: Metrics | None = None) -> list[dict[str, Any]]:
    """The paper's claims for one model and road, each with its numbers.

    ``res`` maps case names to their entries (``metrics``, ``gains``, ``transient`` if unstable);
    ``swept`` maps a role of :data:`SWEPT_ROLES` to the sweep of its gain (:func:`sweep_gain`): a claim
    on that role is then judged by the gain range(s) where it holds. A claim on a case simulated as
    a finite-horizon transient is judged on ``horizon`` (every case's metrics over the transient's
    seconds) and says so. The ground-hook claims are judged again on the paper's half-car gain when
    that is its own case.
    """
    full = {k: v.get("metrics") for k, v in res.items()}
    swept = swept or {}
    variants: list[tuple[str, dict[str, str]]] = [("", {})]
    if "iwm_groundhook_paper_gain" in res:
        variants.append(("_paper_gain", {"gh": "iwm_groundhook_paper_gain"}))
    claims: list[dict[str, Any]] = []
    for suffix, override in variants:
        roles = {**ROLES, **override}
        for cid, text, needs, test, threshold in CLAIMS:
            if suffix and "gh" not in needs:
                continue
            names = [roles[r] for r in needs]
            transient = {c: res[c]["transient"] for c in names if res[c].get("transient")}
            m = horizon if transient and horizon else full
            claim: dict[str, Any] = {"id": cid + suffix, "claim": text, "model": model, "road": road,
                                     "threshold": threshold}
            if suffix:
                claim["claim"] = f"{text}, at the paper's c_grd = {PAPER_HALF_CAR_C_GRD:g}"
            missing = [c for c in names if m.get(c) is None]
            if missing:
                claim.update(holds=False, verdict="does not hold", reason=f"case(s) {missing} unstable, not simulated")
                claims.append(claim)
                continue
            holds, numbers = test(m, roles, _tire_keys(model))
            claim.update(holds=bool(holds), numbers=numbers, verdict="holds" if holds else "does not hold")
            if transient:
                claim["judged_on_transient"] = {c: t["label"] for c, t in transient.items()}
                claim["reason"] = "judged on a finite-horizon transient: " + "; ".join(
                    f"{c} grows e-fold every {t['growth_time_s']:.0f} s" for c, t in transient.items()) + (
                    f"; every case over the same first {next(iter(transient.values()))['horizon_s']:g} s")
            role = next((r for r in needs if r in swept), None)
            if role is not None:
                g = _gain_verdict(cid, model, role, swept[role], res[roles[role]]["gains"][SWEPT_ROLES[role][0]])
                g["holds_at_chosen"] = bool(holds)
                claim.update(holds=bool(g["ranges"]), verdict=g["verdict"], gain_range=g)
            claims.append(claim)
    return claims


# ------------------------------------------------------------------------------------------------
# an unstable case: its growing modes, its growth rate, where its stability ends


def growing_modes(loop: ClosedLoop) -> dict[str, Any]:
    """The growing modes of a linear ``loop``: frequency (Hz), Re(lambda) (1/s) and e-fold time (s) of
    each, for the feedback applied continuously and for the loop sampled at ``loop.dt`` (eigenvalues
    mu, lambda = ln(mu) / dt: what a simulation grows with); the largest growth rate of each."""
    sampled = np.log(np.linalg.eigvals(closed_loop_matrices(loop)[0]).astype(complex)) / loop.dt

    def modes(lams: np.ndarray) -> list[dict[str, float]]:
        out = [{"freq_hz": float(abs(lam) / (2 * np.pi)), "re_lambda": float(lam.real),
                "growth_time_s": float(1.0 / lam.real)} for lam in lams if lam.real > 0 and lam.imag >= 0]
        return sorted(out, key=lambda d: d["freq_hz"])

    return {"continuous": modes(loop.stability.eigenvalues), "sampled": modes(sampled),
            "continuous_rate": loop.stability.max_real_part, "sampled_rate": float(sampled.real.max())}


def transient_info(loop: ClosedLoop, case: Case, horizon: float) -> dict[str, Any]:
    """What is said of an unstable case run over ``horizon`` s: its growing modes, e-fold time, the
    e-folds over the horizon, the stability limit of its gain, whether it is simulated (a linear loop
    growing at most :data:`MAX_TRANSIENT_EFOLDS` over the horizon), and its label."""
    if loop.K is None:
        return {"label": "unstable, not simulated", "simulated": False}
    g = growing_modes(loop)
    rate = g["sampled_rate"]
    tau = 1.0 / rate if rate > 0 else float("inf")
    efolds = max(rate, 0.0) * horizon
    simulated = bool(efolds <= MAX_TRANSIENT_EFOLDS)
    if simulated:
        label = f"unstable: finite-horizon transient of {horizon:g} s, grows e-fold every {tau:.0f} s"
    else:
        label = (f"unstable: grows e-fold every {tau:.3g} s, {efolds:.3g} e-folds over {horizon:g} s "
                 f"(more than {MAX_TRANSIENT_EFOLDS:g}), not simulated")
    return {"label": label, "simulated": simulated, "horizon_s": horizon, "growth_rate": rate,
            "growth_time_s": tau, "efolds_over_horizon": efolds, "continuous_growth_rate": g["continuous_rate"],
            "continuous_growth_time_s": 1.0 / g["continuous_rate"] if g["continuous_rate"] > 0 else float("inf"),
            "growing_modes": g["continuous"], "growing_modes_sampled": g["sampled"],
            "stability_limit": stability_limit(loop, case.law, *next(iter(case.gains.items())))
            if len(case.gains) == 1 else None}


# ------------------------------------------------------------------------------------------------
# roads, cases, sweeps


def road_seeds(spec: str, duration: float, dt: float, speed: float, seed: int,
               count: int | None = None) -> tuple[list[Any], dict[str, Any]]:
    """The roads a case of road ``spec`` runs on, and what is said of them.

    A road with a nominal standard deviation (the paper's) takes ``count`` consecutive seeds from
    its own, or (``count=None``) as many as make the realised std of all their front-wheel profiles
    together within :data:`ROAD_STD_TOLERANCE` of nominal, at most :data:`MAX_AUTO_SEEDS`. Any
    other road runs once. The report has the seeds, the road length, the realised and nominal std."""
    road = make_road(spec, speed=speed, seed=seed)
    n = int(round(duration / dt))
    nominal = float(road.std) if isinstance(road, PaperRandomRoad) else None
    roads, total, sq, count_all = [], 0.0, 0.0, 0
    limit = count or (MAX_AUTO_SEEDS if nominal is not None else 1)
    realised = float("nan")
    for i in range(limit):
        r = replace(road, seed=road.seed + i) if nominal is not None else road
        z = r.profiles(dt, n)[0, :n]
        roads.append(r)
        total, sq, count_all = total + z.sum(), sq + (z * z).sum(), count_all + z.size
        realised = float(np.sqrt(max(sq / count_all - (total / count_all) ** 2, 0.0)))
        if count is None and (nominal is None or abs(realised - nominal) <= ROAD_STD_TOLERANCE * nominal):
            break
    info = {"label": road.label, "seeds": [int(getattr(r, "seed", seed)) for r in roads],
            "road_length_s": duration * len(roads), "realised_std": realised, "nominal_std": nominal}
    if nominal is not None:
        info["std_error"] = realised / nominal - 1 if nominal else 0.0
        info["within_tolerance"] = bool(abs(realised - nominal) <= ROAD_STD_TOLERANCE * nominal)
        info["tolerance"] = ROAD_STD_TOLERANCE
    return roads, info


def run_case(params: Any, case: Case, roads: Sequence[Any], duration: float, dt: float,
             horizon: float | None = None) -> tuple[OfflineRun, dict[str, float] | None, dict[str, Any] | None]:
    """``case`` on each of ``roads`` (:func:`road_seeds`) for ``duration`` s: the first road's run (for
    the figures), the metrics of all of them (:func:`hil_suspension.sim.sweep.pool`) and, for an unstable loop, its
    :func:`transient_info`: it is then run over ``horizon`` s (default ``duration``), simulated anyway
    when it grows little over that."""
    law = make_law(case.law, **case.gains)
    first, info, metrics = None, None, []
    for road in roads:
        run = run_offline(params, law, road, duration, dt)
        if not run.stable:
            span = duration if horizon is None else min(horizon, duration)
            info = info or transient_info(run.loop, case, span)
            if info["simulated"]:
                zr = road.profiles(dt, int(round(span / dt)), road_delays(params, road.speed))
                res = simulate(run.loop, zr, allow_unstable=True)
                run = OfflineRun(run.loop, zr, res, vehicle_metrics(res.outputs, res.corners, res.static_loads, dt))
        first = first or run
        metrics.append(run.metrics)
    assert first is not None
    return first, pool(metrics), info


@dataclass(frozen=True)
class PaperSetup:
    """What :func:`run_paper` and :func:`reproduce` are asked, checked when built.

    ``dt=None`` is the DBC's sensor cycle time (:func:`hil_suspension.sim.offline.contract_dt`);
    ``inertia=None`` the half car's ``ms*lf*lr``; ``window`` the seconds shown in the figures;
    ``road_seeds`` the seeds of a road with a nominal std (:func:`road_seeds`; ``None``: enough for
    its std); ``c_sky_sweep`` the (first, last, step) values of c_sky swept for the sky-hook claims.
    A bad value is one :class:`hil_suspension.dbc.values.ConfigError` naming it.
    """

    roads: tuple[str, ...] = DEFAULT_ROADS
    duration: float = 60.0
    dt: float | None = None
    seed: int = 0
    speed: float = 20.0
    c_grd_quarter: float = 5000.0
    c_grd_half: float = 5000.0
    c_sky: float = 2500.0
    inertia: float | None = None
    window: float = 10.0
    road_seeds: int | None = None
    c_sky_sweep: tuple[float, float, float] = (0.0, 8000.0, 100.0)

    def __post_init__(self) -> None:
        roads = (self.roads,) if isinstance(self.roads, str) else tuple(self.roads)
        if not roads:
            raise ConfigError("roads: expected at least one road spec, got none")
        duration, dt, speed, seed = check_run(self.duration, self.dt, speed=self.speed, seed=self.seed)
        check_steps(duration, dt, MAX_CASE_STEPS, "every case's outputs are kept until the figures are drawn")
        checked: dict[str, Any] = {"roads": roads, "duration": duration, "dt": dt, "speed": speed, "seed": seed}
        for name in ("c_grd_quarter", "c_grd_half", "c_sky"):
            checked[name] = check_number(getattr(self, name), name, unit="N s/m", nonnegative=True)
        if self.inertia is not None:
            checked["inertia"] = check_number(self.inertia, "inertia", unit="kg m^2", positive=True)
        checked["window"] = check_number(self.window, "window", unit="s", positive=True)
        if self.road_seeds is not None:
            checked["road_seeds"] = check_int(self.road_seeds, "road_seeds", low=1, high=MAX_ROAD_SEEDS)
        lo, hi, step = (check_number(v, f"c_sky_sweep {w}", unit="N s/m", nonnegative=True)
                        for v, w in zip(self.c_sky_sweep, ("first", "last", "step")))
        if not (hi > lo and step > 0 and (hi - lo) / step <= 1000):
            raise ConfigError(f"c_sky_sweep: expected first < last and 1 to 1000 steps, got {self.c_sky_sweep}")
        checked["c_sky_sweep"] = (lo, hi, step)
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    def sweep_values(self) -> np.ndarray:
        lo, hi, step = self.c_sky_sweep
        return lo + step * np.arange(int(np.floor((hi - lo) / step + 1e-9)) + 1)


def _vehicles(setup: PaperSetup) -> dict[str, dict[str, Any]]:
    vehicles = {"quarter": QUARTER_CARS, "half": HALF_CARS}
    if setup.inertia is not None:
        vehicles["half"] = {k: replace(v, inertia=setup.inertia) for k, v in HALF_CARS.items()}
    return vehicles


def run_paper(setup: PaperSetup, progress: Callable[[int], object] | None = None,
              ) -> tuple[dict[str, Any], dict[tuple[str, str, str], OfflineRun]]:
    """Every case of :func:`cases` on every road, and the sweeps of the gains the paper does not
    give: the JSON-ready report and the runs (first seed) by ``(model, road spec, case name)``;
    ``progress(1)`` after each case and each sweep."""
    vehicles = _vehicles(setup)
    duration, dt, seed, speed = setup.duration, setup.dt, setup.seed, setup.speed
    roads = {spec: road_seeds(spec, duration, dt, speed, seed, setup.road_seeds) for spec in setup.roads}
    report: dict[str, Any] = {
        "dt": dt, "duration": duration, "seed": seed, "speed": speed,
        "pitch_inertia": vehicles["half"]["normal"].pitch_inertia,
        "roads": {spec: info for spec, (_, info) in roads.items()},
        "models": {}, "claims": [],
    }
    runs: dict[tuple[str, str, str], OfflineRun] = {}
    for model, model_cases in cases(setup.c_grd_quarter, setup.c_grd_half, setup.c_sky).items():
        report["models"][model] = {}
        for spec, (seeded, info) in roads.items():
            res: dict[str, dict[str, Any]] = {}
            for case in model_cases:
                run, metrics, transient = run_case(vehicles[model][case.variant], case, seeded, duration, dt,
                                                   setup.window)
                runs[(model, spec, case.name)] = run
                if progress is not None:
                    progress(1)
                res[case.name] = {
                    "variant": case.variant, "law": case.law, "gains": case.gains, "seeds": info["seeds"],
                    "stability": run.loop.stability.to_dict(), "metrics": metrics,
                }
                if transient is not None:
                    res[case.name]["transient"] = transient
                if metrics:
                    res[case.name].update(metrics)
            swept = {}
            for role, (gain, _) in SWEPT_ROLES.items():
                case = next(c for c in model_cases if c.name == ROLES[role])
                swept[role] = sweep_gain(vehicles[model][case.variant], case.law, gain, setup.sweep_values(),
                                         seeded, duration, dt)
                if progress is not None:
                    progress(1)
            entry = report["models"][model][spec] = {"road": info["label"], "cases": res, "sweeps": swept}
            short = {name: c for name, c in res.items() if c.get("transient")}
            if any(c["transient"]["simulated"] for c in short.values()):
                # the cases a transient is compared with, over the same first seconds of the same roads
                span = min(setup.window, duration)
                short.update({c.name: {"metrics": run_case(vehicles[model][c.variant], c, seeded, span, dt)[1]}
                              for c in model_cases if c.name not in short})
                entry["horizon"] = {"seconds": span, "metrics": {k: v["metrics"] for k, v in short.items()}}
            report["claims"] += evaluate_claims(model, spec, res, swept, entry.get("horizon", {}).get("metrics"))
    return report, runs


FIGURES = [
    # (figure id, model, output, cases, title); a case not run (the paper gain when it is the main one) is left out
    ("IV", "quarter", "body_accel", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Quarter car: body acceleration"),
    ("V", "quarter", "tire_deflection_wheel", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Quarter car: tyre deflection"),
    ("VII", "quarter", "body_accel", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_skyhook"], "Quarter car: body acceleration, with sky-hook"),
    ("VIII", "quarter", "tire_deflection_wheel", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_skyhook"], "Quarter car: tyre deflection, with sky-hook"),
    ("XII", "half", "body_accel", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_groundhook_paper_gain"], "Half car: body acceleration at the CG"),
    ("XIII", "half", "tire_deflection_front", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_groundhook_paper_gain"], "Half car: front tyre deflection"),
    ("XIV", "half", "tire_deflection_rear", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_groundhook_paper_gain"], "Half car: rear tyre deflection"),
]


def _counts(report: dict[str, Any]) -> tuple[int, int, int]:
    claims = report["claims"]
    return (sum(c["holds"] for c in claims), sum("gain_range" in c for c in claims),
            sum("judged_on_transient" in c for c in claims))


def headline(report: dict[str, Any]) -> str:
    """One line: how many of the paper's claims hold, on what runs."""
    n_hold, n_gain, n_transient = _counts(report)
    cases = sum(len(r["cases"]) for roads in report["models"].values() for r in roads.values())
    roads = sorted({spec for roads in report["models"].values() for spec in roads})
    return (f"hil paper: {n_hold} of {len(report['claims'])} claims of the paper hold ({n_gain} judged by gain "
            f"range, {n_transient} on a transient); {cases} cases "
            f"(quarter and half car) on {len(roads)} road(s) ({', '.join(roads)}), {report['duration']:g} s each "
            f"at dt {report['dt'] * 1e3:g} ms and {report['speed']:g} m/s")


def case_count(setup: PaperSetup) -> int:
    """Cases :func:`run_paper` simulates for ``setup`` (every road)."""
    return sum(len(c) for c in cases(setup.c_grd_quarter, setup.c_grd_half, setup.c_sky).values()) * len(setup.roads)


def road_line(info: dict[str, Any]) -> str:
    """The seeds, length and realised std of a road (:func:`road_seeds`), one line."""
    seeds = info["seeds"]
    line = (f"  road: {len(seeds)} seed(s) ({', '.join(map(str, seeds))}) of {info['road_length_s'] / len(seeds):g} s, "
            f"{info['road_length_s']:g} s in all; realised std {info['realised_std'] * 1e3:.3f} mm")
    if info.get("nominal_std") is not None:
        ok = "within" if info["within_tolerance"] else "NOT within"
        line += (f" (nominal {info['nominal_std'] * 1e3:g} mm, {info['std_error']:+.2%}, {ok} "
                 f"{info['tolerance']:.0%}); metrics are RMS over all seeds")
    return line


def transient_lines(t: dict[str, Any]) -> list[str]:
    """An unstable case explained: its label, growing modes and stability limit."""
    modes = ", ".join(f"{m['freq_hz']:.2f} Hz (Re λ {m['re_lambda']:+.4f} 1/s, e-fold {m['growth_time_s']:.0f} s)"
                      for m in t["growing_modes"])
    lines = [f"    {t['label']} ({t['efolds_over_horizon']:.2f} e-folds over it, sampled loop)",
             f"    growing modes, continuous feedback: {modes}"]
    lim = t.get("stability_limit")
    if lim and "continuous" in lim:
        lines.append(f"    stable up to {lim['gain']} = {lim['continuous']:.0f} N s/m (continuous feedback)"
                     + (f", {lim['sampled']:.0f} N s/m (sampled)" if "sampled" in lim else ""))
    return lines


def format_table(report: dict[str, Any]) -> str:
    lines = []
    for model, roads in report["models"].items():
        for spec, r in roads.items():
            lines.append(f"{model} car on {r['road']} ({spec})")
            if spec in report.get("roads", {}):
                lines.append(road_line(report["roads"][spec]))
            tires = _tire_keys(model)
            head = f"  {'case':28s} {'gains':18s} {'stable':7s} {'body acc':>9s} {'Wk acc':>8s}" + "".join(f" {t.replace('tire_deflection_rms', 'tyre defl'):>16s}" for t in tires)
            lines.append(head)
            lines.append("  " + "-" * (len(head) - 2))
            for name, c in r["cases"].items():
                gains = ",".join(f"{k}={v:g}" for k, v in c["gains"].items()) or "-"
                m = c["metrics"]
                stable = "yes" if c["stability"]["stable"] else "NO"
                if m is None:
                    lines.append(f"  {name:28s} {gains:18s} {stable:7s} {'(unstable: not simulated)':>30s}")
                else:
                    lines.append(f"  {name:28s} {gains:18s} {stable:7s} {m['body_accel_rms']:9.4f} {m['body_accel_wk_rms']:8.4f}"
                                 + "".join(f" {m[t] * 1000:13.3f} mm" for t in tires))
                if c.get("transient"):
                    lines += transient_lines(c["transient"])
            lines.append("  (body acc and Wk acc: RMS, m/s²; gains in N s/m)")
            lines.append("")
    lines.append("Claims of the paper")
    for c in report["claims"]:
        head = "holds" if c["holds"] else "DOES NOT HOLD"
        line = f"  [{head:13s}] {c['model']:7s} {c['road']:10s} {c['claim']}"
        g = c.get("gain_range")
        if g is not None:
            line += (f": {g['verdict']}; at the chosen {g['gain']} = {g['chosen']:g} it "
                     f"{'holds' if g['holds_at_chosen'] else 'does not hold'} ({c['threshold']})")
        if "reason" in c:
            line += f" ({c['reason']})"
        lines.append(line)
    n_hold, n_gain, n_transient = _counts(report)
    lines.append(f"  {n_hold} of {len(report['claims'])} claims hold; {n_gain} judged by the gain range where they "
                 f"hold, {n_transient} on a finite-horizon transient")
    return "\n".join(lines)


def reproduce(out_dir: str | Path, setup: PaperSetup | None = None, *,
              progress: Callable[..., Any] | None = None, **options: Any) -> dict[str, Any]:
    """Run the paper (:func:`run_paper`) and write its figures, ``paper.txt`` (:func:`format_table`)
    and ``paper.json`` into ``out_dir``; the report, with the figures' file names under ``figures``.

    ``options`` are fields of :class:`PaperSetup` (over ``setup``, or the defaults), e.g.
    ``reproduce("out/paper", duration=10.0, window=2.0)``. Every value is checked before
    anything is simulated. ``progress``, if given, is called as ``progress(total=cases + sweeps + figures)``
    and returns a bar with ``update(n)`` and ``close()`` (e.g. ``functools.partial(tqdm.tqdm, unit="step")``).
    """
    setup = replace(setup, **options) if setup is not None else PaperSetup(**options)
    total = case_count(setup) + len(setup.roads) * (2 * len(SWEPT_ROLES) + len(FIGURES))
    bar = progress(total=total) if progress is not None else None
    step = bar.update if bar is not None else None
    try:
        report, runs = run_paper(setup, step)
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        labels = {(model, spec, name): c["transient"]["label"] for model, roads in report["models"].items()
                  for spec, r in roads.items() for name, c in r["cases"].items() if c.get("transient")}
        report["figures"] = write_figures(out, FIGURES, list(setup.roads), runs, setup.window, labels, step)
    finally:
        if bar is not None:
            bar.close()
    (out / "paper.txt").write_text(format_table(report) + "\n")
    (out / "paper.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    return report
