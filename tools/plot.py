"""hil plot: signals over time as a PNG, from a log or from a 'hil run' folder.

hil plot LOG: the DBC signals of a log (any format 'hil decode' reads), one panel per
signal over the time from the log's first frame; --signals picks them (default: every
signal the DBC gives a unit, i.e. the physical ones, of the messages in the log). The time
is what the log's stamps say: wall-clock time, or simulated time for a lock-step run
('hil run' in lock-step mode and 'hil log --sim-time' stamp the frames with it).

hil plot --run DIR: the vehicle response of a 'hil run' output folder from the plant's
own record: body and pitch acceleration, tyre and suspension deflection, actuator force,
front and rear, over simulated time.

--start and --end keep a time window: seconds from the log's first frame, or simulated
seconds of a run.

It always writes a PNG: --out, default the log with suffix .png, or DIR/response.png.
It prints one line: the PNG's path, the signals, frames (or plant steps) and the time span.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from hil_suspension.canlog.plot import PlotError, plot_log, plot_run
from hil_suspension.cli.progress import progress_wrapper


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds (a number), got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected seconds >= 0, got {text}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="signals of a log, or a 'hil run' vehicle response, as a PNG",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, nargs="?", metavar="LOG", help="log file (.log, .asc, .blf, .csv, .trc, ...)")
    p.add_argument("--run", type=Path, default=None, metavar="DIR", help="a 'hil run' output folder instead of a log")
    p.add_argument("--dbc", default=None, help="DBC file (default: the packaged suspension.dbc)")
    p.add_argument("--signals", default=None, metavar="NAME,...", help="signals to plot (default: all with a unit)")
    p.add_argument("--start", type=_seconds, default=None, metavar="S",
                   help="plot from S seconds after the first frame (a run: simulated seconds; default 0)")
    p.add_argument("--end", type=_seconds, default=None, metavar="S",
                   help="plot up to S seconds after the first frame (a run: simulated seconds; default: the end)")
    p.add_argument("--out", type=Path, default=None, metavar="PNG",
                   help="output PNG (default: the log with suffix .png, or DIR/response.png)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    if (args.log is None) == (args.run is None):
        raise PlotError("give either a LOG or --run DIR")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise PlotError(f"the time window is empty: --end {args.end:g} s is not after --start {args.start:g} s")
    if args.run is not None:
        if args.dbc is not None or args.signals is not None:
            raise PlotError("--dbc and --signals select a log's signals; --run DIR plots the run's vehicle response")
        plotted = plot_run(args.run, args.out, start_s=args.start, end_s=args.end)
    else:
        progress = progress_wrapper(unit="frame", unit_scale=True, desc="hil plot")
        plotted = plot_log(args.log, args.out, dbc=args.dbc, signals=args.signals, start_s=args.start,
                           end_s=args.end, progress=progress)
    print(f"hil plot: {plotted.describe()}")
    for warning in plotted.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 0
