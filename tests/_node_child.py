"""Helper for tests/test_process.py: node programs started by runtime.process.NodeProcess."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path


def main(argv: list[str]) -> int:
    mode, ready = argv[0], Path(argv[1])
    if mode == "serve":  # ready, then until SIGTERM, then a clean exit
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        ready.write_text("ready\n")
        signal.sigwait({signal.SIGTERM})
        return 0
    if mode == "exit":  # never ready: exits with the given status
        return int(argv[2])
    if mode == "env":  # what it was started with
        print("hello from the node")
        print("and its error", file=sys.stderr)
        Path(argv[2]).write_text(json.dumps({"var": os.environ.get("HIL_TEST_VAR"), "cwd": os.getcwd(),
                                             "path": sys.path, "pid": os.getpid()}))
        return 0
    if mode == "stubborn":  # ready, ignores SIGTERM
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        ready.write_text("ready\n")
        while True:
            signal.pause()
    if mode == "starting":  # alive, never ready, until killed
        while True:
            signal.pause()
    raise SystemExit(f"unknown mode {mode}")


def other(argv: list[str]) -> int:
    return 7
