"""``hil sweep``: one gain of a control law swept, comfort against road holding.

For every road and vehicle variant the loop is closed for each gain value with
ideal state feedback sampled at ``dt`` (as hil_suspension.sim.offline does; by
default the DBC's sensor cycle time), its eigenvalues are checked, and all stable
loops of one road and model shape are simulated together in one batch
(hil_suspension.sim.batch.simulate_batch, which chooses the method per loop: closed form
from the road's autocorrelation for linear loops, compiled stepping for nonlinear ones;
each point and the summary say which).  Unstable gains are reported as such
and never simulated.

Writes ``sweep_<law>_<gain>.json`` (every gain: stability, largest eigenvalue real
part, metrics) and ``sweep_<law>_<gain>.png``: RMS tyre deflection (front tyre for
the half car) against RMS body acceleration, one line per road and variant, the
passive car marked, unstable gains drawn as red crosses at the right edge.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from hil_suspension.dbc.values import ConfigError, check_number
from hil_suspension.ecu.laws import Law, linear_gains, make_law
from hil_suspension.plant.model import build_model
from hil_suspension.plant.params import HALF_CARS, QUARTER_CARS
from hil_suspension.plant.road import make_road

from hil_suspension.sim.batch import DEFAULT_CHUNK, batch_metrics, closed_loop_matrices, metric_outputs, simulate_batch
from hil_suspension.sim.figures import pyplot, save
from hil_suspension.sim.offline import (ClosedLoop, Stability, check_run, close_loop, contract_dt, feedback_matrices,
                                        road_delays)

VEHICLES = {"quarter": QUARTER_CARS, "half": HALF_CARS}
DEFAULT_ROADS = ("paper", "iso:C")
DEFAULT_VARIANTS = ("normal", "iwm")


#: working memory one batch of the sweep may take, bytes: every loop of a batch is simulated at
#: once, each holding its chunk of states and outputs (:func:`scenario_bytes`), so the number of
#: gain values is limited to what fits in this (:func:`max_values`)
MAX_BATCH_BYTES = 1 << 30


class SweepError(ConfigError):
    """A bad sweep specification."""


def _check_model(model: str, variants: Sequence[str]) -> dict[str, Any]:
    if model not in VEHICLES:
        raise SweepError(f"unknown model {model!r}; choose from {sorted(VEHICLES)}")
    cars = VEHICLES[model]
    for v in variants:
        if v not in cars:
            raise SweepError(f"unknown variant {v!r}; choose from {sorted(cars)}")
    return cars


#: most steps of one offline run: 10 million steps (2.8 h at 1 ms) of a road profile are 80 MB a
#: wheel, and a paper case keeps some 30 output series of that length
MAX_STEPS = 10_000_000


def check_steps(duration: float, dt: float, limit: int = MAX_STEPS,
                why: str = "every step of the road is kept in memory") -> int:
    """The steps of ``duration`` s at ``dt`` s, or one :class:`SweepError` (ending with ``why``) when
    they are more than ``limit``."""
    n = int(round(duration / dt))
    if n > limit:
        raise SweepError(f"duration {duration:g} s at dt {dt:g} s is {n} steps; at most {limit} "
                         f"({limit * dt:g} s at this dt): {why}")
    return n


def scenario_bytes(model: str = "quarter") -> int:
    """Working memory of one loop in :func:`hil_suspension.sim.batch.simulate_batch`, bytes (an upper
    bound): its chunk of states and road inputs, three chunks of outputs (the outputs, a product and
    the Wk filter's), its matrices. About 0.3 MB for the quarter car, 0.7 MB for the half car."""
    loop = close_loop(build_model(_check_model(model, ())["normal"]), make_law("passive"), contract_dt())
    a, b = closed_loop_matrices(loop)
    n, nw, p, chunk = a.shape[0], b.shape[1], len(metric_outputs(loop)), DEFAULT_CHUNK
    return 8 * ((chunk + 1) * (n + nw) + 3 * chunk * p + chunk + n * (n + nw) + (n + nw) * p)


def _largest_batch(model: str, variants: Sequence[str], speed: float) -> int:
    """Variants simulated in one batch at most (those with the same wheel delays share the road)."""
    cars = _check_model(model, variants)
    groups: dict[tuple[float, ...], int] = {}
    for v in dict.fromkeys(variants):
        key = tuple(road_delays(cars[v], speed))
        groups[key] = groups.get(key, 0) + 1
    return max(groups.values(), default=1)


def max_values(model: str = "quarter", variants: Sequence[str] = DEFAULT_VARIANTS, speed: float = 20.0) -> int:
    """Most gain values one sweep takes: each value is one loop per variant of a batch (plus the
    passive car's), and a batch stays within :data:`MAX_BATCH_BYTES` (:func:`scenario_bytes`)."""
    per_value = scenario_bytes(model) * _largest_batch(model, variants, speed)
    return max(1, MAX_BATCH_BYTES // per_value - 1)


def too_many_values(count: int, model: str, variants: Sequence[str], speed: float = 20.0) -> str | None:
    """Why ``count`` gain values are too many for this sweep (one sentence), or ``None``."""
    limit = max_values(model, variants, speed)
    if count <= limit:
        return None
    group = _largest_batch(model, variants, speed)
    return (f"{count} values is more than a {model}-car sweep takes ({limit}): the {group} variant(s) of a batch "
            f"are simulated together, about {scenario_bytes(model) / 1e6:.1f} MB a value and variant, and a batch "
            f"is kept under {MAX_BATCH_BYTES / 2 ** 30:g} GiB; sweep fewer values or in parts")


def tire_key(model: str) -> tuple[str, str]:
    """Metric on the x axis and its axis label."""
    if model == "quarter":
        return "tire_deflection_rms", "RMS tyre deflection [mm]"
    return "tire_deflection_rms_front", "RMS front tyre deflection [mm]"


def sweep(values: Sequence[float], roads: Sequence[str] = DEFAULT_ROADS,
          variants: Sequence[str] = DEFAULT_VARIANTS, *, law: str = "groundhook", gain: str = "c_grd",
          model: str = "quarter", duration: float = 30.0, dt: float | None = None, seed: int = 0,
          speed: float = 20.0, progress: Callable[..., Any] | None = None) -> dict[str, Any]:
    """Close, check and batch-simulate every (road, variant, gain value); the JSON-ready report.

    ``values`` are the swept gain's values (finite, >= 0); ``roads`` and ``variants`` are used
    once each, in order. ``dt=None`` is the DBC's sensor cycle time
    (:func:`hil_suspension.sim.offline.contract_dt`). ``progress``, if given, is called as
    ``progress(total=steps)`` and returns a bar with ``update(n)`` and ``close()`` (e.g.
    ``functools.partial(tqdm.tqdm, unit="step")``). A bad value is one
    :class:`hil_suspension.dbc.values.ConfigError` (or :class:`SweepError`) raised before
    anything is simulated.
    """
    roads, variants = ([items] if isinstance(items, str) else list(dict.fromkeys(items)) for items in (roads, variants))
    cars = _check_model(model, variants)
    duration, dt, speed, seed = check_run(duration, dt, speed=speed, seed=seed)
    n = check_steps(duration, dt)
    given = values.tolist() if isinstance(values, np.ndarray) else list(values)
    why = too_many_values(len(given), model, variants or DEFAULT_VARIANTS, speed)
    if why:
        raise SweepError(f"gain values: {why}")
    values = np.array([check_number(v, f"swept gain {gain}", nonnegative=True) for v in given], dtype=float)
    for what, items in (("gain values", values), ("roads", roads), ("variants", variants)):
        if len(items) == 0:
            raise SweepError(f"{what}: expected at least one, got none")
    built = {spec: make_road(spec, speed=speed, seed=seed) for spec in roads}  # all checked first
    # loops per variant: the swept gains, then the passive car
    loops: dict[str, list] = {}
    for v in variants:
        vm = build_model(cars[v])
        loops[v] = [close_loop(vm, make_law(law, **{gain: float(g)}), dt) for g in values]
        loops[v].append(close_loop(vm, make_law("passive"), dt))

    # variants sharing the wheel delays share the road profiles: one batch per group and road
    groups: dict[tuple[float, ...], list[str]] = {}
    for v in variants:
        groups.setdefault(tuple(road_delays(cars[v], speed)), []).append(v)
    bar = progress(total=n * len(roads) * len(groups)) if progress is not None else None
    report: dict[str, Any] = {
        "law": law, "gain": gain, "values": values.tolist(), "model": model,
        "variants": variants, "duration": duration, "dt": dt, "seed": seed, "speed": speed,
        "x_metric": tire_key(model)[0], "roads": {},
    }
    methods: dict[str, int] = {}  # simulated loops per batch method (hil_suspension.sim.batch)
    notes: list[str] = []
    try:
        for spec, road in built.items():
            entry: dict[str, Any] = {"label": road.label, "variants": {}}
            for delays, vs in groups.items():
                zr = road.profiles(dt, n, delays)
                batch = [lp for v in vs for lp in loops[v]]
                res = simulate_batch(batch, zr, metric_outputs(batch[0]),
                                     progress=bar.update if bar is not None else None)
                notes.extend(n for n in res["notes"] if n not in notes)
                metrics = batch_metrics(batch, res)
                k = 0
                for v in vs:
                    rows = []
                    for lp in loops[v]:
                        st = lp.stability
                        rows.append({"stable": bool(st.stable), "max_real_part": st.max_real_part,
                                     "spectral_radius": float(st.spectral_radius), "metrics": metrics[k],
                                     "method": str(res["method"][k]) or None})
                        if res["method"][k]:
                            methods[str(res["method"][k])] = methods.get(str(res["method"][k]), 0) + 1
                        k += 1
                    points = [dict(value=float(g), **r) for g, r in zip(values, rows[:-1])]
                    entry["variants"][v] = {
                        "points": points, "passive": rows[-1],
                        "unstable_values": [p["value"] for p in points if not p["stable"]],
                    }
            report["roads"][spec] = entry
        report["methods"], report["method_notes"] = methods, notes
    finally:
        if bar is not None:
            bar.close()
    return report


# ---------------------------------------------------------------------------------------------
# one law's gain swept for a few roads taken together, and where its stability ends


def relaw(loop: ClosedLoop, law: Law) -> ClosedLoop:
    """``loop`` closed by another linear ``law`` instead (same plant and step: no new discretisation)."""
    gains = linear_gains(law)
    if gains is None:
        raise SweepError(f"law {law!r}: only a linear law can be swept this way")
    K, Kr = feedback_matrices(loop.plant, gains)
    eig_c = np.linalg.eigvals(loop.plant.A + loop.plant.Bc @ K)
    rho = float(np.max(np.abs(np.linalg.eigvals(loop.Phi + loop.Gamma_u @ K))))
    stability = Stability(bool(rho < 1.0 and np.max(eig_c.real) < 0.0), eig_c, rho, linear=True)
    return replace(loop, law=law, K=K, Kr=Kr, stability=stability)


def pool(metrics: Sequence[dict[str, float] | None]) -> dict[str, float] | None:
    """Metrics of runs of equal length taken together: the RMS of each RMS (every metric is one)."""
    if not metrics or any(m is None for m in metrics):
        return None
    return {k: float(np.sqrt(np.mean([m[k] ** 2 for m in metrics]))) for k in metrics[0]}


def sweep_gain(params: Any, law: str, gain: str, values: np.ndarray, roads: Sequence[Any], duration: float,
               dt: float) -> dict[str, Any]:
    """Every value of ``gain`` of ``law`` and the passive car on each of ``roads``, in one vectorised
    batch a road (:func:`hil_suspension.sim.batch.simulate_batch`); the metrics of all roads
    (:func:`pool`) per value (``None`` where unstable) and of the passive car."""
    passive = close_loop(build_model(params), make_law("passive"), dt)
    loops = [relaw(passive, make_law(law, **{gain: float(g)})) for g in values] + [passive]
    n = int(round(duration / dt))
    per_road = []
    for road in roads:
        zr = road.profiles(dt, n, road_delays(params, road.speed))
        per_road.append(batch_metrics(loops, simulate_batch(loops, zr, metric_outputs(loops[0]))))
    pooled = [pool([r[i] for r in per_road]) for i in range(len(loops))]
    return {"gain": gain, "values": np.asarray(values, dtype=float).tolist(), "metrics": pooled[:-1],
            "passive": pooled[-1]}


def stability_limit(loop: ClosedLoop, law: str, gain: str, top: float, iterations: int = 40) -> dict[str, Any] | None:
    """Where stability of ``loop``'s plant closed by ``law`` ends as its ``gain`` rises from 0 to ``top``,
    by bisection: on the largest Re(lambda) of the continuous loop (key ``continuous``) and on the
    sampled loop's spectral radius (``sampled``), each present when ``top`` is beyond it. ``None``
    when the loop is unstable at 0."""

    def probe(value: float):
        st = relaw(loop, make_law(law, **{gain: value})).stability
        return st.max_real_part, st.spectral_radius

    if probe(0.0)[0] >= 0:
        return None
    limits: dict[str, Any] = {"gain": gain}
    for key, unstable in (("continuous", lambda p: p[0] >= 0), ("sampled", lambda p: p[1] >= 1)):
        lo, hi = 0.0, float(top)
        if not unstable(probe(hi)):
            continue
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if unstable(probe(mid)) else (mid, hi)
        limits[key] = lo
    return limits


def summary(report: dict[str, Any]) -> list[str]:
    """A first line saying what was swept (values, vehicle, roads, run, unstable values), then one
    line per road and variant: the passive car, the gain of the lowest tyre metric, unstable gains;
    last, the batch methods that ran the loops and any fallback."""
    key, gain = report["x_metric"], report["gain"]
    vals = report["values"]
    unstable = sum(len(d["unstable_values"]) for e in report["roads"].values() for d in e["variants"].values())
    runs = sum(len(e["variants"]) for e in report["roads"].values()) * len(vals)
    lines = [f"hil sweep: {report['law']} {gain} over {len(vals)} values from {min(vals):g} to {max(vals):g}, "
             f"{report['model']} car ({', '.join(report['variants'])}) on {len(report['roads'])} road(s), "
             f"{report['duration']:g} s each at dt {report['dt'] * 1e3:g} ms and {report['speed']:g} m/s: "
             f"{unstable} of {runs} loops unstable (not simulated)"]
    for spec, entry in report["roads"].items():
        for v, data in entry["variants"].items():
            pm = data["passive"]["metrics"]
            stable = [p for p in data["points"] if p["stable"]]
            best = min(stable, key=lambda p: p["metrics"][key]) if stable else None
            line = f"{spec:8s} {v:7s} passive: {key} {pm[key] * 1e3:.3f} mm, body acc {pm['body_accel_rms']:.4f} m/s²"
            if best is not None:
                line += f"; lowest {key} {best['metrics'][key] * 1e3:.3f} mm at {gain} = {best['value']:g}"
            if data["unstable_values"]:
                line += f"; UNSTABLE at {len(data['unstable_values'])} value(s) from {min(data['unstable_values']):g}"
            lines.append(line)
    methods = report.get("methods") or {}
    if methods:  # how the batch ran them (hil_suspension.sim.batch), last
        lines.append("simulated by " + ", ".join(f"{how} ({count} loops)" for how, count in sorted(methods.items()))
                     + "".join(f"; {note}" for note in report.get("method_notes", [])))
    return lines


def write_sweep(report: dict[str, Any], out_dir: str | Path) -> tuple[Path, Path]:
    """``sweep_<law>_<gain>.json`` and its plot (:func:`write_plot`) in ``out_dir``; their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"sweep_{report['law']}_{report['gain']}".replace(":", "_").replace("/", "_")
    json_path, png_path = out / f"{stem}.json", out / f"{stem}.png"
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    write_plot(report, png_path)
    return json_path, png_path


def write_plot(report: dict[str, Any], path: Path) -> None:
    plt = pyplot()
    key, xlabel = tire_key(report["model"])
    roads = list(report["roads"])
    fig, axes = plt.subplots(1, len(roads), figsize=(6.5 * len(roads), 5), squeeze=False)
    law, gain = report["law"], report["gain"]
    unstable_all = []
    for ax, spec in zip(axes[0], roads):
        entry = report["roads"][spec]
        edge_marks = []
        for v, data in entry["variants"].items():
            pts = [p for p in data["points"] if p["stable"]]
            xs = [p["metrics"][key] * 1e3 for p in pts]
            ys = [p["metrics"]["body_accel_rms"] for p in pts]
            (line,) = ax.plot(xs, ys, "o-", ms=3, lw=1.2, label=f"{v}: {law} {gain}")
            step = max(1, len(pts) // 5)
            for i in sorted(set(range(0, len(pts), step)) | ({len(pts) - 1} if pts else set())):
                ax.annotate(f"{pts[i]['value']:g}", (xs[i], ys[i]), textcoords="offset points",
                            xytext=(4, 4), fontsize=7, color=line.get_color())
            pm = data["passive"]["metrics"]
            if pm is not None:
                ax.plot(pm[key] * 1e3, pm["body_accel_rms"], "*", ms=13, color=line.get_color(),
                        markeredgecolor="k", label=f"{v}: passive")
            bad = data["unstable_values"]
            if bad:
                unstable_all.append(f"{spec}/{v}: {gain} >= {min(bad):g}" if len(bad) > 1
                                    else f"{spec}/{v}: {gain} = {bad[0]:g}")
                edge_marks.append((v, bad, ys[-1] if ys else None))
        ax.set_xlabel(xlabel)
        ax.set_ylabel("RMS body acceleration [m/s²]")
        ax.set_title(entry["label"], fontsize=10)
        ax.grid(True, alpha=0.3)
        if edge_marks:
            x0, x1 = ax.get_xlim()
            y0, y1 = ax.get_ylim()
            for j, (v, bad, y) in enumerate(edge_marks):
                yy = y if y is not None else y1 - (j + 1) * 0.05 * (y1 - y0)
                ax.plot([x1], [yy], "x", color="red", ms=11, mew=2.5, clip_on=False,
                        label=f"{v}: UNSTABLE at {gain} = " + ", ".join(f"{b:g}" for b in bad[:4])
                        + (" ..." if len(bad) > 4 else "") + " (not simulated)")
            ax.set_xlim(x0, x1)
        ax.legend(fontsize=7, loc="best")
    title = (f"{report['model']} car, {law} sweep of {gain} ({len(report['values'])} values), "
             f"{report['duration']:g} s, dt {report['dt'] * 1e3:g} ms")
    if unstable_all:
        title += "\nunstable (not simulated): " + "; ".join(unstable_all)
    fig.suptitle(title, fontsize=10)
    save(fig, path)
