"""What the vcan tests share: peers that wait for progress, not for fixed guesses.

- :class:`Candump` records with can-utils' ``candump -L`` (an independent recorder) and
  waits until the kernel has registered its socket, instead of sleeping and hoping;
  it asks for a large receive buffer and monitors drops (``-d``), so a lost frame is
  reported, never silent.
- :func:`node` starts a node (ECU, plant, ``hil log``, ...) as its own OS process from
  the preloaded fork server of :mod:`runtime.process`.
- :func:`by_sender` compares two recordings the way a CAN bus defines order: frames of
  one sender keep their order on every receiver; frames two senders put on the bus at
  the same moment may reach two receivers in either order (each CPU delivers the frames
  its sender queued), so the merge across senders is not compared.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import signal
import subprocess
import time
from collections.abc import Callable
from multiprocessing import forkserver
from pathlib import Path

#: what the fork server imports once, for every process the vcan tests start from Python
PRELOAD = ["hil_suspension.plant.__main__", "hil_suspension.ecu.__main__", "hil_suspension.cli", "hil_suspension.bench.runner", "hil_suspension.canlog.record", "hil_suspension.canlog.replay", "hil_suspension.cli.log", "hil_suspension.cli.replay",
           "_cantools_decode", "hil_suspension.ecu.kalman"]  # filterpy, as the ECU imports it

# started before anything heavy is imported here (even `runtime` imports python-can), so the server's
# imports run beside this process's own on the guest's second CPU; runtime.process uses this server
# only when tests/run.sh runs the vcan suite (HIL_VCAN_SUITE=1): the unit suite imports the vcan test
# modules only to deselect them (elsewhere the server starts with the first node, as in hil run)
if os.environ.get("HIL_VCAN_SUITE") == "1" and Path("/sys/class/net/vcan0").exists():
    multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)
    forkserver.ensure_running()

import can  # noqa: E402
import pytest  # noqa: E402

from hil_suspension.runtime.process import NodeProcess, Stall, preload  # noqa: E402

preload(*PRELOAD)

CHANNEL = "vcan0"

#: candump's receive buffer (-r): several seconds of the contract's traffic
CANDUMP_RCVBUF = 16 << 20

#: seconds without progress before a wait gives up (a busy emulated VM is slow, never stuck)
STALL_S = 120.0

_DROPCOUNT = re.compile(r"DROPCOUNT: dropped (\d+) CAN frame")


def wait_for(cond: Callable[[], bool], what: str, progress: Callable[[], object] | None = None,
             stall_s: float = STALL_S, poll_s: float = 0.02) -> None:
    """Wait until ``cond()``; fail after ``stall_s`` seconds in which ``progress()`` (if given)
    returned nothing new."""
    last_seen = progress() if progress else None
    stall = Stall(stall_s)
    while not cond():
        seen = progress() if progress else None
        moved, last_seen = seen != last_seen, seen
        assert not stall.check(moved), f"no progress for {stall_s:g} s waiting for {what}"
        time.sleep(poll_s)


#: receive buffers past net.core.rmem_max (SO_RCVBUFFORCE) need root, as tests/run.sh runs in CI
ROOT_USER = os.geteuid() == 0


def assert_lossless(what: str, drops: int | None) -> None:
    """No frame lost by recorder ``what``. As root (CI) that is asserted; elsewhere the receive
    buffers are capped at net.core.rmem_max, and a counted loss skips the comparison."""
    if drops and not ROOT_USER:
        pytest.skip(f"{what} dropped {drops} frames (counted by the kernel): not root, so its receive buffer "
                    "is capped at net.core.rmem_max; run as root for the lossless comparison")
    assert drops == 0, f"{what} lost {drops} frames"


#: an ID outside the contract, sent by the tests to mark the start and the end of a recording
MARKER_ID = 0x7FD


def _marker(tag: int) -> can.Message:
    return can.Message(arbitration_id=MARKER_ID, data=[tag], is_extended_id=False)


class Candump:
    """``candump -L -d -r BYTES vcan0`` into a file, from before the first frame of the test
    until after its last, with nothing guessed:

    - start: marker frames (``MARKER_ID``) are sent until candump has written one, so its
      socket is bound;
    - end: one more marker, and candump is stopped once it has written it, so it has read
      every frame sent before (a frame is delivered to all sockets in order per sender);
    - its output is line-buffered (``stdbuf -oL``), so the file shows what it has read;
    - ``-d``: candump reports the frames its socket dropped; :attr:`drops` sums them.

    Markers are removed from the file; other recorders that saw them drop them with
    :func:`frames` (it leaves ``MARKER_ID`` out).
    """

    def __init__(self, path: Path, channel: str = CHANNEL) -> None:
        self.path = path
        self.channel = channel
        self.drops = 0

    def _seen(self, tag: int) -> bool:
        return f" {MARKER_ID:03X}#{tag:02X}" in self.path.read_text()

    def _mark(self, tag: int, repeat: bool) -> None:
        with can.Bus(interface="socketcan", channel=self.channel, ignore_config=True) as bus:
            def sent_and_seen() -> bool:
                if self.proc.poll() is not None:
                    return True
                if repeat or not sent:
                    bus.send(_marker(tag))
                    sent.append(1)
                return self._seen(tag)
            sent: list[int] = []
            wait_for(sent_and_seen, f"candump to record marker {tag}", progress=lambda: self.path.stat().st_size,
                     poll_s=0.05)
        assert self.proc.poll() is None, f"candump exited with status {self.proc.returncode}"

    def __enter__(self) -> Candump:
        self.file = self.path.open("w")
        # -r forces its buffer past net.core.rmem_max, which needs root (candump refuses otherwise)
        big = ["-r", str(CANDUMP_RCVBUF)] if ROOT_USER else []
        self.proc = subprocess.Popen(["stdbuf", "-oL", "candump", "-L", "-d", *big, self.channel], stdout=self.file)
        self._mark(1, repeat=True)
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self._mark(2, repeat=False)
        finally:
            self.proc.send_signal(signal.SIGINT)
            self.proc.wait(60)
            self.file.close()
        lines = self.path.read_text().splitlines()
        self.drops = sum(int(m.group(1)) for ln in lines if (m := _DROPCOUNT.search(ln)))
        kept = [ln for ln in lines if not ln.startswith("DROPCOUNT") and f" {MARKER_ID:03X}#" not in ln]
        self.path.write_text("".join(ln + "\n" for ln in kept))


def frames(path: Path) -> list[tuple[int, bytes]]:
    """(ID, data) of every frame of a log, the tests' markers left out."""
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path)) if m.arbitration_id != MARKER_ID]


