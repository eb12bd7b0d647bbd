"""The command line of a node process (``hil plant`` / ``python -m hil_suspension.plant``, ``hil ecu`` / ``python -m hil_suspension.ecu``).

Both nodes share it: parse the flags, open the node as a context manager under
SIGINT/SIGTERM handlers, run until done or signalled, shut down cleanly (results
written), and turn our errors into one ``error: ...`` line with exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Callable, NoReturn

from hil_suspension.dbc.errors import HilError

from hil_suspension.dbc.values import one_line

from .bus import BusConfig
from .errors import RuntimeConfigError
from .node import StopFlag, install_signal_handlers
from .options import convert, from_dict, options_of, to_dict


class OneLineParser(argparse.ArgumentParser):
    """An argument parser whose errors are one line, ``error: PROG: MESSAGE (see PROG --help)``,
    and exit status 2 (argparse's own prints the usage first). Subcommand parsers inherit it."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {self.prog}: {message} (see {self.prog} --help)\n")


def write_node_file(path: str | Path, config: Any, bus: BusConfig) -> Path:
    """The one file a node process is given (``--config FILE``): its bus and its configuration."""
    path = Path(path)
    path.write_text(json.dumps({"bus": dataclasses.asdict(bus), "config": to_dict(config)}, indent=1) + "\n")
    return path


def read_node_file(path: str | Path, cls: type) -> tuple[Any, BusConfig]:
    """``(config, bus)`` from a file of :func:`write_node_file`, checked as any construction is."""
    try:
        data = json.loads(Path(path).read_text())
        bus, config = data["bus"], data["config"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RuntimeConfigError(f"cannot read node configuration {path}: {one_line(exc)}") from None
    return from_dict(cls, config), BusConfig(**bus)


def check_flags(args: argparse.Namespace, config_class: type) -> None:
    """Each flag given, alone, by its field's own check (``config_class.CHECKS``), so that a bad
    value is an error naming its flag: ``--duration: duration must be > 0 s, got 0.0``."""
    checks = getattr(config_class, "CHECKS", {})
    labels = getattr(config_class, "LABELS", {})
    values = vars(args)
    for name, f in options_of(config_class).items():
        flag = f.metadata["flag"]
        if flag and name in checks and name in values:
            value = convert(f, values[name], where=flag.split("/")[-1])
            try:
                checks[name](value, labels.get(name, name))
            except (HilError, ValueError) as exc:
                raise RuntimeConfigError(f"{flag.split('/')[-1]}: {one_line(exc)}") from None


def node_main(prog: str, add_arguments: Callable[[argparse.ArgumentParser], None],
              config_from_args: Callable[[argparse.Namespace], Any], config_class: type,
              build: Callable[[Any, BusConfig], Any], argv: list[str] | None = None) -> int:
    """Parse the node's flags (or ``--config FILE``), build the node, run it until done or signalled."""
    parser = OneLineParser(prog=prog, description=(
        f"{prog}: this node of the loop alone on a CAN bus, against its peer (hil plant and hil ecu "
        "started separately; hil run starts both). It runs until done or Ctrl-C / SIGTERM and then "
        "writes its results (--result). A bad flag is one error line and exit status 2."))
    add_arguments(parser)
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="the node's bus and configuration as one JSON file (what hil run writes); "
                             "then no other node flag is read")
    parser.add_argument("--ready-file", default=None, metavar="FILE", help="touch this file once the node listens on the bus")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    args = parser.parse_args(argv)
    stop = StopFlag()

    def ready() -> None:
        if args.ready_file:
            Path(args.ready_file).write_text("ready\n")

    try:
        if args.config:
            config, bus = read_node_file(args.config, config_class)
        else:
            check_flags(args, config_class)
            config, bus = config_from_args(args), BusConfig.from_args(args)
        with install_signal_handlers(stop), build(config, bus) as node:
            node.run(stop, ready=ready)
    except KeyboardInterrupt:
        return 130
    except (HilError, OSError, ValueError) as exc:
        if args.debug:
            raise
        print(f"error: {prog}: {one_line(exc)}", file=sys.stderr)  # as its parser's errors read
        return 2
    return 0
