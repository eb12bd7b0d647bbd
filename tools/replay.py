"""``hil replay LOG``: play a log onto a bus with its original timing.

Each frame is due at ``start + (t - t0) / speed`` on a monotonic clock, ``t0`` being the
timestamp of the first frame played: an absolute schedule, so a late frame never delays the
ones after it (no drift). ``--fast`` sends as fast as the bus takes them. ``--loop N`` plays
the log N times, each pass starting where the previous one's last frame was due. Error
frames cannot be sent and are skipped (counted).

With ``--emulate-bitrate``, a timed replay first checks that the log's frames fit in that bit
rate at this speed (worst-case stuffing, over the whole replay) and refuses with the load when
they do not. A progress bar is shown on a terminal.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil_suspension.canlog.logio import parse_ids
from hil_suspension.canlog.replay import check_fits, plan_replay, replay
from hil_suspension.cli.progress import progress_bar
from hil_suspension.dbc.values import check_int, check_number
from hil_suspension.runtime import BusConfig, StopFlag, install_signal_handlers
from hil_suspension.runtime.bus import add_bus_arguments


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="play a log onto a bus with its original timing", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, metavar="LOG", help="log file (.log, .asc, .blf, .csv, .trc, ...)")
    add_bus_arguments(p)
    p.add_argument("--speed", type=float, default=1.0, metavar="FACTOR", help="time scale, 2 = twice as fast (default 1)")
    p.add_argument("--fast", action="store_true", help="no timing: as fast as the bus takes the frames")
    p.add_argument("--ids", default=None, metavar="ID,...", help="only these IDs, e.g. 0x100,0x101")
    p.add_argument("--loop", type=int, default=1, metavar="N", help="play the log N times (default 1)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    speed = check_number(args.speed, "--speed", positive=True)
    loops = check_int(args.loop, "--loop", low=1)
    ids = parse_ids(args.ids)
    plan = plan_replay(args.log, speed, loops, ids)  # a malformed log fails before the bus is opened
    config = BusConfig.from_args(args)
    load = None
    if config.emulate_bitrate:  # a timed replay must fit; --fast just goes as fast as the bus lets it
        load = (check_fits(plan, config.emulate_bitrate, config.emulate_data_bitrate, speed) if not args.fast
                else None)
    bar = progress_bar(total=len(plan), unit="frame", desc="replay")
    try:
        with install_signal_handlers(StopFlag()) as stop:
            stats = replay(config, plan, stop=stop, fast=args.fast, progress=bar.update if bar is not None else None)
    finally:
        if bar is not None:
            bar.close()
    summary = {"log": str(args.log), "bus": config.describe(), "planned": len(plan), "sent": stats.sent,
               "duration_s": stats.duration_s, "max_late_ms": 1000 * stats.max_late_s, "reason": stats.reason,
               "error_frames_skipped": plan.skipped, "speed": speed, "loops": loops, "fast": args.fast}
    if load is not None:
        summary["emulated_load_pct"] = None if load["load"] is None else 100 * load["load"]
    summary["warnings"] = list(plan.warnings)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        note = f", {plan.skipped} error frames skipped" if plan.skipped else ""
        fit = (f"; {summary['emulated_load_pct']:.1f} % of the emulated bit rate"
               if load is not None and load["load"] is not None else "")
        print(f"hil replay: {stats.sent} of {len(plan)} frames in {stats.duration_s:.3f} s onto {config.describe()} "
              f"({stats.reason}; latest frame {1000 * stats.max_late_s:.3f} ms late{note}{fit})")
    for warning in plan.warnings:  # after the summary, on stderr: what was read before the cut was played
        print(f"warning: {warning}", file=sys.stderr)
    return 0
