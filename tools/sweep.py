"""``hil sweep``: the command line of :mod:`hil_suspension.sim.sweep` (:func:`~hil_suspension.sim.sweep.sweep`)."""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path
from typing import Sequence

import numpy as np

from hil_suspension.cli.paper import add_run_arguments
from hil_suspension.cli.progress import progress_bar
from hil_suspension.sim import sweep

DEFAULT_VALUES = "0:8000:41"


def parse_values(spec: str, model: str | None = None, variants: Sequence[str] = sweep.DEFAULT_VARIANTS,
                 speed: float = 20.0) -> np.ndarray:
    """Gain values from ``start:stop:count`` (inclusive, evenly spaced, start below stop) or ``a,b,c``;
    with ``model``, no more than a sweep of it takes (:func:`hil_suspension.sim.sweep.max_values`,
    counted before any value is made); their range is :func:`hil_suspension.sim.sweep.sweep`'s to check.

    >>> parse_values("0:8000:5").tolist()
    [0.0, 2000.0, 4000.0, 6000.0, 8000.0]
    >>> parse_values("0, 2000,14000").tolist()
    [0.0, 2000.0, 14000.0]
    """
    text = spec.strip()
    usage = f"expected 'start:stop:count' (count >= 2, start below stop) or a comma list of numbers, got {spec!r}"
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 3:
                raise ValueError
            start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
            if not (np.isfinite(start) and np.isfinite(stop)) or count < 1:
                raise ValueError
        else:
            values = np.array([float(v) for v in text.split(",") if v.strip()])
            if values.size == 0:
                raise ValueError
            count = values.size
    except ValueError:
        raise sweep.SweepError(f"--values: {usage}") from None
    why = sweep.too_many_values(count, model, variants, speed) if model is not None else None
    if why:
        raise sweep.SweepError(f"--values {spec}: {why}")
    if ":" not in text:
        return values
    if start == stop:
        raise sweep.SweepError(f"--values {spec}: start and stop are both {start:g}, a step of 0; "
                               f"give one value as {start:g}, or a range from low to high")
    if start > stop:
        raise sweep.SweepError(f"--values {spec}: start {start:g} is above stop {stop:g}; give the range from "
                               f"low to high, {stop:g}:{start:g}:{count}")
    if count < 2:
        raise sweep.SweepError(f"--values {spec}: a range needs count >= 2 (its two ends); give one value as {start:g}")
    return np.linspace(start, stop, count)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="sweep one control-law gain: comfort vs road holding",
                       description=sweep.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--law", default="groundhook", help="control law (default groundhook)")
    p.add_argument("--gain", default="c_grd", help="gain parameter swept (default c_grd)")
    p.add_argument("--values", default=DEFAULT_VALUES,
                   help=f"start:stop:count (inclusive) or a comma list (default {DEFAULT_VALUES})")
    p.add_argument("--model", choices=sorted(sweep.VEHICLES), default="quarter", help="default quarter")
    p.add_argument("--variant", action="append", dest="variants", metavar="NAME",
                   help="vehicle variant (repeatable): normal, iwm; default both")
    p.add_argument("--road", action="append", dest="roads", metavar="SPEC",
                   help="road spec (repeatable); default paper and iso:C")
    add_run_arguments(p, 30.0)
    p.add_argument("--out", type=Path, default=Path("out/sweep"), help="output folder (default out/sweep)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is shown only on a terminal)")
    p.add_argument("--json", action="store_true", help="print the report as JSON (the files are written too)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    model, variants = args.model, args.variants or sweep.DEFAULT_VARIANTS
    values = parse_values(args.values, model, variants)  # counted before the values are made
    progress = None if args.no_progress else functools.partial(progress_bar, unit="step", unit_scale=True, desc="sweep")
    report = sweep.sweep(values, args.roads or sweep.DEFAULT_ROADS, variants, law=args.law, gain=args.gain,
                         model=model, duration=args.duration, dt=args.dt, seed=args.seed,
                         speed=args.speed, progress=progress)
    json_path, png_path = sweep.write_sweep(report, args.out)
    if args.json:
        print(json.dumps({**report, "files": {"json": str(json_path), "png": str(png_path)}}, indent=2))
        return 0
    for line in sweep.summary(report):
        print(line)
    print(f"wrote {json_path} and {png_path}")
    return 0
