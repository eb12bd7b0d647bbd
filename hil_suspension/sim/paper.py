"""``hil paper``: the reference paper's figures and claims, regenerated offline.

Four cases per model (quarter car, half car): ``normal_passive``, ``iwm_passive``,
``iwm_groundhook``, ``iwm_skyhook``, each with ideal state feedback sampled at the
DBC's sensor rate (1 kHz), on each road asked for (by default the paper-faithful
random road and ISO 8608 class C at 20 m/s).  Writes the figures IV, V, VII, VIII,
XII, XIII and XIV as PNGs, a readable table and ``paper.json`` with every case and
every claim.

Gains.  The paper gives ``c_grd = 5000`` (quarter car) and ``10000`` (half car)
and no sky-hook gain.  The half car at ``c_grd = 10000`` is unstable in the
re-derived model (its body modes get negative damping from the actuator's
reaction), so the half-car ground-hook case runs at the quarter car's 5000 and
the paper's gain is reported as its own case, with its eigenvalues.  The sky-hook
gain ``c_sky = 2500`` N s/m is this project's choice.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hil_suspension.dbc.values import ConfigError, check_number
from hil_suspension.ecu.laws import make_law
from hil_suspension.plant.params import HALF_CARS, QUARTER_CARS
from hil_suspension.plant.road import make_road

from hil_suspension.sim.figures import pyplot, save
from hil_suspension.sim.offline import OfflineRun, check_run, run_offline
from hil_suspension.sim.sweep import check_steps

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


def evaluate_claims(model: str, road: str, res: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """The paper's six claims for one model and road, each with its numbers."""
    m = {k: v.get("metrics") for k, v in res.items()}
    claims: list[dict[str, Any]] = []

    def add(cid: str, text: str, needs: list[str], test) -> None:
        claim: dict[str, Any] = {"id": cid, "claim": text, "model": model, "road": road}
        missing = [c for c in needs if m.get(c) is None]
        if missing:
            claim.update(holds=False, reason=f"case(s) {missing} unstable, not simulated")
        else:
            holds, numbers = test()
            claim.update(holds=bool(holds), numbers=numbers)
        claims.append(claim)

    acc = "body_accel_rms"
    tires = _tire_keys(model)

    def barely():
        r = _ratio(m["iwm_passive"][acc], m["normal_passive"][acc])
        return abs(r - 1) <= BARELY, {"normal_passive": m["normal_passive"][acc], "iwm_passive": m["iwm_passive"][acc], "ratio": r, "tolerance": BARELY}

    def tyre_cmp(a: str, b: str, pred):
        nums, ok = {}, True
        for t in tires:
            r = _ratio(m[a][t], m[b][t])
            nums[t] = {a: m[a][t], b: m[b][t], "ratio": r}
            ok &= pred(r)
        return ok, nums

    def gh_restores():
        nums, ok = {}, True
        for t in tires:
            gh, n, ip = m["iwm_groundhook"][t], m["normal_passive"][t], m["iwm_passive"][t]
            r = _ratio(gh, n)
            nums[t] = {"iwm_groundhook": gh, "normal_passive": n, "iwm_passive": ip, "ratio_to_normal": r}
            ok &= r <= 1 + NEAR and gh < ip
        return ok, nums

    def acc_cmp(a: str, b: str, pred):
        r = _ratio(m[a][acc], m[b][acc])
        return pred(r), {a: m[a][acc], b: m[b][acc], "ratio": r}

    add("iwm_barely_changes_body_accel", "the in-wheel motor barely changes body acceleration",
        ["normal_passive", "iwm_passive"], barely)
    add("iwm_worsens_tire_deflection", "the in-wheel motor worsens tyre deflection",
        ["normal_passive", "iwm_passive"], lambda: tyre_cmp("iwm_passive", "normal_passive", lambda r: r > 1 + CHANGE))
    add("groundhook_restores_tire_deflection", "ground-hook brings IWM tyre deflection back near normal passive",
        ["normal_passive", "iwm_passive", "iwm_groundhook"], gh_restores)
    add("groundhook_worsens_comfort", "ground-hook worsens comfort (body acceleration)",
        ["iwm_passive", "iwm_groundhook"], lambda: acc_cmp("iwm_groundhook", "iwm_passive", lambda r: r > 1 + CHANGE))
    add("skyhook_improves_comfort", "sky-hook improves comfort (body acceleration)",
        ["iwm_passive", "iwm_skyhook"], lambda: acc_cmp("iwm_skyhook", "iwm_passive", lambda r: r < 1 - CHANGE))
    add("skyhook_no_road_holding_gain", "sky-hook does not improve road holding (tyre deflection)",
        ["iwm_passive", "iwm_skyhook"], lambda: tyre_cmp("iwm_skyhook", "iwm_passive", lambda r: r >= 1 - CHANGE))
    return claims


