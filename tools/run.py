"""``hil run [SCENARIO]``: the plant and the ECU over CAN, recorded, stopped, reported.

By default both nodes run as separate processes on socketcan vcan0. With no bus flag and no
usable vcan0 on this host, it says so in one line and runs both nodes in this process over
python-can's virtual interface instead (results real, timings not representative). A bus
named explicitly that is not there is an error, never a silent fallback.

The report: vehicle metrics over CAN beside the same scenario simulated offline with ideal
state feedback; the estimator's error against the plant's truth and its consistency (NIS);
timing (loop lateness, overruns, sensor-to-actuator latency); frames rejected and saturated.
--json prints it for machines.

While it runs, a progress bar on stderr (a terminal only) shows the simulated seconds done and
the real-time factor; --live shows instead, a few times a second, the ECU's mode, fault flags and
forces, the estimator's error against the plant's truth and the loops' lateness. The response
plot is written to the run folder as response.png (--no-png: not). SIGTERM or Ctrl-C stops the
nodes cleanly and prints the report of what ran, marked as stopped early; the exit status is
then 143 (SIGTERM) or 130 (SIGINT).

A scenario (a TOML file, or the name of a shipped one: hil run paper-iwm-groundhook) sets any
of the options below; options given as well override it.
"""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
from typing import Any, TextIO

from hil_suspension.bench.live import LiveLine, Progress
from hil_suspension.bench.report import stopped_text
from hil_suspension.bench.runner import RunStopped, execute
from hil_suspension.bench.scenario import add_run_arguments, command_line
from hil_suspension.runtime import StopFlag, install_signal_handlers


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the plant and the ECU over CAN and report",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("scenario", nargs="?", default=None, metavar="SCENARIO",
                   help="scenario: a TOML file or a shipped name; flags override its values")
    add_run_arguments(p)
    p.add_argument("--live", action="store_true",
                   help="show the running loop a few times a second on stderr (instead of the progress bar)")
    p.add_argument("--no-png", action="store_true", help="do not write the response plot response.png")
    p.add_argument("--threads", action="store_true",
                   help="in-process lock-step: run the ECU in a thread of its own instead of stepping both nodes "
                        "from one thread (same results bit for bit, slower; real time always uses threads)")
    p.set_defaults(func=main)


class _Bar:
    """Simulated seconds done of the total, with the real-time factor (tqdm: a terminal only)."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.bar: Any = None

    def __call__(self, progress: Progress) -> None:
        if progress.total_s is None or not self.out.isatty():
            return  # off a terminal no bar at all (tqdm would still start its monitor thread)
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=progress.total_s, unit="s", disable=None, file=self.out, leave=False,
                            bar_format="{l_bar}{bar}| {n:.1f}/{total:g} s simulated [{elapsed}<{remaining}{postfix}]")
        self.bar.n = progress.sim_s
        rtf = progress.real_time_factor
        self.bar.set_postfix_str(f"{rtf:.2f}x real time" if rtf else "", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class _Live:
    """The live line: rewritten in place on a terminal, one line each time elsewhere."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.view = LiveLine()
        self.tty = out.isatty()
        self.shown = False

    def __call__(self, progress: Progress) -> None:
        line = self.view.line(progress)
        if self.tty:  # cut to the terminal's width: a wrapped line would not be rewritten in place
            self.out.write("\r\x1b[K" + line[:max(20, shutil.get_terminal_size().columns - 1)])
        else:
            self.out.write(line + "\n")
        self.out.flush()
        self.shown = True

    def close(self) -> None:
        if self.tty and self.shown:
            self.out.write("\n")
            self.out.flush()
        self.shown = False


def _status(reason: str | None) -> int:
    """128 + the signal's number for a run a signal stopped (130 SIGINT, 143 SIGTERM)."""
    try:
        return 128 + signal.Signals[reason or ""].value
    except KeyError:
        return 1


def main(args: argparse.Namespace) -> int:
    scenario = command_line(args.scenario, args)
    stop = StopFlag()
    show = _Live(sys.stderr) if args.live else _Bar(sys.stderr)
    with install_signal_handlers(stop):
        try:
            report = execute(scenario, stop=stop, watch=show, png=not args.no_png,
                             scheduler="threads" if args.threads else "cooperative")
        except RunStopped as exc:
            show.close()
            print(f"error: {exc}", file=sys.stderr)
            return _status(exc.reason)
        finally:
            show.close()
    print(report.to_json() if scenario.run.json else report.format())
    if report.stopped:
        print(f"hil run: {stopped_text(report.stopped)}", file=sys.stderr)
        return _status(report.stopped["reason"])
    return 0
