"""``hil bench busload``: our bus-load figure against can-utils' ``canbusload -e`` on the same traffic.

Needs real SocketCAN (vcan). On ``vcan0``: ``canbusload -e vcan0@BITRATE`` and ``candump -L``
start, two ``cangen`` generators send known traffic (random 11-bit IDs, lengths and data every
``--gap-ms``; random 29-bit frames every ``2 * --gap-ms``), then both tools are stopped.

canbusload prints, about once a second, the frames and bits (exact stuffing, IFS included)
it saw in that interval. Since it sees the same frames in the same order as candump, the
frame counts split the candump log into the same intervals. For every interval fully inside
the traffic (the first and last active ones are partial and left out) it compares

- canbusload: ``bits / bitrate`` for that interval (its own one-second convention;
  the integer percent it prints is the floor of that), and
- ours: :func:`runtime.canbits.exact_bits` summed over the same frames of the candump log,
  divided by ``bitrate`` times the interval's length measured on candump's timestamps
  (first frame of this interval to first frame of the next),

and reports both means, the difference (PASS within 1 percentage point) and whether the bit
counts are identical frame set by frame set. Without vcan it says so; ``--vm`` re-runs it
inside ``hil vm`` and reads the report back.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import one_line
from hil_suspension.runtime import socketcan_available
from hil_suspension.runtime.canbits import exact_bits, worst_case_bits
from hil_suspension.runtime.process import Stall

from hil_suspension.bench.vm import run_hil_in_vm_json
from hil_suspension.benchmarks.common import Limit, check_limits, verdict

#: agreement target, percentage points
TOLERANCE_PP = 1.0
#: ranges of :func:`bench_busload`'s arguments (canbusload needs whole seconds of traffic: 100 frames at least)
LIMITS = {
    "bitrate": Limit(10_000, 1_000_000, "bit/s"),
    "frames": Limit(100, 1_000_000, "frames"),
    "gap_ms": Limit(0.01, 1000.0, "ms", whole=False),
}

_LINE = re.compile(r"^\s*(?P<dev>\S+)@(?P<rate>\S+)\s+(?P<frames>\d+)\s+(?P<bits>\d+)\s+(?P<payload>\d+)"
                   r"(?:\s+\d+)?\s+(?P<pct>\d+)%")


class BusloadBenchError(HilError, OSError):
    """vcan or can-utils is not available, or a tool failed."""


def parse_canbusload(text: str, channel: str) -> list[dict[str, int]]:
    """The per-interval lines of ``canbusload`` output for ``channel`` (frames, bits, payload, percent)."""
    rows = []
    for line in text.splitlines():
        m = _LINE.match(line)
        if m and m["dev"] == channel:
            rows.append({"frames": int(m["frames"]), "bits": int(m["bits"]), "payload": int(m["payload"]),
                         "percent": int(m["pct"])})
    return rows


def compare(rows: list[dict[str, int]], t: np.ndarray, bits: np.ndarray, bitrate: int) -> dict[str, Any]:
    """Interval-by-interval comparison of canbusload's rows with our bits from the candump log (pure)."""
    active = [k for k, r in enumerate(rows) if r["frames"]]
    if len(active) < 3:
        raise BusloadBenchError(f"canbusload saw traffic in {len(active)} intervals; need at least 3")
    counts = np.array([r["frames"] for r in rows])
    total = int(counts.sum())
    if total != t.size:
        raise BusloadBenchError(f"canbusload counted {total} frames, candump logged {t.size}: one of them dropped "
                                f"frames, so the intervals cannot be matched; try a larger --gap-ms")
    edges = np.concatenate([[0], np.cumsum(counts)])  # interval k holds frames edges[k]:edges[k+1]
    steady = active[1:-1]
    per = []
    for k in steady:
        a, b = int(edges[k]), int(edges[k + 1])
        nxt = min(b, t.size - 1)
        window = float(t[nxt] - t[a])
        ours_bits = int(bits[a:b].sum())
        per.append({"interval": k, "frames": b - a, "canbusload_bits": rows[k]["bits"], "our_bits": ours_bits,
                    "canbusload_printed_pct": rows[k]["percent"],
                    "canbusload_pct": 100.0 * rows[k]["bits"] / bitrate,
                    "window_s": window, "our_pct": 100.0 * ours_bits / (bitrate * window) if window > 0 else None})
    edge_bits = 2 * int(bits.max())  # a frame on the other side of each of an interval's two edges
    cb = float(np.mean([p["canbusload_pct"] for p in per]))
    ours = float(np.mean([p["our_pct"] for p in per if p["our_pct"] is not None]))
    diffs = [abs(p["our_pct"] - p["canbusload_pct"]) for p in per if p["our_pct"] is not None]
    return {"intervals": per, "canbusload_pct": cb, "our_pct": ours, "difference_pp": ours - cb,
            "max_interval_difference_pp": float(max(diffs)), "tolerance_pp": TOLERANCE_PP,
            "pass": abs(ours - cb) <= TOLERANCE_PP,
            "bits_identical": all(p["canbusload_bits"] == p["our_bits"] for p in per),
            # two cangen senders on two CPUs can reach canbusload's and candump's sockets in different
            # orders, so a frame can sit on the other side of an interval edge: at most one per edge
            "bits_within_edge_frames": all(abs(p["canbusload_bits"] - p["our_bits"]) <= edge_bits for p in per),
            "total_bits_canbusload": int(sum(r["bits"] for r in rows)), "total_bits_ours": int(bits.sum())}


