"""``hil bench loop``: our periodic loop's wake-up lateness against ``cyclictest``.

Both measure the same thing: how late a thread wakes up after an absolute-deadline sleep
(cyclictest: ``clock_nanosleep(TIMER_ABSTIME)``; ours: :class:`runtime.PeriodicLoop` on
:class:`runtime.MonotonicClock`), with no work in the loop, on the same CPU at the same
SCHED_FIFO priority with memory locked, in the same run. The two are interleaved in
``--rounds`` chunks (alternating which goes first) so a change in host load hits both.

Both are reduced the same way: latencies floored to whole microseconds into 1 us bins
(cyclictest's ``-h`` histogram), percentiles read from the cumulative histogram.
Target: our p99 <= 2x cyclictest's p99.
"""

from __future__ import annotations

import gc
import os
import shutil
import subprocess
import threading
from typing import Any

import numpy as np

from hil_suspension.runtime import MonotonicClock, PeriodicLoop, TimingRecorder
from hil_suspension.runtime.errors import RuntimeConfigError
from hil_suspension.runtime.rt import RtConfig, apply_rt, restore_scheduling, saved_scheduling

from hil_suspension.benchmarks.common import BenchArgumentError, Limit, check_limits, verdict, where

TARGET_RATIO = 2.0
#: ranges of :func:`bench_loop`'s arguments (cyclictest's -i is at least a few tens of us)
LIMITS = {
    "period_us": Limit(50, 1_000_000, "us"),
    "loops": Limit(1, 1_000_000, "wake-ups"),
    "rounds": Limit(1, 100, "rounds"),
    "priority": Limit(0, 99, ""),
    "cpu": Limit(0, 4095, ""),
    "spin_us": Limit(0, 1_000_000, "us"),
}
#: longest run of both loops together, s
MAX_SECONDS = 3600.0
QUANTILES = (0.5, 0.99, 0.999)


class BenchUnavailable(RuntimeConfigError):
    """A tool the benchmark compares against is missing."""


def parse_cyclictest_histogram(text: str) -> np.ndarray:
    """Counts per whole microsecond from ``cyclictest -q -h MAX`` output (one thread).

    The histogram lines are ``USEC COUNT`` (zero-padded decimals); ``# Histogram Overflows:``
    counts samples beyond ``MAX``, which are added in a last bin at ``MAX + 1``.
    """
    counts: dict[int, int] = {}
    overflow = 0
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("# Histogram Overflows:"):
            overflow = int(line.split(":")[1].split()[0])
        elif line and not line.startswith("#"):
            parts = line.split()
            if len(parts) >= 2 and parts[0].isdigit() and parts[1].isdigit():
                counts[int(parts[0])] = int(parts[1])
    if not counts:
        raise BenchUnavailable("cyclictest printed no histogram (is it rt-tests' cyclictest?)")
    top = max(counts)
    hist = np.zeros(top + 2, dtype=np.int64)
    for us, c in counts.items():
        hist[us] = c
    hist[top + 1] = overflow
    return hist


def histogram_of(lateness_ns: np.ndarray) -> np.ndarray:
    """Counts per whole microsecond of non-negative latencies (floored, as cyclictest does)."""
    us = np.maximum(lateness_ns, 0) // 1000
    return np.bincount(us.astype(np.int64)) if len(us) else np.zeros(1, dtype=np.int64)


def add_histograms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.zeros(max(len(a), len(b)), dtype=np.int64)
    out[: len(a)] += a
    out[: len(b)] += b
    return out


def histogram_stats(hist: np.ndarray) -> dict[str, Any]:
    """``count``, ``p50_us``/``p99_us``/``p99_9_us`` (smallest bin whose cumulative share
    reaches the quantile) and ``max_us`` of a 1-us histogram."""
    n = int(hist.sum())
    if n == 0:
        return {"count": 0, "p50_us": None, "p99_us": None, "p99_9_us": None, "max_us": None}
    cum = np.cumsum(hist)
    out: dict[str, Any] = {"count": n}
    for q, key in zip(QUANTILES, ("p50_us", "p99_us", "p99_9_us")):
        out[key] = int(np.searchsorted(cum, q * n, side="left"))
    out["max_us"] = int(np.nonzero(hist)[0][-1])
    return out


def run_cyclictest(loops: int, period_us: int, cpu: int, priority: int | None, mlock: bool,
                   max_us: int = 100_000) -> np.ndarray:
    exe = shutil.which("cyclictest")
    if exe is None:
        raise BenchUnavailable("cyclictest not found; install Debian's rt-tests (apt-get install rt-tests)")
    cmd = [exe, "-q", "-t1", "-a", str(cpu), "-i", str(period_us), "-l", str(loops), "-h", str(max_us),
           "-p", str(priority or 0)]
    if mlock:
        cmd.append("-m")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60 + 3 * loops * period_us / 1e6)
    if proc.returncode != 0:
        raise BenchUnavailable(f"cyclictest failed ({proc.returncode}): {(proc.stderr or proc.stdout).strip()[:200]}")
    return parse_cyclictest_histogram(proc.stdout)