def by_sender(recorded: list[tuple[int, bytes]], senders: dict[int, str]) -> dict[str, list[tuple[int, bytes]]]:
    """The frames of each sender (by the DBC's senders; unknown IDs under ``'?'``), in order."""
    out: dict[str, list[tuple[int, bytes]]] = {}
    for fid, data in recorded:
        out.setdefault(senders.get(fid, "?"), []).append((fid, data))
    return out


def node(module: str, argv: list[str], tmp: Path, name: str) -> NodeProcess:
    """``module.main(argv)`` as its own process with a ready file; returned once ready."""
    ready = tmp / f"{name}.ready"
    proc = NodeProcess(module, [*argv, "--ready-file", str(ready)], ready_file=ready, name=name).start()
    proc.wait_ready(stall_s=STALL_S)
    return proc


def slow_dbc(source: Path, path: Path) -> Path:
    """``source``'s contract with the control frames every 20 ms (status, height, time sync 100 ms):
    real time that the emulated VM keeps up with (at 1 kHz one ECU cycle there took 25 ms, and the
    periods it slept through grew the catch-up work), written to ``path``."""
    text = Path(source).read_text()
    for fid, ms in ((256, 20), (257, 20), (512, 20), (272, 100), (768, 100), (2032, 100), (2033, 100)):
        text, n = re.subn(rf'BA_ "GenMsgCycleTime" BO_ {fid} \d+;', f'BA_ "GenMsgCycleTime" BO_ {fid} {ms};', text)
        assert n == 1, (source, fid)
    path.write_text(text)
    return path
