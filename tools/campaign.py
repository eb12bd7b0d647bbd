"""``hil campaign FILE.toml``: a matrix of closed-loop lock-step runs over CAN on Dask, judged by oracles.

The campaign file names a base scenario, the axes of the matrix (any scenario key: laws, gains,
roads, speeds, vehicles, seeds, faults) and the oracles every run must pass
("tire_deflection_rms_front < 0.007", "cycles_to_detection <= 3"); everything is checked before
any run starts. The runs go to an embedded Dask LocalCluster on 127.0.0.1 (--workers N worker
processes) or to a running cluster (--scheduler tcp://HOST:8786), or one by one in this process
(--serial). Each run's result is written to OUT/results/ the moment it arrives: a killed campaign,
started again with the same command, runs only what is missing. At the end: the table
(OUT/campaign.parquet, or .csv without pyarrow), OUT/campaign.json with the summary, and
OUT/oracles.png. A failing run keeps its log and report in OUT/runs/HASH/.

Exit status: 0 when every run passed, 1 when a run failed an oracle or could not complete (or
some are still to run), 2 for a bad campaign file; SIGTERM or Ctrl-C stop it cleanly (the table
of what ran is written; 143 / 130).
"""

from __future__ import annotations

import argparse
import functools
import json
import signal
from pathlib import Path

from hil_suspension.campaign import load, run_campaign
from hil_suspension.campaign.store import summary_lines
from hil_suspension.campaign.task import BUSES
from hil_suspension.cli.progress import progress_bar
from hil_suspension.runtime import StopFlag, install_signal_handlers


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="run a matrix of scenarios on Dask, with pass/fail oracles",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, metavar="FILE.toml", help="the campaign file")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=2, help="worker processes of the embedded LocalCluster (default 2)")
    where.add_argument("--scheduler", metavar="tcp://HOST:8786", help="run on this Dask scheduler's workers instead")
    where.add_argument("--serial", action="store_true", help="no Dask: one run after another in this process")
    p.add_argument("--bus", choices=BUSES, default="inprocess",
                   help="inprocess: python-can's virtual bus in the worker (default); auto: vcan0 where a worker has it")
    p.add_argument("--out", type=Path, default=None, help="campaign folder (default out/campaign/NAME)")
    p.add_argument("--keep-all", action="store_true", help="keep every run's folder, not only the failing ones'")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (it is shown only on a terminal)")
    p.add_argument("--json", action="store_true", help="print the summary and file names as JSON")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    campaign = load(args.file)  # every run built and every oracle parsed before anything starts
    out = args.out if args.out is not None else Path("out/campaign") / campaign.name
    progress = None if args.no_progress else functools.partial(progress_bar, unit="run", desc="campaign")
    stop = StopFlag()
    with install_signal_handlers(stop):
        result = run_campaign(campaign, out, workers=args.workers, scheduler=args.scheduler, serial=args.serial,
                              bus=args.bus, keep=args.keep_all, progress=progress, stop=stop)
    s = result["summary"]
    if args.json:
        print(json.dumps({"summary": s, "files": result["files"]}, indent=2))
    else:
        for line in summary_lines(s):
            print(line)
        print("wrote " + ", ".join(f for f in result["files"].values() if f))
    if stop:
        return 128 + (signal.SIGTERM if stop.reason == "SIGTERM" else signal.SIGINT)
    return 0 if s["pass"] == s["runs"] else 1
