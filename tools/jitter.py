"""hil jitter LOG: period statistics, alive-counter gaps and bus load of a recorded CAN log.

Reads candump .log, .asc, .blf, ... (anything python-can reads, written by hil or by other
tools). Per message ID: frame count, interval percentiles, mean rate error against the DBC's
GenMsgCycleTime, cycle-to-cycle jitter (differences of consecutive intervals), late frames
(interval above 1.5 cycles) and missing frames (round(interval / cycle) - 1, summed). For each
alive counter (a signal named *_CNT, the E2E counter of the contract, or a signal named with
--counter; modulo 2 to the power of its length in bits) the gaps and lost frames; a
multiplexed counter counts in the frames where its multiplexer selects it. The bus load at
--bitrate with worst-case and exact bit stuffing (IFS included), overall and per ID; CAN FD
frames count with their FD lengths, the data phase of those with bit-rate switch at
--data-bitrate. IDs the DBC does not know get interval statistics without a cycle.

A frame that cannot be a CAN frame (an 11-bit ID above 0x7FF, a DLC above 15, ...) is skipped
and named in the report. A log whose stamps cannot be real time (more than 100 % bus load, or
periods far below the cycle while the counters lost nothing, as in a lock-step run stamped by
the wall clock) is said to be so.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil_suspension.canlog.jitter_report import analyse_log, report_lines
from hil_suspension.cli.progress import progress_wrapper
from hil_suspension.runtime.canbits import DEFAULT_DATA_BITRATE


def _signal_names(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected SIGNAL or MESSAGE.SIGNAL names, comma-separated; got {text!r}")
    return names


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("jitter", help="period jitter, counter gaps and bus load of a CAN log",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, help="CAN log: candump .log, .asc, .blf, .csv, .trc, ...")
    p.add_argument("--dbc", type=Path, default=None,
                   help="DBC with the cycle times and counters (default: the packaged suspension.dbc)")
    p.add_argument("--counter", type=_signal_names, default=[], metavar="SIGNAL[,SIGNAL...]",
                   help="more alive counters: signal names (in every message carrying them) or MESSAGE.SIGNAL, "
                        "besides the signals named *_CNT and the contract's E2E counters")
    p.add_argument("--bitrate", type=int, default=500_000, help="bit rate for the bus load, bit/s (default 500000)")
    p.add_argument("--data-bitrate", type=int, default=DEFAULT_DATA_BITRATE,
                   help="data-phase bit rate of CAN FD frames with bit-rate switch, bit/s "
                        f"(default {DEFAULT_DATA_BITRATE})")
    p.add_argument("--key", default=None, metavar="FILE",
                   help="SecOC key file: also count each secured message's frames by SecOC status")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--png", type=Path, default=None, metavar="OUT.png", help="histogram of the intervals per ID")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    progress = progress_wrapper(unit="frame", unit_scale=True, desc="reading")
    rep = analyse_log(args.log, args.dbc, args.bitrate, png=args.png, data_bitrate=args.data_bitrate, key=args.key,
                      counters=args.counter, progress=progress)
    lines = [json.dumps(rep, indent=2)] if args.json else report_lines(rep, str(args.log))
    if args.png is not None and not args.json:
        lines.append(f"  histograms: {rep['png']}")
    for line in lines:
        print(line)
    for warning in rep["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    return 0
