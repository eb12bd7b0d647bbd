"""Helper for the vcan tests: cantools' own decode command in a process forked by NodeProcess.

``main([INFILE, *ARGS])`` is ``cantools decode ARGS < INFILE``, through cantools' decode subparser
as ``cantools._main`` registers it; forked, so a slow guest does not import cantools again, nor the
matplotlib that cantools' plot command imports. No side effects at import (it is preloaded).
"""

from __future__ import annotations

import argparse
import sys

from cantools.subparsers import decode


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="cantools")
    decode.add_subparser(parser.add_subparsers(dest="subcommand", required=True))
    args = parser.parse_args(["decode", *argv[1:]])
    with open(argv[0]) as stdin:
        sys.stdin = stdin
        args.func(args)
    return 0