def run_ours(loops: int, period_us: int, rt: RtConfig, spin_us: int = 0) -> tuple[np.ndarray, dict[str, Any]]:
    """Our loop with no work, in a fresh thread under ``rt``; its lateness histogram and rt report."""
    rec = TimingRecorder("lateness", loops)
    out: dict[str, Any] = {}

    def body() -> None:
        before = saved_scheduling()
        out["rt"] = apply_rt(rt)
        gc.freeze()  # as the nodes run their loops (runtime.node.BusNode.run)
        try:
            loop = PeriodicLoop(period_us * 1000, MonotonicClock(spin_us * 1000), lateness_recorder=rec)
            for _ in range(loops):
                loop.wait()
            out["missed"] = loop.missed
        finally:
            gc.unfreeze()
            restore_scheduling(before)

    t = threading.Thread(target=body, name="bench-loop")
    t.start()
    t.join()
    if "missed" not in out:
        raise RuntimeError("the loop thread failed")
    return histogram_of(rec.samples()), out


def bench_loop(period_us: int = 1000, loops: int = 5000, rounds: int = 4, priority: int | None = 80,
               cpu: int | None = None, mlock: bool = True, spin_us: int = 0,
               names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """``rounds`` interleaved chunks of ``loops`` wake-ups every ``period_us`` of ours and of
    cyclictest, both on ``cpu`` (default: the highest one available) at SCHED_FIFO ``priority``
    (0 or None: none), memory locked if ``mlock``; the report and its lines. The numbers are
    checked against :data:`LIMITS` first (an error names them as ``names`` says)."""
    given = check_limits(LIMITS, dict(period_us=period_us, loops=loops, rounds=rounds, priority=priority,
                                      cpu=cpu, spin_us=spin_us), names)
    period_us, loops, rounds, priority, cpu, spin_us = (given[k] for k in ("period_us", "loops", "rounds", "priority",
                                                                            "cpu", "spin_us"))
    name = (names or {}).get
    seconds = 2 * rounds * loops * period_us / 1e6
    if seconds > MAX_SECONDS:
        raise BenchArgumentError(f"{name('rounds', 'rounds')} {rounds} x 2 x {name('loops', 'loops')} {loops} x "
                                 f"{name('period_us', 'period_us')} {period_us} us is {seconds:g} s of wake-ups; "
                                 f"at most {MAX_SECONDS:g} s")
    if spin_us >= period_us:
        raise BenchArgumentError(f"{name('spin_us', 'spin_us')} must be below {name('period_us', 'period_us')} "
                                 f"({period_us} us), got {spin_us} us")
    available = sorted(os.sched_getaffinity(0))
    if cpu is not None and cpu not in available:
        raise BenchArgumentError(f"{name('cpu', 'cpu')} {cpu} is not a CPU this process may run on; "
                                 f"choose from {available}")
    cpu = cpu if cpu is not None else max(available)
    prio = priority or None
    rt = RtConfig(prio, frozenset({cpu}), mlock)
    ours_h = np.zeros(1, dtype=np.int64)
    ref_h = np.zeros(1, dtype=np.int64)
    rt_rep: dict[str, Any] = {}
    missed = 0
    for r in range(rounds):
        order = ("ours", "ref") if r % 2 == 0 else ("ref", "ours")
        for which in order:
            if which == "ref":
                ref_h = add_histograms(ref_h, run_cyclictest(loops, period_us, cpu, prio, rt.mlock))
            else:
                h, info = run_ours(loops, period_us, rt, spin_us)
                ours_h = add_histograms(ours_h, h)
                rt_rep, missed = info["rt"], missed + info["missed"]
    ours, ref = histogram_stats(ours_h), histogram_stats(ref_h)
    ratio = ours["p99_us"] / max(ref["p99_us"], 1)
    ok = ratio <= TARGET_RATIO
    report = {"where": where(), "period_us": period_us, "cpu": cpu, "priority": prio,
              "rounds": rounds, "loops_per_round": loops, "rt_granted": rt_rep,
              "ours": {**ours, "missed_periods": missed}, "cyclictest": ref,
              "p99_ratio": ratio, "target_ratio": TARGET_RATIO, "pass": ok}
    granted = rt_rep.get("granted", {})
    lines = [f"hil bench loop ({report['where']}): wake-up lateness, {rounds} x {loops} wake-ups of "
             f"{period_us} us each, CPU {cpu}, requested FIFO {prio}, granted "
             f"{granted.get('policy')} {granted.get('priority')}",
             *(f"  NOT granted: {n}" for n in rt_rep.get("notes", [])),
             f"  {'':12s} {'p50':>7s} {'p99':>7s} {'p99.9':>7s} {'max':>7s}  (us)"]
    for name, st in (("PeriodicLoop", ours), ("cyclictest", ref)):
        lines.append(f"  {name:12s} {st['p50_us']:7d} {st['p99_us']:7d} {st['p99_9_us']:7d} {st['max_us']:7d}")
    lines.append(f"  p99 ratio ours/cyclictest = {ratio:.2f} (target <= {TARGET_RATIO:g}): {verdict(ok)}"
                 f"; our missed periods: {missed}")
    return report, lines