def _lines(rep: dict[str, Any]) -> list[str]:
    c = rep["comparison"]
    lines = [f"hil bench busload: bus load on {rep['channel']} @ {rep['bitrate']} bit/s: {rep['frames']} frames "
             f"({rep['traffic']}), measured {rep['where']}"]
    for p in c["intervals"]:
        lines.append(f"  interval {p['interval']:2d}: {p['frames']:5d} frames  canbusload -e {p['canbusload_pct']:6.2f} % "
                     f"(prints {p['canbusload_printed_pct']:3d} %)  ours {p['our_pct']:6.2f} % over "
                     f"{p['window_s']:.3f} s  bits {p['canbusload_bits']} vs {p['our_bits']}")
    lines.append(f"  mean of {len(c['intervals'])} full intervals: canbusload -e {c['canbusload_pct']:.2f} %, "
                 f"ours {c['our_pct']:.2f} %, difference {c['difference_pp']:+.2f} pp "
                 f"(within {TOLERANCE_PP:g} pp: {verdict(c['pass'])}); "
                 f"largest interval difference {c['max_interval_difference_pp']:.2f} pp")
    lines.append(f"  exact-stuffing bit counts identical in every interval: {'yes' if c['bits_identical'] else 'NO'}, "
                 f"within a frame at each interval edge: {'yes' if c['bits_within_edge_frames'] else 'NO'} "
                 f"(all intervals: canbusload {c['total_bits_canbusload']}, ours {c['total_bits_ours']})")
    lines.append(f"  ours over the whole log ({rep['frames']} frames, first to last): exact stuffing "
                 f"{rep['our_exact_pct_whole_log']:.2f} %, worst-case stuffing {rep['our_worst_case_pct']:.2f} %")
    return lines


def _in_vm(channel: str, bitrate: int, frames: int, gap_ms: float, out: Path) -> tuple[dict[str, Any], list[str]]:
    """This benchmark as ``hil bench busload`` inside ``hil vm``; its report read back."""
    argv = ["bench", "busload", "--channel", channel, "--bitrate", str(bitrate), "--frames", str(frames),
            "--gap-ms", str(gap_ms), "--out", str(out)]
    failure = out / "error.txt"
    failure.unlink(missing_ok=True)
    status, rep = run_hil_in_vm_json(argv, out / "report.json", out, channels=[channel])
    if rep is None:
        why = failure.read_text().strip() if failure.is_file() else f"no {out / 'report.json'}"
        raise BusloadBenchError(f"the benchmark inside 'hil vm' failed (exit status {status}): {why}")
    return rep, _lines(rep)


def raw_receivers(channel: str, proc_net: Path = Path("/proc/net/can")) -> int:
    """CAN_RAW sockets bound to ``channel``: its rows in the kernel's receive lists
    (``/proc/net/can/rcvlist_*``; ident ``raw``). 0 before can-raw is loaded."""
    n = 0
    for path in proc_net.glob("rcvlist_*"):
        try:
            lines = path.read_text().splitlines()
        except OSError:
            continue
        n += sum(1 for ln in lines if ln.split()[:1] == [channel] and ln.split()[-1:] == ["raw"])
    return n


def _wait_bound(channel: str, receivers: int, procs: list[subprocess.Popen], stall_s: float = 120.0) -> None:
    """Until ``receivers`` raw sockets are bound to ``channel``, while the processes that bind them live."""
    stall = Stall(stall_s)
    while raw_receivers(channel) < receivers:
        for p in procs:
            if p.poll() is not None:
                raise BusloadBenchError(f"{p.args[0]} exited with status {p.returncode} before it listened")
        if stall.check(moved=False):
            raise BusloadBenchError(f"candump and canbusload not bound to {channel} after {stall_s:g} s")
        time.sleep(0.02)


