"""``hil paper``: the command line of :mod:`hil_suspension.sim.paper` (:func:`~hil_suspension.sim.paper.reproduce`)."""

from __future__ import annotations

import argparse
import functools
import json
from pathlib import Path

from hil_suspension.cli.progress import progress_bar
from hil_suspension.sim import paper


def add_run_arguments(p: argparse.ArgumentParser, duration: float, per: str = "") -> None:
    """``--duration`` (default ``duration`` s), ``--dt``, ``--seed`` and ``--speed`` of an offline run
    (:func:`hil_suspension.sim.offline.check_run` checks them); ``hil sweep`` has them too."""
    p.add_argument("--duration", type=float, default=duration, help=f"simulated seconds{per} (default {duration:g})")
    p.add_argument("--dt", type=float, default=None,
                   help="control and simulation step, s (default: the DBC's sensor cycle time, 0.001)")
    p.add_argument("--seed", type=int, default=0, help="road seed (default 0)")
    p.add_argument("--speed", type=float, default=20.0, help="forward speed, m/s (default 20)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("paper", help="regenerate the paper's figures and check its claims offline",
                       description=paper.__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/paper"), help="output folder (default out/paper)")
    p.add_argument("--road", action="append", dest="roads", metavar="SPEC",
                   help="road spec (repeatable), e.g. paper, iso:C, bump:height=0.05; default: paper and iso:C")
    add_run_arguments(p, 60.0, " per case")
    p.add_argument("--c-grd-quarter", type=float, default=5000.0, help="quarter-car ground-hook gain (paper: 5000)")
    p.add_argument("--c-grd-half", type=float, default=5000.0,
                   help="half-car ground-hook gain (default 5000; the paper's 10000 is reported separately)")
    p.add_argument("--c-sky", type=float, default=2500.0, help="sky-hook gain, N s/m (default 2500)")
    p.add_argument("--inertia", type=float, default=None, help="half-car pitch inertia, kg m^2 (default ms*lf*lr)")
    p.add_argument("--window", type=float, default=10.0,
                   help="seconds shown in the figures, and simulated for an unstable case (default 10)")
    p.add_argument("--road-seeds", type=int, default=None, metavar="N",
                   help=f"seeds of the paper road, each --duration long, taken together (default: as many as make "
                        f"its realised std within {paper.ROAD_STD_TOLERANCE * 100:g} %% of nominal, at most "
                        f"{paper.MAX_AUTO_SEEDS}; at most {paper.MAX_ROAD_SEEDS})")
    p.add_argument("--json", action="store_true", help="print the report as JSON (the files are written too)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    progress = functools.partial(progress_bar, unit="step", desc="paper")
    report = paper.reproduce(
        args.out, roads=tuple(args.roads or paper.DEFAULT_ROADS), duration=args.duration, dt=args.dt,
        seed=args.seed, speed=args.speed, c_grd_quarter=args.c_grd_quarter, c_grd_half=args.c_grd_half,
        c_sky=args.c_sky, inertia=args.inertia, window=args.window, road_seeds=args.road_seeds,
        progress=progress)
    if args.json:
        print(json.dumps(report, indent=2, default=float))
        return 0
    print(paper.headline(report))
    print()
    print(paper.format_table(report))
    print(f"\nwrote {args.out / 'paper.json'}, {args.out / 'paper.txt'} and {len(report['figures'])} figures "
          f"(PNG) in {args.out}")
    return 0