@dataclass(frozen=True)
class PaperSetup:
    """What :func:`run_paper` and :func:`reproduce` are asked, checked when built.

    ``dt=None`` is the DBC's sensor cycle time (:func:`hil_suspension.sim.offline.contract_dt`);
    ``inertia=None`` the half car's ``ms*lf*lr``; ``window`` the seconds shown in the figures.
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
        for name, value in checked.items():
            object.__setattr__(self, name, value)


def run_paper(setup: PaperSetup, progress: Callable[[int], object] | None = None,
              ) -> tuple[dict[str, Any], dict[tuple[str, str, str], OfflineRun]]:
    """Every case of :func:`cases` on every road: the JSON-ready report and the runs by
    ``(model, road spec, case name)``; ``progress(1)`` after each case."""
    vehicles = {"quarter": QUARTER_CARS, "half": HALF_CARS}
    if setup.inertia is not None:
        vehicles["half"] = {k: replace(v, inertia=setup.inertia) for k, v in HALF_CARS.items()}
    duration, dt, seed, speed = setup.duration, setup.dt, setup.seed, setup.speed
    roads = {spec: make_road(spec, speed=speed, seed=seed) for spec in setup.roads}  # all checked first
    report: dict[str, Any] = {
        "dt": dt, "duration": duration, "seed": seed, "speed": speed,
        "pitch_inertia": vehicles["half"]["normal"].pitch_inertia,
        "models": {}, "claims": [],
    }
    runs: dict[tuple[str, str, str], OfflineRun] = {}
    for model, model_cases in cases(setup.c_grd_quarter, setup.c_grd_half, setup.c_sky).items():
        report["models"][model] = {}
        for spec in setup.roads:
            road = roads[spec]
            res: dict[str, dict[str, Any]] = {}
            for case in model_cases:
                law = make_law(case.law, **case.gains)
                run = run_offline(vehicles[model][case.variant], law, road, duration, dt)
                runs[(model, spec, case.name)] = run
                if progress is not None:
                    progress(1)
                res[case.name] = {
                    "variant": case.variant, "law": case.law, "gains": case.gains, "seed": seed,
                    "stability": run.loop.stability.to_dict(),
                    "metrics": run.metrics,
                }
                if run.metrics:
                    res[case.name].update(run.metrics)
            report["models"][model][spec] = {"road": road.label, "cases": res}
            report["claims"] += evaluate_claims(model, spec, res)
    return report, runs


FIGURES = [
    # (figure id, model, output, cases, title)
    ("IV", "quarter", "body_accel", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Quarter car: body acceleration"),
    ("V", "quarter", "tire_deflection_wheel", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Quarter car: tyre deflection"),
    ("VII", "quarter", "body_accel", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_skyhook"], "Quarter car: body acceleration, with sky-hook"),
    ("VIII", "quarter", "tire_deflection_wheel", ["normal_passive", "iwm_passive", "iwm_groundhook", "iwm_skyhook"], "Quarter car: tyre deflection, with sky-hook"),
    ("XII", "half", "body_accel", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Half car: body acceleration at the CG"),
    ("XIII", "half", "tire_deflection_front", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Half car: front tyre deflection"),
    ("XIV", "half", "tire_deflection_rear", ["normal_passive", "iwm_passive", "iwm_groundhook"], "Half car: rear tyre deflection"),
]


def _slug(spec: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in spec).strip("_")


def write_figures(out: Path, roads: list[str], runs: dict[tuple[str, str, str], OfflineRun], window: float,
                  progress: Callable[[int], object] | None = None) -> list[str]:
    """The figures of :data:`FIGURES` for each road as PNGs in ``out``; their file names.
    ``progress(1)`` after each."""
    plt = pyplot()
    written = []
    for fig_id, model, output, names, title in FIGURES:
        for spec in roads:
            fig, ax = plt.subplots(figsize=(9, 4))
            for name in names:
                run = runs[(model, spec, name)]
                if run.result is None:
                    ax.plot([], [], label=f"{name} (unstable, not simulated)")
                    continue
                n = min(len(run.result.t), int(round(window / run.result.dt)))
                y = run.result[output][:n]
                unit = "m/s²" if "accel" in output else "m"
                ax.plot(run.result.t[:n], y, lw=0.8, label=f"{name} (RMS {np.sqrt(np.mean(run.result[output] ** 2)):.4g} {unit})")
            ax.set_xlabel("time [s]")
            ax.set_ylabel(output.replace("_", " ") + (" [m/s²]" if "accel" in output else " [m]"))
            ax.set_title(f"Figure {fig_id}. {title} — road {spec}")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8, loc="upper right")
            path = out / f"figure_{fig_id}_{_slug(spec)}.png"
            save(fig, path)
            written.append(path.name)
            if progress is not None:
                progress(1)
    return written


def headline(report: dict[str, Any]) -> str:
    """One line: how many of the paper's claims hold, on what runs."""
    n_hold = sum(c["holds"] for c in report["claims"])
    cases = sum(len(r["cases"]) for roads in report["models"].values() for r in roads.values())
    roads = sorted({spec for roads in report["models"].values() for spec in roads})
    return (f"hil paper: {n_hold} of {len(report['claims'])} claims of the paper hold; {cases} cases "
            f"(quarter and half car) on {len(roads)} road(s) ({', '.join(roads)}), {report['duration']:g} s each "
            f"at dt {report['dt'] * 1e3:g} ms and {report['speed']:g} m/s")


