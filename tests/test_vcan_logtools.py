"""``hil log`` and ``hil replay`` on real SocketCAN, against can-utils as independent peers.

Marked ``vcan``: run with ``pytest -m vcan`` where ``vcan0`` is up (natively, or inside
``hil vm``). ``candump -L`` records beside ours as the reference, ``cangen`` makes traffic.
"""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from dbc import Axle, Codec, CommandFrame, SensorFrame
from runtime import socketcan_available

pytestmark = [pytest.mark.vcan, pytest.mark.timeout(600)]

ROOT = Path(__file__).resolve().parents[1]
CHANNEL = "vcan0"
# ``hil log`` / ``hil replay`` as their own programs: the same parser and main, without importing
# every other subcommand (the full ``hil`` takes minutes to start in a busy emulated VM)
LOG = [sys.executable, "-m", "tools.log", "log"]
REPLAY = [sys.executable, "-m", "tools.replay", "replay"]


@pytest.fixture(scope="module", autouse=True)
def _vcan_up():
    ok, why = socketcan_available(CHANNEL)
    if not ok:
        pytest.skip(f"no {CHANNEL}: {why}")
    for tool in ("candump", "cangen"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} not found; install can-utils (apt-get install -y can-utils)")


def _frames(path: Path) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def _wait_for(cond, what: str, timeout: float = 300.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.1)


class Candump:
    """``candump -L vcan0`` into a file, from before the traffic until after it."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> Candump:
        self.file = self.path.open("w")
        self.proc = subprocess.Popen(["candump", "-L", CHANNEL], stdout=self.file)
        time.sleep(0.5)  # let candump bind (a peer process, not the unit under test)
        return self

    def __exit__(self, *exc: object) -> None:
        time.sleep(0.5)
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(10)
        self.file.close()


def _logger(out: Path) -> subprocess.Popen:
    """``hil log OUT`` on vcan0, returned once its socket is bound (the file exists only after)."""
    proc = subprocess.Popen([*LOG, str(out), "-i", "socketcan", "-c", CHANNEL], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(lambda: out.exists() or proc.poll() is not None, "hil log to start")
    assert proc.poll() is None, proc.communicate()
    return proc


def test_hil_log_killed_mid_traffic_leaves_a_prefix_of_what_candump_saw(tmp_path):
    out = tmp_path / "killed.log"
    logger = _logger(out)
    with Candump(tmp_path / "candump.log"):
        # 2000 frames, 8-byte incrementing payload, one every 5 ms (a busy emulated VM keeps up)
        gen = subprocess.Popen(["cangen", CHANNEL, "-I", "123", "-L", "8", "-D", "i", "-g", "5", "-n", "2000"])
        _wait_for(lambda: out.stat().st_size > 20_000, "the log to fill")  # several hundred lines
        logger.send_signal(signal.SIGKILL)
        logger.wait(10)
        assert gen.wait(60) == 0
    theirs = _frames(tmp_path / "candump.log")
    assert len(theirs) == 2000
    text = out.read_text()
    complete = text[: text.rfind("\n") + 1]
    (tmp_path / "complete.log").write_text(complete)
    ours = _frames(tmp_path / "complete.log")  # every complete line parses
    assert len(ours) == complete.count("\n")
    assert 0 < len(ours) < len(theirs)  # killed while frames were flowing
    assert ours == theirs[: len(ours)]  # bound before the first frame: an exact prefix


def test_hil_log_reports_the_frames_the_kernel_dropped(tmp_path):
    out = tmp_path / "dropped.log"
    logger = _logger(out)
    with Candump(tmp_path / "candump.log"):
        logger.send_signal(signal.SIGSTOP)  # the recorder reads nothing: its socket queue overflows
        try:
            gen = subprocess.run(["cangen", CHANNEL, "-I", "321", "-L", "8", "-D", "i", "-g", "2", "-n", "2000"])
            assert gen.returncode == 0
        finally:
            logger.send_signal(signal.SIGCONT)
    logger.send_signal(signal.SIGTERM)
    stdout, stderr = logger.communicate(timeout=60)
    assert logger.returncode == 0, stderr
    sent = len(_frames(tmp_path / "candump.log"))
    recorded = len(_frames(out))
    m = re.search(r"dropped (\d+) in the socket queue \(SO_MEMINFO\), (\d+) by vcan0 \(rx_dropped\)", stdout)
    assert m, stdout
    assert int(m.group(1)) > 0
    assert recorded + int(m.group(1)) == sent, stdout  # every frame recorded or counted as dropped
    assert stdout.startswith(f"hil log: {recorded} frames in ")


def test_hil_replay_onto_vcan0_is_received_by_candump_frame_for_frame(tmp_path):
    codec = Codec()
    log = tmp_path / "replay.log"
    with can.Logger(str(log)) as w:
        for k in range(100):
            for i, m in enumerate((codec.encode(SensorFrame(Axle.FRONT, k & 15, 0.01 * k, -0.02 * k)),
                                   codec.encode(CommandFrame(k & 15, k & 15, 10.0 * k, -5.0 * k)))):
                m.timestamp = 500.0 + 0.004 * k + 0.001 * i
                m.channel = "can3"  # recorded elsewhere: replay sends to the bus it is given
                w.on_message_received(m)
    with Candump(tmp_path / "candump.log"):
        proc = subprocess.run([*REPLAY, str(log), "-i", "socketcan", "-c", CHANNEL], cwd=ROOT,
                              capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("hil replay: 200 of 200 frames")
    assert _frames(tmp_path / "candump.log") == _frames(log)
    stamps = [m.timestamp for m in can.LogReader(str(tmp_path / "candump.log"))]
    assert stamps[-1] - stamps[0] >= 0.9 * 0.397  # paced as logged (0.397 s), not sent at once
