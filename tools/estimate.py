"""``hil estimate``: the command line of :mod:`hil_suspension.sim.estimation` (estimator accuracy table)."""

from __future__ import annotations

import argparse
import functools
import json
import sys
from pathlib import Path

from hil_suspension.cli.progress import progress_bar
from hil_suspension.dbc.values import check_number
from hil_suspension.sim import estimation

DESCRIPTION = """\
Estimator accuracy in closed loop without CAN: the plant, the ECU's Kalman filter and a control
law, the accelerometer readings saturated and rounded as the DBC's signals carry them.

For every road, speed, law, bus effect and estimator variant one row: the relative RMS error of
the body and wheel velocity (front/rear, %), the mean NIS of each accelerometer channel (1 degree
of freedom, PASS within 10 %, 20 % with bus effects) and the mean NEES of the 8 quantities the
truth frames carry over its 8 degrees of freedom. A random road is measured after --settle s; a
bump or pothole is placed at --settle s and measured from 0.1 s before it to 2 s after the rear
wheel has passed it. A case passes when every corner's error is at most 10 % (15 % with bus
effects) or at most 1 mm/s, and every channel's NIS passes.

Bus effects: none; drop30 (30 % of the readings lost: predict only); delay3 or delay1-5 (each
reading arrives that many steps late and, time-stamped as on the secured contract, is applied at
its own step: Estimator.update_late); delay3-as-current, delay1-5-as-current (the same arrivals
without a time stamp, as on the plain contract: used as the current reading); repeat (30 % of the
frames are the previous one again, once rejected by the E2E counter, once used: two rows;
repeat10-applied for one of them at 10 %).

Variants: a named one: --variant after (the default: the ECU's defaults, issue 14's "after": the
velocity road model learnt online from the innovations, with the ride height and the event step,
falling back to the displacement model without the height; NIS of bumps and potholes shown, not
judged), --variant today (the former defaults: the displacement model of 10 mm, 25 ms, fixed, no ride
height); or NAME=JSON with the
Estimator's own settings over its constructor's defaults (today's model, fixed, no height), e.g.
  --variant plain={} --variant adaptive='{"adapt": {}}' --variant iso='{"road_tau": 0.5, "road_std": 0.02}'
(settings: road_std m, road_tau s, accel_model_psd, steady_tol, steady_cycles, height_timeout s, fade; adapt, the learnt
road model, as an object of its fields every, band, gain, lo, hi ({} for the defaults), or null
for a fixed road model, the default; noise and cal as objects of their fields; road_model, the road
process of ecu.road_models, as an object {"std", "tau", "kind": "displacement" or "velocity"} or
"matched": per case the closed-form model of the road the plant makes (ISO 8608: its velocity
intensity and variance; the paper road: its body-band PSD and mean velocity; others: road_std and
road_tau); height: true adds the ride-height frame every SENS_HEIGHT cycle). The column body mm/s is
the front body velocity's RMS error | the filter's own std of it (its covariance at the end)."""


def parse_variant(text: str) -> tuple[str, dict]:
    """``NAME=JSON`` as ``(name, settings)``, one error naming the flag."""
    name, eq, body = text.partition("=")
    name = name.strip()
    if not eq and name in estimation.PRESETS:  # a named configuration: today, after
        return name, dict(estimation.PRESETS[name])
    if not eq or not name:
        raise estimation.EstimationError(f"--variant {text!r}: expected NAME=JSON, e.g. iso='{{\"road_tau\": 0.5}}', "
                                         f"or a named variant: {', '.join(estimation.PRESETS)}")
    try:
        settings = json.loads(body) if body.strip() else {}
    except json.JSONDecodeError as exc:
        raise estimation.EstimationError(f"--variant {name}: its settings are not JSON ({exc.msg} at "
                                         f"character {exc.pos + 1}): {body!r}") from None
    if not isinstance(settings, dict):
        raise estimation.EstimationError(f"--variant {name}: expected a JSON object such as {{\"road_tau\": 0.5}}, got {body!r}")
    return name, settings


def _words(text: str) -> list[str]:
    return [w.strip() for w in text.split(",") if w.strip()]


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimator accuracy table over roads, speeds, laws and bus effects",
                       description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--roads", default=",".join(estimation.DEFAULT_ROADS),
                   help="comma list of road specs (default %(default)s)")
    p.add_argument("--speeds", default=",".join(f"{s:g}" for s in estimation.DEFAULT_SPEEDS),
                   help="comma list of speeds, m/s, for the ISO 8608 roads; the others run at 20 m/s "
                        "(default %(default)s)")
    p.add_argument("--every-speed", action="store_true", help="run every road at every speed")
    p.add_argument("--laws", default=",".join(estimation.DEFAULT_LAWS),
                   help="comma list of laws, e.g. skyhook or skyhook:c_sky=3000 (default %(default)s; "
                        "sky-hook and ground-hook at 2500 N s/m)")
    p.add_argument("--effects", default="none", help="comma list of bus effects (default none), e.g. none,drop30,delay1-5,delay1-5-as-current,repeat")
    p.add_argument("--variant", action="append", dest="variants", metavar="NAME=JSON",
                   help="estimator variant (repeatable), NAME or NAME=JSON; default after (the ECU's defaults)")
    p.add_argument("--duration", type=float, default=30.0, help="simulated seconds per case (default 30)")
    p.add_argument("--settle", type=float, default=5.0,
                   help="seconds left out before the window on a random road; where a bump or pothole is (default 5)")
    p.add_argument("--dt", type=float, default=None, help="step, s (default: the DBC's sensor cycle time, 0.001)")
    p.add_argument("--seed", type=int, default=0, help="seed of the road, the sensor noise and the bus effects (default 0)")
    p.add_argument("--vehicle", default="iwm", help="half car: iwm or normal (default iwm)")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: the number of CPUs)")
    p.add_argument("--json", action="store_true", help="print the report as JSON instead of the table")
    p.add_argument("--out", type=Path, default=None, help="also write estimate.json and estimate.txt into this folder")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    variants = dict(parse_variant(v) for v in args.variants) if args.variants else dict(estimation.DEFAULT_VARIANTS)
    speeds = [check_number(s, "--speeds", unit="m/s", positive=True, error=estimation.EstimationError)
              for s in _words(args.speeds)]
    settings = estimation.Settings(duration=args.duration, settle=args.settle, dt=args.dt, seed=args.seed,
                                   vehicle=args.vehicle).checked()
    estimation.check_variants(variants, settings.dt)
    todo = estimation.cases(_words(args.roads), speeds, _words(args.laws), estimation.parse_effects(args.effects),
                            variants, every_speed=args.every_speed)
    if args.jobs is not None and args.jobs < 1:
        raise estimation.EstimationError(f"--jobs must be at least 1, got {args.jobs}")
    progress = functools.partial(progress_bar, unit="case", desc="estimate") if sys.stderr.isatty() else None
    rows = estimation.run_cases(todo, settings, jobs=args.jobs, progress=progress)
    rep = estimation.report(rows, settings)
    text = estimation.table_lines(rows) + estimation.summary_lines(rows)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "estimate.json").write_text(estimation.dumps(rep) + "\n")
        (args.out / "estimate.txt").write_text("\n".join(text) + "\n")
    if args.json:
        print(estimation.dumps(rep))
        return 0
    print("\n".join(text))
    if args.out is not None:
        print(f"wrote {args.out / 'estimate.json'} and {args.out / 'estimate.txt'}")
    return 0
