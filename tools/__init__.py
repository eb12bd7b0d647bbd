"""The ``hil`` command: one subcommand per job, one module per subcommand.

Errors of ours (:class:`dbc.errors.HilError`) and bad input print one line
``error: ...`` and exit with status 2; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

if __name__ != "hil_suspension.cli":  # this folder imported by its own name, from the repository root
    raise ImportError(f"import hil_suspension.cli, not {__name__}: the folder tools/ is installed as hil_suspension.cli (pip install -e .)")

import argparse
import importlib
import importlib.metadata
import re
import logging
import os
import select
import sys

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import one_line
from hil_suspension.runtime.cli import OneLineParser

#: subcommand modules, in the order ``hil --help`` lists them
SUBCOMMANDS = ["run", "plant", "ecu", "log", "decode", "plot", "replay", "paper", "sweep", "estimate", "bench", "jitter", "keys", "vcan", "vm", "campaign", "diag"]


#: subcommands that are a node process: everything after their name is the node's own command line
NODES = {"plant": ("hil_suspension.plant.__main__", "plant"), "ecu": ("hil_suspension.ecu.__main__", "ECU")}


def _chosen(argv: list[str]) -> str | None:
    """The subcommand named on the command line, if it is one of ours (skipping ``--debug``/``-v``)."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in SUBCOMMANDS else None
    return None


_ROLE = re.compile(r":[a-z]+:`~?([^`]*)`")


def plain(text: str | None) -> str | None:
    """Help text without the docstrings' reST markup: ``x`` and :func:`a.b` read as x and a.b
    (``~a.b.c`` as c), so --help is plain text while the docstrings stay the API's documentation."""
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(1).rsplit(".", 1)[-1] if m.group(0).count("~") else m.group(1), text)
    return text.replace("``", "")


def _plain_parser(parser: argparse.ArgumentParser) -> None:
    parser.description, parser.epilog = plain(parser.description), plain(parser.epilog)
    for action in parser._actions:
        action.help = plain(action.help) if isinstance(action.help, str) else action.help
        if isinstance(action, argparse._SubParsersAction):
            for choice in action._choices_actions:
                choice.help = plain(choice.help)
            for sub in action.choices.values():
                _plain_parser(sub)
    for group in parser._action_groups:
        group.description = plain(group.description)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``hil`` parser; with ``only``, just that subcommand's module is imported (fast start-up:
    ``hil log`` need not import the estimator, matplotlib or scipy.stats)."""
    parser = OneLineParser(
        prog="hil",
        description="Hardware-in-the-loop CAN emulator for active vehicle suspension.",
    )
    parser.add_argument("--version", action="version", version=f"hil {_version()}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in [only] if only else SUBCOMMANDS:
        if name in NODES:  # listed here; main() hands their command line to the node itself
            sub.add_parser(name, help=f"run the {NODES[name][1]} node alone (hil {name} --help for its flags)",
                           add_help=False)
            continue
        try:
            module = importlib.import_module(f"hil_suspension.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"hil_suspension.cli.{name}":
                continue  # subcommand not part of this build
            raise
        module.add_parser(sub)
    _plain_parser(parser)
    return parser


def _version() -> str:
    try:
        return importlib.metadata.version("hil-suspension")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    chosen = _chosen(argv)
    if chosen in NODES:  # hil plant --help is the plant's help: the rest is the node's command line
        return int(importlib.import_module(NODES[chosen][0]).main(argv[argv.index(chosen) + 1:]) or 0)
    parser = build_parser(chosen)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(name)s %(levelname)s: %(message)s",
    )
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # here, not at exit: a reader gone (| head) is then caught below
        return status
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError as exc:
        if not _stdout_closed():
            return _error(args, exc)  # a pipe to something else: an error like any other
        return _quiet_exit()
    except (HilError, OSError, ValueError) as exc:
        return _error(args, exc)


def _error(args: argparse.Namespace, exc: Exception) -> int:
    if args.debug:
        raise exc
    print(f"error: {one_line(exc)}", file=sys.stderr)
    return 2


#: exit status when the reader of standard output went away: 128 + SIGPIPE, what a shell reports
#: for cat, grep or sort killed by SIGPIPE in ``... | head -1`` (seen with ``set -o pipefail``)
BROKEN_PIPE_STATUS = 128 + 13


def _stdout_closed() -> bool:
    """Whether standard output is a pipe whose reader has gone (poll reports POLLERR for it)."""
    try:
        poll = select.poll()
        poll.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & select.POLLERR for _, events in poll.poll(0))
    except (AttributeError, OSError, ValueError):  # no file descriptor (captured) or no poll
        return False


def _quiet_exit() -> int:
    """End quietly as cat does when its reader is gone: no message, status 141.

    Python's recipe (the signal module's docs, "Note on SIGPIPE"): what is still buffered for
    stdout cannot be written, so stdout is pointed at /dev/null, else the flush at exit fails
    again with "Exception ignored ... BrokenPipeError" on stderr. Dying of SIGPIPE as cat does
    (SIG_DFL) is not used: hil run must finish writing its results even when its reader is gone.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return BROKEN_PIPE_STATUS