def bench_busload(channel: str = "vcan0", bitrate: int = 500_000, frames: int = 4000, gap_ms: float = 1.0,
                  out: str | Path = Path("out/bench/busload"), vm: bool = False,
                  names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """``frames`` 11-bit frames every ``gap_ms`` (and half as many 29-bit ones every ``2 * gap_ms``)
    on vcan ``channel``, measured by canbusload at ``bitrate`` and by us from candump's log;
    logs and ``report.json`` in ``out``. ``vm``: run it inside ``hil vm`` and read the report back.
    Returns the report and its lines. The numbers are checked against :data:`LIMITS` first
    (an error names them as ``names`` says)."""
    given = check_limits(LIMITS, dict(bitrate=bitrate, frames=frames, gap_ms=gap_ms), names)
    bitrate, frames, gap_ms = given["bitrate"], given["frames"], given["gap_ms"]
    out = Path(out)
    if vm:
        return _in_vm(channel, bitrate, frames, gap_ms, out)
    try:
        return _measure(channel, bitrate, frames, gap_ms, out)
    except (HilError, OSError, ValueError) as exc:  # leave the reason where a --vm caller finds it
        out.mkdir(parents=True, exist_ok=True)
        (out / "error.txt").write_text(one_line(exc) + "\n")
        raise


def _measure(channel: str, bitrate: int, frames: int, gap_ms: float, out: Path) -> tuple[dict[str, Any], list[str]]:
    ok, why = socketcan_available(channel)
    if not ok:
        raise BusloadBenchError(f"this benchmark needs vcan: {why.split('; ')[0]}; run 'hil bench busload --vm'")
    missing = [tool for tool in ("canbusload", "candump", "cangen") if shutil.which(tool) is None]
    if missing:
        raise BusloadBenchError(f"{', '.join(missing)} not found; install can-utils: apt-get install -y can-utils")
    out.mkdir(parents=True, exist_ok=True)
    log, text = out / "candump.log", out / "canbusload.txt"
    # candump writes to a local tmpfs while recording: on a slow shared file system (the VM's 9p
    # share) its writes block, its socket queue overflows and it drops frames
    scratch = Path(tempfile.mkdtemp(prefix="hil-busload-", dir="/run" if os.access("/run", os.W_OK) else None))
    raw_log = scratch / "candump.log"
    ch, gap = channel, gap_ms
    procs: list[subprocess.Popen] = []
    with open(raw_log, "w") as flog, open(text, "w") as ftext:
        try:
            before = raw_receivers(ch)
            procs.append(subprocess.Popen(["canbusload", "-e", f"{ch}@{bitrate}"], stdout=ftext))
            procs.append(subprocess.Popen(["candump", "-L", "-r", str(1 << 22), ch], stdout=flog))
            _wait_bound(ch, before + 2, procs)  # both sockets bound before the first frame
            gens = [subprocess.Popen(["cangen", ch, "-g", f"{gap:g}", "-I", "r", "-L", "r", "-D", "r",
                                      "-n", str(frames)]),
                    subprocess.Popen(["cangen", ch, "-e", "-g", f"{2 * gap:g}", "-I", "r", "-L", "r", "-D", "r",
                                      "-n", str(frames // 2)])]
            for g in gens:
                if g.wait(timeout=60 + frames * gap * 4e-3) != 0:
                    raise BusloadBenchError(f"cangen exited with status {g.returncode}")
            time.sleep(2.5)  # canbusload prints the last partial interval
        finally:
            for p in procs:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    shutil.copyfile(raw_log, log)
    shutil.rmtree(scratch, ignore_errors=True)
    rows = parse_canbusload(text.read_text(), ch)
    with can.LogReader(str(log)) as reader:
        msgs = [m for m in reader if not m.is_error_frame]
    t = np.array([m.timestamp for m in msgs])
    bits = np.array([exact_bits(m.arbitration_id, bytes(m.data)[: m.dlc], m.is_extended_id, m.is_remote_frame,
                                dlc=m.dlc) for m in msgs], dtype=np.int64)
    worst = np.array([worst_case_bits(0 if m.is_remote_frame else m.dlc, m.is_extended_id) for m in msgs])
    cmp = compare(rows, t, bits, bitrate)
    span = float(t[-1] - t[0]) if t.size > 1 else 0.0
    rep = {"channel": ch, "bitrate": bitrate, "frames": int(t.size), "where": _where(),
           "traffic": f"cangen -g {gap:g} -I r -L r -D r -n {frames} and cangen -e -g {2 * gap:g} "
                      f"-n {frames // 2}",
           "comparison": cmp,
           "our_worst_case_pct": 100.0 * float(worst.sum()) / (bitrate * span) if span > 0 else 0.0,
           "our_exact_pct_whole_log": 100.0 * float(bits.sum()) / (bitrate * span) if span > 0 else 0.0,
           "files": {"candump": str(log), "canbusload": str(text)}}
    (out / "report.json").write_text(json.dumps(rep, indent=2) + "\n")
    return rep, _lines(rep)


def _where() -> str:
    try:
        vendor = Path("/sys/class/dmi/id/sys_vendor").read_text().strip()
    except OSError:
        vendor = ""
    return f"in a VM ({vendor})" if vendor in ("QEMU", "KVM") else f"on this machine ({vendor or 'unknown'})"
