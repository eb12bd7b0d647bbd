"""Every log-reading command on a corrupt file of each format python-can reads here (issue 15).

Garbage bytes are one ``error:`` line and exit 2 in ``hil decode``, ``jitter``, ``plot`` and
``replay``. A truncated file (a valid log cut at 60 %, inside a line or an object; for ``.gz``
inside the compressed stream) is read up to the cut: the command does its work on what was
there, exits 0 and says so in one ``warning: log ... is truncated`` line (a truncated SQLite file
cannot be read at all: one error line). All of them read through ``logio.read_log``; a command
that does not pass its ``on_truncated`` yet is an expected failure, named below.
"""

from __future__ import annotations

import gzip
import random
import uuid
from pathlib import Path

import can
import pytest

from hil_suspension.cli import main

FORMATS = [".log", ".asc", ".blf", ".csv", ".trc", ".db", ".log.gz", ".asc.gz", ".csv.gz", ".trc.gz", ".blf.gz"]
COMMANDS = ["decode", "jitter", "plot", "replay"]

#: (command, kind) that fail today, for the lead to fix in the command's module
XFAIL: dict[tuple[str, str], str] = {}


def _frames() -> list[can.Message]:
    """PLANT_TRUTH_F frames (classic CAN in both contracts, signals with units: something to plot)."""
    return [can.Message(arbitration_id=0x7F0, is_extended_id=False, data=bytes([i % 256, 0, 2, 0, 3, 0, 4, 0]),
                        timestamp=100.0 + 0.001 * i, channel=0) for i in range(300)]


def _write(path: Path) -> Path:
    if path.suffix == ".gz":
        inner = _write(path.parent / ("inner-" + path.name[: -len(".gz")]))
        path.write_bytes(gzip.compress(inner.read_bytes()))
        return path
    with can.Logger(str(path)) as writer:
        for m in _frames():
            writer.on_message_received(m)
    return path


def _cut(data: bytes) -> bytes:
    """``data`` cut at 60 %, not at a line end (so a text log's last line is visibly cut)."""
    n = len(data) * 6 // 10
    while data[n - 1:n] in (b"\r", b"\n", b" "):
        n -= 1
    return data[:n]


@pytest.fixture(scope="module")
def corrupt(tmp_path_factory) -> dict[tuple[str, str], Path]:
    tmp = tmp_path_factory.mktemp("corrupt")
    rng = random.Random(15)
    out = {}
    for suffix in FORMATS:
        good = _write(tmp / f"good{suffix}")
        out[(suffix, "garbage")] = tmp / f"garbage{suffix}"
        out[(suffix, "garbage")].write_bytes(bytes(rng.randrange(256) for _ in range(3000)))
        out[(suffix, "truncated")] = tmp / f"truncated{suffix}"
        out[(suffix, "truncated")].write_bytes(_cut(good.read_bytes()))
    return out


def _argv(command: str, path: Path, tmp_path: Path) -> list[str]:
    if command == "plot":
        return ["plot", str(path), "--out", str(tmp_path / "x.png")]
    if command == "replay":
        return ["replay", str(path), "-i", "virtual", "-c", f"corrupt-{uuid.uuid4().hex[:8]}", "--fast"]
    return [command, str(path)]


def _cases():
    for command in COMMANDS:
        for kind in ("garbage", "truncated"):
            for suffix in FORMATS:
                reason = XFAIL.get((command, kind)) if not (kind == "truncated" and suffix == ".db") else None
                marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
                yield pytest.param(command, kind, suffix, marks=marks, id=f"{command}-{kind}-{suffix}")


@pytest.mark.parametrize("command, kind, suffix", list(_cases()))
def test_a_corrupt_log_is_one_error_line_and_a_truncated_one_a_warning(corrupt, command, kind, suffix, tmp_path, capsys):
    path = corrupt[(suffix, kind)]
    capsys.readouterr()
    status = main(_argv(command, path, tmp_path))
    err = capsys.readouterr().err.strip().splitlines()
    if kind == "garbage" or suffix == ".db":  # a cut SQLite file cannot be read at all
        assert status == 2 and len(err) == 1 and err[0].startswith("error: ") and str(path) in err[0], err
        return
    assert not [line for line in err if line.startswith("error")], err
    warnings = [line for line in err if line.startswith("warning: ")]
    assert status == 0 and len(warnings) == 1, err
    assert warnings[0].startswith(f"warning: log {path} is truncated: ") and "frames before the cut were read" in warnings[0]
