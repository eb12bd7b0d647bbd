"""hil log OUT: record a bus to a candump .log, an .asc or a .blf (by suffix).

It records until --duration seconds have passed, --count frames were recorded, or SIGINT
(Ctrl-C) or SIGTERM; frames already received when it stops are still written, then the file
is closed. The file is written batch by batch as frames arrive, so a .log that was killed
keeps everything up to its last complete line (an .asc lacks its closing line, a .blf loses
its last block of frames).

Dropped frames: on socketcan, the frames the kernel dropped while recording (the recorder's
socket queue and the interface's rx_dropped) are counted and reported; other interfaces
report none. A larger --receive-buffer drops fewer frames on a busy machine.

--decode shows the latest decoded value of each message (or of the names given) every
--view-interval seconds on stdout; the recording never waits for the display. Without it,
a frame counter runs on stderr when stderr is a terminal.

--sim-time stamps the frames with simulated time instead of the wall clock, for a lock-step
run of the plant and the ECU (which runs faster or slower than real time): each plant step
is one SENS_FRONT cycle of the DBC (--dbc) after the first frame, so the log shows the run's
real rhythm to 'hil jitter', 'hil plot', 'hil replay' and canplayer. --duration stays wall-clock
seconds of recording.

The last line sums up: frames, seconds, frames per second, the file, the bus, why it stopped
(duration, count, SIGINT, SIGTERM), what the stamps are and the frames dropped.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from hil_suspension.canlog.logio import WRITE_SUFFIXES, load_database, parse_ids
from hil_suspension.cli.progress import progress_bar
from hil_suspension.canlog.record import (MAX_RECEIVE_BUFFER_BYTES, RECEIVE_BUFFER_BYTES, LiveView,
                                          SimulatedStamps, buffer_note, record, view_selection)
from hil_suspension.dbc import Contract
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import ConfigError, one_line
from hil_suspension.runtime import BusConfig, StopFlag, install_signal_handlers
from hil_suspension.runtime.bus import add_bus_arguments


def _positive(kind: type) -> Callable[[str], float | int]:
    def parse(text: str) -> float | int:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a {kind.__name__}, got {text!r}") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"expected a value > 0, got {text}")
        return value
    return parse


def _receive_buffer(text: str) -> int:
    value = int(_positive(int)(text))
    if value > MAX_RECEIVE_BUFFER_BYTES:
        raise argparse.ArgumentTypeError(f"at most {MAX_RECEIVE_BUFFER_BYTES} bytes (the kernel doubles it into an int), "
                                         f"got {value}")
    return value


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("log", help="record a bus to .log/.asc/.blf", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", type=Path, metavar="OUT", help=f"log file; format by suffix: {', '.join(WRITE_SUFFIXES)}")
    add_bus_arguments(p)
    p.add_argument("--dbc", default=None, help="DBC file (default: the packaged suspension.dbc)")
    p.add_argument("--duration", type=_positive(float), default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--count", type=_positive(int), default=None, metavar="N", help="stop after N frames")
    p.add_argument("--ids", default=None, metavar="ID,...", help="record only these IDs, e.g. 0x100,0x101")
    p.add_argument("--receive-buffer", type=_receive_buffer, default=RECEIVE_BUFFER_BYTES, metavar="BYTES",
                   help=f"socket receive buffer to ask the kernel for, bytes (default {RECEIVE_BUFFER_BYTES}: "
                        "seconds of the contract's traffic); what overflows it is counted as dropped")
    p.add_argument("--sim-time", action="store_true",
                   help="stamp the frames with the simulated time of a lock-step run (its DBC: --dbc)")
    p.add_argument("--decode", nargs="?", const="", default=None, metavar="NAME,...",
                   help="live decoded view on stdout: all messages, or these message and signal names")
    p.add_argument("--view-interval", type=_positive(float), default=0.5, metavar="S",
                   help="seconds between two live views (default 0.5)")
    p.set_defaults(func=main)


def _sim_stamps(dbc: str | None) -> SimulatedStamps:
    try:
        return SimulatedStamps.for_contract(Contract.load(dbc))
    except HilError as exc:
        raise ConfigError(f"--sim-time needs the lock-step contract (SENS_FRONT, ACT_CMD) in its DBC "
                       f"{dbc or '(the packaged one)'}: {one_line(exc)}") from None


@contextmanager
def _counter(show: bool, total: int | None) -> Iterator[Callable[[int], None] | None]:
    """A frame counter on stderr (a terminal only), updated with the frames written so far."""
    bar = progress_bar(total=total, unit="frame", unit_scale=True, desc="hil log", leave=True) if show else None
    if bar is None:
        yield None
        return
    with bar:
        def update(frames: int) -> None:
            bar.update(frames - bar.n)
        yield update


def main(args: argparse.Namespace) -> int:
    # everything that can be wrong with the options fails here, before a file is touched
    database = load_database(args.dbc)
    view = None
    if args.decode is not None:
        view = LiveView(database, view_selection(database, args.decode), args.view_interval, out=sys.stdout)
    ids = parse_ids(args.ids)
    config = BusConfig.from_args(args)
    stamps = _sim_stamps(args.dbc) if args.sim_time else None
    # SIGINT/SIGTERM from here on stop the recording cleanly, also one that comes while it starts
    with install_signal_handlers(StopFlag()) as stop, \
            _counter(view is None and sys.stderr.isatty(), args.count) as progress:
        rec = record(config, args.out, stop=stop, duration_s=args.duration, count=args.count, ids=ids,
                     receive_buffer=args.receive_buffer, view=view, stamps=stamps, progress=progress)
    stats = rec.stats
    rate = f"{stats.frames / stats.duration_s:.0f}" if stats.duration_s > 0 else "0"
    how = ("wall-clock stamps" if stamps is None else
           f"simulated-time stamps ({stamps.step + 1 if stats.frames else 0} steps of {stamps.step_s * 1e3:g} ms)")
    idle = f"; nothing was received: is anything sending on {config.describe()}?" if not stats.frames else ""
    print(f"hil log: {stats.frames} frames in {stats.duration_s:.3f} s ({rate} frames/s) to {rec.path} "
          f"from {config.describe()} ({stats.reason}); {how}; {rec.drops.describe(config.channel)}"
          f"{buffer_note(rec.receive_buffer, rec.receive_buffer_asked)}{idle}")
    return 0