def case_count(setup: PaperSetup) -> int:
    """Cases :func:`run_paper` simulates for ``setup`` (every road)."""
    return sum(len(c) for c in cases(setup.c_grd_quarter, setup.c_grd_half, setup.c_sky).values()) * len(setup.roads)


def format_table(report: dict[str, Any]) -> str:
    lines = []
    for model, roads in report["models"].items():
        for spec, r in roads.items():
            lines.append(f"{model} car on {r['road']} ({spec})")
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
                    continue
                lines.append(f"  {name:28s} {gains:18s} {stable:7s} {m['body_accel_rms']:9.4f} {m['body_accel_wk_rms']:8.4f}"
                             + "".join(f" {m[t] * 1000:13.3f} mm" for t in tires))
            lines.append("  (body acc and Wk acc: RMS, m/s²; gains in N s/m)")
            lines.append("")
    lines.append("Claims of the paper")
    for c in report["claims"]:
        verdict = "holds" if c["holds"] else "DOES NOT HOLD"
        lines.append(f"  [{verdict:13s}] {c['model']:7s} {c['road']:10s} {c['claim']}" + (f" ({c['reason']})" if "reason" in c else ""))
    n_hold = sum(c["holds"] for c in report["claims"])
    lines.append(f"  {n_hold} of {len(report['claims'])} claims hold")
    return "\n".join(lines)


def reproduce(out_dir: str | Path, setup: PaperSetup | None = None, *,
              progress: Callable[..., Any] | None = None, **options: Any) -> dict[str, Any]:
    """Run the paper (:func:`run_paper`) and write its figures, ``paper.txt`` (:func:`format_table`)
    and ``paper.json`` into ``out_dir``; the report, with the figures' file names under ``figures``.

    ``options`` are fields of :class:`PaperSetup` (over ``setup``, or the defaults), e.g.
    ``reproduce("out/paper", duration=10.0, window=2.0)``. Every value is checked before
    anything is simulated. ``progress``, if given, is called as ``progress(total=cases + figures)``
    and returns a bar with ``update(n)`` and ``close()`` (e.g. ``functools.partial(tqdm.tqdm, unit="step")``).
    """
    setup = replace(setup, **options) if setup is not None else PaperSetup(**options)
    bar = progress(total=case_count(setup) + len(FIGURES) * len(setup.roads)) if progress is not None else None
    step = bar.update if bar is not None else None
    try:
        report, runs = run_paper(setup, step)
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        report["figures"] = write_figures(out, list(setup.roads), runs, setup.window, step)
    finally:
        if bar is not None:
            bar.close()
    (out / "paper.txt").write_text(format_table(report) + "\n")
    (out / "paper.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
    return report
