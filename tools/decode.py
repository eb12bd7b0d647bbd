"""hil decode LOG: a log's frames as DBC signals, a table (default) or --csv.

Reads every format python-can reads (.log candump -L, .asc, .blf, .csv, .trc, .db, and these
gzip-compressed: .asc.gz, .log.gz, ...), also logs written by other tools. Signals are decoded
with cantools through any database it reads (--dbc: DBC, KCD, SYM or ARXML); value tables show
their names (as cantools decode does; --no-decode-choices shows the numbers). With this
project's contract each protected message also gets its E2E Profile 2 status per frame: OK,
INITIAL, REPEATED, OK_SOME_LOST, WRONG_SEQUENCE, WRONG_CRC.

Every frame is accounted for in the summary on stderr: shown, not selected, or of an ID the
database does not know (skipped and counted; --unknown raw lists them with their raw bytes).
Error frames and remote requests (RTR) are rows of their own; a frame whose ID length or CAN FD
flag differs from its DBC message is not decoded as that message (the row says why). A
truncated log (a recording killed mid-write, a file cut short) is decoded up to the cut, then a
warning line says so; the exit status stays 0.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from hil_suspension.canlog.decode import decode_log


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("decode", help="decode a log through the DBC (table or CSV, E2E status)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("log", type=Path, metavar="LOG",
                   help="log file (.log, .asc, .blf, .csv, .trc, .db, also .gz-compressed); "
                        "- reads candump -L lines from standard input")
    p.add_argument("--dbc", default=None, metavar="FILE",
                   help="database: .dbc, .kcd, .sym or .arxml (default: the packaged suspension.dbc)")
    p.add_argument("--csv", action="store_true", help="CSV on stdout instead of a table")
    p.add_argument("--key", default=None, metavar="FILE",
                   help="SecOC key file: also verify each secured frame (a SecOC column; freshness from the log's start)")
    p.add_argument("--messages", default=None, metavar="NAME,...", help="only these messages")
    p.add_argument("--signals", default=None, metavar="NAME,...", help="only these signals")
    p.add_argument("--unknown", choices=("skip", "raw"), default="skip",
                   help="IDs not in the DBC: skip and count (default) or show raw")
    p.add_argument("--no-decode-choices", dest="decode_choices", action="store_false",
                   help="show value-table signals as numbers, not as their names")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    # an unreadable log or a bad name fails here: one error line, no table header
    log = decode_log(args.log, args.dbc, args.messages, args.signals, raw_unknown=args.unknown == "raw", key=args.key,
                     decode_choices=args.decode_choices)
    for note in log.notes:
        print(f"note: {note}", file=sys.stderr)
    # a reader that goes away (| head) ends the command quietly, as for every command (hil_suspension.cli.main)
    if args.csv:
        csv.writer(sys.stdout, lineterminator="\n").writerows(log.csv())
    else:
        for line in log.table():
            print(line)
    sys.stdout.flush()
    print(log.summary_line(), file=sys.stderr)
    # a truncated log: everything before the cut was printed; exit 0, the frames shown are sound
    for warning in log.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 0
