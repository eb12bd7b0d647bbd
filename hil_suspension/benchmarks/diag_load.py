"""``hil bench diag-load``: the control loop's timing and results while a tester runs diagnostics.

**Real time.** The plant and the ECU run a scenario in real-time mode (what ``hil run --mode
realtime`` runs, through :func:`hil_suspension.bench.runner.execute`): as separate processes on
socketcan ``vcan0`` where it exists (in ``hil vm``), else both in this process over python-can's
``virtual`` bus (the report says which; in-process timings are the threads' of one interpreter).
Rounds alternate A B A B ... (``rounds`` of each, the same duration): A without diagnostic
traffic, B with a tester, udsoncan's client through :class:`~hil_suspension.ecu.diag.client.DiagClient`
on can-isotp's stack, sending a steady load from the plant's start until half a second before its
end: TesterPresent every ``tester_present_s`` and, at ``rate`` requests a second, in turn,
ReadDTCInformation (reportDTCByStatusMask, reportSupportedDTC: multi-frame,
reportNumberOfDTCByStatusMask) and ReadDataByIdentifier (the software version and the estimated
velocities: multi-frame; the mode). Per round: the ECU's wake-up lateness p50/p99 over the cycles
while the plant ran, the same window in A as in B (the report's ``while_plant_ran`` lateness, from
the ECU's per-cycle samples; the tester's traffic falls inside it), and the requests answered. The
whole ECU run's figures (its ``ecu_lateness`` :class:`~runtime.timing.TimingRecorder`, its start
before the plant's and its sensor time-out after the plant's end included) are kept beside them:
those phases are no control loop at work, and their few hundred samples set a whole run's p99 (a
10 s A round, loaded host: p99 139 us over the run, 34 us without its first 300 and last 500 cycles).
Target: pooled p99(B)/p99(A) <= :data:`TARGET_RATIO`, pooled as the mean of the rounds' p99 (each
round weighs the same); the ratio of each pair (A_i, B_i) and the spread are reported, because a
shared host's noise is of that order.

**Lock-step.** The same scenario in lock-step in this process (the cooperative scheduler), once
without and once with the same tester: every vehicle metric, every command frame (``ACT_CMD``
from the run's log, SecOC bytes included: both runs get the same key and start from fresh
freshness values) and the ECU's recorded force commands equal bit for bit
(:class:`~hil_suspension.benchmarks.uds.BitCompare`, what ``hil bench uds-fuzz`` compares with).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import statistics
import tempfile
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np
import udsoncan

from hil_suspension.bench.live import Progress
from hil_suspension.bench.runner import execute
from hil_suspension.bench.scenario import Scenario
from hil_suspension.bench.vm import run_hil_in_vm_json
from hil_suspension.canlog.jitter import read_frames
from hil_suspension.dbc import Contract
from hil_suspension.dbc.secoc import generate_key_file
from hil_suspension.ecu.diag.client import DiagClient, bus_connection
from hil_suspension.ecu.diag.spec import DiagSpec
from hil_suspension.runtime import socketcan_available
from hil_suspension.runtime.bus import LOCAL_INTERFACE
from hil_suspension.runtime.errors import RuntimeConfigError

from hil_suspension.benchmarks.common import Limit, check_limits, percentiles_us, verdict, where
from hil_suspension.benchmarks.uds import BitCompare

__all__ = ["bench_diag_load", "format_diag_load", "round_plan", "timing_summary", "compare_lockstep", "DiagTester",
           "LIMITS", "TARGET_RATIO", "REQUESTS"]

#: p99(B) / p99(A), pooled: the must-show's "within 10 %"
TARGET_RATIO = 1.10
LIMITS = {
    "rounds": Limit(1, 100, "rounds of each kind"),
    "duration": Limit(1.0, 3600.0, "s", whole=False),
    "rate": Limit(0.0, 500.0, "requests/s", whole=False, above=True),
    "tester_present_s": Limit(0.0, 60.0, "s", whole=False, above=True),
    "lockstep_duration": Limit(0.0, 600.0, "s", whole=False),
    "rt_priority": Limit(1, 99, "(SCHED_FIFO)"),
}
#: the tester stops sending this long before the plant's end (the ECU is still up to answer)
END_MARGIN_S = 0.5
#: udsoncan's time-out for one request, s (the ECU's P2 is 50 ms; a TCG guest on a busy host is slow)
REQUEST_TIMEOUT_S = 2.0

#: the steady requests, sent in turn: (name, how the client sends it)
REQUESTS: tuple[tuple[str, Callable[[DiagClient], Any]], ...] = (
    ("0x19 reportDTCByStatusMask", lambda cl: cl.read_dtcs()),
    ("0x22 software_version (multi-frame)", lambda cl: cl.read("software_version")),
    ("0x19 reportSupportedDTC (multi-frame)", lambda cl: cl.supported_dtcs()),
    ("0x22 estimated_velocities (multi-frame)", lambda cl: cl.read("estimated_velocities")),
    ("0x19 reportNumberOfDTCByStatusMask", lambda cl: cl.count_dtcs()),
    ("0x22 mode", lambda cl: cl.read("mode")),
)
TESTER_PRESENT = "0x3E TesterPresent"
#: udsoncan's client logs each time-out and negative answer; the tester counts them instead
_QUIET = logging.getLogger("hil_suspension.benchmarks.diag_load.tester")
_QUIET.addHandler(logging.NullHandler())
_QUIET.propagate = False


class DiagLoadBenchError(RuntimeConfigError):
    """The benchmark cannot run here, or the tester failed."""


class DiagTester:
    """A diagnostic tester in a thread of its own: udsoncan's client (:class:`DiagClient`) on the bus
    ``open_bus()`` opens, a steady load between :meth:`go` and :meth:`halt` (module docstring).

    A context manager: entering opens the bus and starts the thread (it waits for :meth:`go`),
    leaving halts it, joins it and re-raises an error the thread met. :meth:`stats` says what was
    sent and answered.
    """

    def __init__(self, open_bus: Callable[[], can.BusABC], rate: float = 20.0, tester_present_s: float = 2.0,
                 contract: Contract | None = None, timeout: float = REQUEST_TIMEOUT_S) -> None:
        self._open_bus, self.rate, self.tester_present_s = open_bus, rate, tester_present_s
        self.contract, self.timeout = contract, timeout
        self._go, self._halt = threading.Event(), threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self.answered: Counter[str] = Counter()
        self.negative: Counter[str] = Counter()
        self.unanswered: Counter[str] = Counter()
        self.stale: Counter[str] = Counter()
        self.round_trip_ns: list[int] = []
        self.began = self.ended = 0.0

    def __enter__(self) -> DiagTester:
        bus = self._open_bus()
        self._thread = threading.Thread(target=self._run, args=(bus,), name="diag-tester", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.halt()
        self._go.set()
        if self._thread is not None:
            self._thread.join(30.0)
        if self._error is not None and exc[0] is None:
            raise DiagLoadBenchError(f"the tester failed: {type(self._error).__name__}: {self._error}") from self._error

    def go(self) -> None:
        """Start the load (idempotent)."""
        self._go.set()

    def halt(self) -> None:
        """Stop the load after the request under way (idempotent)."""
        self._halt.set()

    def _run(self, bus: can.BusABC) -> None:
        try:
            spec = DiagSpec.load()
            with DiagClient(bus_connection(bus, spec, self.contract or Contract.load()), spec, self.timeout) as cl:
                cl.client.logger = _QUIET  # counted in stats(), not one log line per time-out
                self._go.wait()
                self._load(cl)
        except BaseException as exc:  # re-raised on the caller (__exit__)
            self._error = exc
        finally:
            bus.shutdown()

    def _load(self, cl: DiagClient) -> None:
        now = time.monotonic
        self.began = t_req = t_tp = now()
        period = 1.0 / self.rate
        k = 0
        while not self._halt.is_set():
            t = now()
            if t >= t_tp:
                self._send(cl, TESTER_PRESENT, lambda c: c.client.tester_present())
                t_tp += self.tester_present_s
            elif t >= t_req:
                name, send = REQUESTS[k % len(REQUESTS)]
                k += 1
                self._send(cl, name, send)
                t_req = max(t_req + period, now())  # a late answer pushes the next request, never queues it
            else:
                self._halt.wait(min(t_tp, t_req) - t)
        self.ended = now()

    def _send(self, cl: DiagClient, name: str, send: Callable[[DiagClient], Any]) -> None:
        t0 = time.monotonic_ns()
        try:
            send(cl)
        except udsoncan.exceptions.NegativeResponseException:
            self.negative[name] += 1
        except udsoncan.exceptions.TimeoutException:
            self.unanswered[name] += 1
            return
        except (udsoncan.exceptions.UnexpectedResponseException, udsoncan.exceptions.InvalidResponseException):
            self.stale[name] += 1  # e.g. the late answer to an earlier request that timed out
            return
        else:
            self.answered[name] += 1
        self.round_trip_ns.append(time.monotonic_ns() - t0)

    def stats(self) -> dict[str, Any]:
        """Requests answered (positively), negative, unanswered (udsoncan's time-out) and met by another
        request's answer (``stale``), by request; the round trips of the answered ones."""
        sent = sum(sum(c.values()) for c in (self.answered, self.negative, self.unanswered, self.stale))
        span = max(self.ended - self.began, 0.0)
        rt = np.asarray(self.round_trip_ns, dtype=float)
        return {"sent": sent, "answered": sum(self.answered.values()), "negative": sum(self.negative.values()),
                "unanswered": sum(self.unanswered.values()), "stale": sum(self.stale.values()),
                "by_request": dict(sorted(self.answered.items())),
                "unanswered_by_request": dict(self.unanswered), "traffic_s": span,
                "requests_per_s": sent / span if span else 0.0,
                "round_trip": percentiles_us(rt / 1e3) if rt.size else None}


def round_plan(rounds: int) -> list[str]:
    """The order of the real-time rounds: ``A B A B ...``, ``rounds`` of each (A: no traffic)."""
    return ["A", "B"] * rounds


def timing_summary(rounds: Sequence[dict[str, Any]], target: float = TARGET_RATIO) -> dict[str, Any]:
    """The ratio p99(B)/p99(A) from the rounds' recorded lateness (``round["lateness"]["p99_us"]``):
    pooled (mean of the B rounds' p99 over the mean of the A rounds'), per pair (each A with the B
    after it), their spread, and whether the pooled ratio is within ``target``."""
    p99 = {kind: [r["lateness"]["p99_us"] for r in rounds if r["kind"] == kind] for kind in "AB"}
    p50 = {kind: [r["lateness"]["p50_us"] for r in rounds if r["kind"] == kind] for kind in "AB"}
    if not p99["A"] or not p99["B"]:
        raise DiagLoadBenchError("the rounds need at least one A (no traffic) and one B (traffic) round")
    pairs = [b["lateness"]["p99_us"] / a["lateness"]["p99_us"]
             for a, b in zip(rounds[0::2], rounds[1::2]) if a["kind"] == "A" and b["kind"] == "B"]
    pooled = statistics.fmean(p99["B"]) / statistics.fmean(p99["A"])
    # periods the loop skipped are no lateness samples: said beside the ratio (not part of the verdict)
    missed = {kind: sum(r["lateness"].get("missed") or 0 for r in rounds if r["kind"] == kind) for kind in "AB"}
    return {"p99_us": p99, "p50_us": p50, "pooled_p99_ratio": pooled, "missed_periods": missed,
            "pooled_p50_ratio": statistics.fmean(p50["B"]) / statistics.fmean(p50["A"]),
            "pair_p99_ratios": pairs, "pair_ratio_min": min(pairs, default=None),
            "pair_ratio_median": statistics.median(pairs) if pairs else None,
            "pair_ratio_max": max(pairs, default=None),
            "a_p99_spread": max(p99["A"]) / min(p99["A"]), "b_p99_spread": max(p99["B"]) / min(p99["B"]),
            "target_ratio": target, "pass": pooled <= target}


def compare_lockstep(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """Two lock-step runs (:func:`_collect`: ``metrics``, ``commands`` frame payloads, ``forces``)
    bit for bit: the metrics that differ, and the command frames and force records compared."""
    metrics = BitCompare()
    differing = [name for name in sorted(set(a["metrics"]) | set(b["metrics"]))
                 if not metrics.compare(a["metrics"].get(name), b["metrics"].get(name))]
    frames = BitCompare()
    for got, want in zip(a["commands"], b["commands"]):
        frames.compare(got, want)
    forces = BitCompare()
    for got, want in zip(a["forces"], b["forces"]):
        forces.compare(got, want)
    counts = {k: (len(a[k]), len(b[k])) for k in ("commands", "forces")}
    equal = not differing and not frames.mismatches and not forces.mismatches and all(
        x == y for x, y in counts.values())
    return {"metrics_compared": metrics.compared, "metrics_differing": differing,
            "command_frames": counts["commands"], "command_frames_differing": frames.mismatches,
            "first_differing_command_frame": frames.first,
            "force_records": counts["forces"], "force_records_differing": forces.mismatches,
            "first_differing_force_record": forces.first, "bit_for_bit": equal}


def _collect(report: Any, out: Path, contract: Contract) -> dict[str, Any]:
    """What a lock-step run is compared by: its metrics, its ``ACT_CMD`` payloads, the ECU's forces."""
    frames = read_frames(out / "run.log")
    act = contract.frame_id("ACT_CMD")
    commands = [frames.data[i] for i in np.flatnonzero(frames.ids == act)]
    with np.load(out / "ecu.npz") as npz:
        forces = [row.tobytes() for row in npz["force"]]
    return {"metrics": dict(report.metrics), "commands": commands, "forces": forces}


class _Bus:
    """Where a round runs: socketcan ``vcan0`` or ``hil-local`` (node processes; the tester one more
    member of the bus), or a ``virtual`` channel of this process (the lock-step pair)."""

    def __init__(self, channel: str, interface: str) -> None:
        self.channel, self.interface = channel, interface
        self.in_process = interface == "virtual"

    def keys(self) -> dict[str, Any]:
        return {"interface": self.interface, "channel": self.channel}

    def open(self) -> can.BusABC:
        return can.Bus(interface=self.interface, channel=self.channel)


def run_once(scenario: Scenario, bus: _Bus, out: Path, traffic: dict[str, float] | None,
             contract: Contract) -> tuple[Any, dict[str, Any] | None]:
    """One run of ``scenario`` in ``out`` on ``bus``; with ``traffic`` (``rate``,
    ``tester_present_s``) a tester sends its load from the plant's start until
    :data:`END_MARGIN_S` before its end. The report and the tester's stats (None without)."""
    run = scenario.with_keys(**bus.keys()).with_values(out=str(out))
    if traffic is None:
        return execute(run), None
    end = float(run.plant.duration) - END_MARGIN_S
    with DiagTester(bus.open, contract=contract, **traffic) as tester:
        def watch(p: Progress) -> None:
            if p.plant is not None:
                tester.go()
            if p.sim_s >= end:
                tester.halt()
        report = execute(run, watch=watch)
    return report, tester.stats()


def _lateness(report: Any) -> dict[str, Any]:
    """The ECU's wake-up lateness while the plant ran (the control loop at work, the window the tester's
    traffic falls in: :func:`~hil_suspension.bench.report.lateness_while`), else over its whole run
    (``window`` says which; ``whole_run`` is always the whole run's), its cycles and its loop's missed
    periods and overruns."""
    s = report.timing.get("ecu_lateness") or {}
    if not s.get("count"):
        raise DiagLoadBenchError("the ECU recorded no wake-up lateness (is it in real-time mode?)")
    ecu = report.to_dict()["ecu"]
    loop = ecu.get("loop") or {}
    whole = {k: s[k] for k in ("count", "dropped", "p50_us", "p99_us", "p99_9_us", "max_us")}
    during = (ecu.get("while_plant_ran") or {}).get("lateness")
    return {**(during or whole), "window": "while the plant ran" if during else "the whole run", "whole_run": whole,
            "cycles": ecu.get("cycles"), "missed": loop.get("missed"), "overruns": loop.get("overruns")}


def _granted(report: Any) -> dict[str, Any]:
    """What the kernel granted each node's loop (policy and priority; :mod:`runtime.rt`)."""
    rt = report.to_dict().get("rt") or {}
    out = {}
    for name in ("plant", "ecu"):
        granted = (rt.get(name) or {}).get("granted") or {}
        out[name] = f"{granted.get('policy', '?')} {granted.get('priority', '?')}"
    return out


def _in_vm(argv: list[str]) -> tuple[dict[str, Any], list[str]]:
    result = (Path("out") / "bench" / "diag-load.json").resolve()
    status, report = run_hil_in_vm_json(["bench", "diag-load", *argv, "--json-out", str(result)], result,
                                        channels=["vcan0"])
    if report is None:
        raise DiagLoadBenchError(f"the benchmark failed inside the VM (status {status})")
    report.pop("lines", None)  # the run inside the VM printed them already
    return report, [f"(measured inside the VM, printed above; the report is in {result})"]


def bench_diag_load(rounds: int = 3, duration: float = 10.0, rate: float = 20.0, tester_present_s: float = 2.0,
                    lockstep_duration: float = 2.0, rt_priority: int | None = None,
                    scenario: Scenario | None = None, channel: str = "vcan0",
                    vm: bool = False, out: str | Path | None = None, json_out: str | Path | None = None,
                    names: dict[str, str] | None = None,
                    run: Callable[..., tuple[Any, dict[str, Any] | None]] = run_once) -> tuple[dict[str, Any], list[str]]:
    """Real-time rounds A B A B ... (``rounds`` of each, ``duration`` s; B with the tester's load
    at ``rate`` requests/s and TesterPresent every ``tester_present_s``), then a lock-step pair of
    ``lockstep_duration`` s (0: none) compared bit for bit; the report and its lines.

    ``rt_priority``: the SCHED_FIFO priority both nodes ask for in every real-time round (``None``:
    none); the kernel's grant is in each round's ``rt``.
    ``vm``: all of it inside ``hil vm``. ``out``: the runs' folders (default a temporary one).
    ``run``: how one run is run (:func:`run_once`; a test gives its own)."""
    given = check_limits(LIMITS, dict(rounds=rounds, duration=duration, rate=rate, tester_present_s=tester_present_s,
                                      lockstep_duration=lockstep_duration, rt_priority=rt_priority), names)
    rounds, duration, rate, tester_present_s, lockstep_duration, rt_priority = (
        given[k] for k in ("rounds", "duration", "rate", "tester_present_s", "lockstep_duration", "rt_priority"))
    if vm:
        return _in_vm(["--rounds", str(rounds), "--duration", repr(duration), "--rate", repr(rate),
                       "--tester-present-s", repr(tester_present_s), "--lockstep-duration", repr(lockstep_duration)]
                      + ([] if rt_priority is None else ["--rt-priority", str(rt_priority)]))
    base = scenario or Scenario()
    contract = Contract.load(base.plant.dbc)
    ok, why = socketcan_available(channel)
    # without vcan, real time runs as separate processes over hil-local, as hil run does
    bus = _Bus(channel, "socketcan") if ok else _Bus(f"hil-diag-load-{uuid.uuid4().hex[:8]}", LOCAL_INTERFACE)
    traffic = {"rate": rate, "tester_present_s": tester_present_s}
    with tempfile.TemporaryDirectory(prefix="hil-diag-load-") as tmp:
        folder = Path(out) if out is not None else Path(tmp)
        results = []
        realtime = base.with_keys(mode="realtime", duration=duration)
        if rt_priority is not None:
            realtime = realtime.with_keys(rt_priority=rt_priority)
        for i, kind in enumerate(round_plan(rounds)):
            load = os.getloadavg()
            report, tester = run(realtime, bus,
                                 folder / f"rt-{i:02d}-{kind}", traffic if kind == "B" else None, contract)
            results.append({"kind": kind, "lateness": _lateness(report), "tester": tester,
                            "load_average": list(load), "rt": _granted(report)})
        lock = _lockstep(base, lockstep_duration, folder, traffic, contract, run) if lockstep_duration else None
    timing = timing_summary(results)
    answered = [r["tester"]["answered"] for r in results if r["kind"] == "B"]
    report = {"where": where(), "bus": f"processes on {bus.interface} {bus.channel}",
              "fallback_reason": None if ok else why, "rt_priority": rt_priority,
              "rounds_of_each": rounds, "duration_s": duration, "rate_per_s": rate,
              "tester_present_s": tester_present_s, "rounds": results, "timing": timing, "lockstep": lock,
              "requests_answered": sum(answered),
              "pass": timing["pass"] and min(answered) > 0 and (lock is None or lock["bit_for_bit"])}
    lines = format_diag_load(report)
    if json_out:
        Path(json_out).write_text(json.dumps({**report, "lines": lines}, indent=2))
    return report, lines


def _lockstep(base: Scenario, duration: float, folder: Path, traffic: dict[str, float], contract: Contract,
              run: Callable[..., tuple[Any, dict[str, Any] | None]]) -> dict[str, Any]:
    """The lock-step pair (module docstring): without, then with the tester; compared."""
    key: Path | None = None
    if contract.secured and base.plant.secoc_key is None:
        key = generate_key_file(folder / "lockstep.key")
    runs, tester = [], None
    for kind in ("A", "B"):
        out = folder / f"lockstep-{kind}"
        out.mkdir(parents=True, exist_ok=True)
        keys: dict[str, Any] = {"mode": "lockstep", "duration": duration}
        if key is not None:  # the same key in each run's folder, each with fresh freshness values
            keys["key"] = str(shutil.copy(key, out / "secoc.key"))
        bus = _Bus(f"hil-diag-load-{uuid.uuid4().hex[:8]}", "virtual")
        report, stats = run(base.with_keys(**keys), bus, out, traffic if kind == "B" else None, contract)
        tester = stats if kind == "B" else tester
        runs.append(_collect(report, out, contract))
    return {"duration_s": duration, "tester": tester, **compare_lockstep(runs[0], runs[1])}


def format_diag_load(r: dict[str, Any]) -> list[str]:
    t = r["timing"]
    lines = [f"hil bench diag-load ({r['where']}, {r['bus']}): ECU wake-up lateness, {r['rounds_of_each']} rounds "
             f"of each, A B A B ..., {r['duration_s']:g} s each, over {r['rounds'][0]['lateness'].get('window', 'the whole run')}; B with a tester at {r['rate_per_s']:g} req/s "
             f"+ TesterPresent every {r['tester_present_s']:g} s; nodes' scheduling: "
             + ", ".join(sorted({f"{k} {v}" for x in r["rounds"] for k, v in (x.get("rt") or {}).items()})),
             f"  {'round':6s} {'p50':>8s} {'p99':>8s} {'max':>8s} (us) {'cycles':>7s} {'missed':>7s}  answered/sent"
             f"  load average"]
    for i, x in enumerate(r["rounds"]):
        lat, tester = x["lateness"], x["tester"]
        answered = (f"{tester['answered']}/{tester['sent']}" + (f" ({tester['unanswered']} lost)" if tester["unanswered"]
                                                              else "") if tester else "-")
        lines.append(f"  {i:2d} {x['kind']:3s} {lat['p50_us']:8.0f} {lat['p99_us']:8.0f} {lat['max_us']:8.0f}     "
                     f"{lat.get('cycles') or 0:7d} {lat.get('missed') or 0:7d}  {answered:>13s}  "
                     f"{' '.join(f'{v:.2f}' for v in x['load_average'])}")
    pairs = ", ".join(f"{v:.2f}" for v in t["pair_p99_ratios"])
    lines += [f"  p99(B)/p99(A) per pair: {pairs} (min {t['pair_ratio_min']:.2f}, median {t['pair_ratio_median']:.2f},"
              f" max {t['pair_ratio_max']:.2f}); p99 spread within A {t['a_p99_spread']:.2f}x, within B "
              f"{t['b_p99_spread']:.2f}x",
              f"  pooled p99(B)/p99(A) {t['pooled_p99_ratio']:.3f} (p50 {t['pooled_p50_ratio']:.3f}), target <= "
              f"{t['target_ratio']:g}: {verdict(t['pass'])}; requests answered in B: {r['requests_answered']}",
              f"  periods the ECU's loop missed (no lateness sample): A {t['missed_periods']['A']}, "
              f"B {t['missed_periods']['B']}"]
    lock = r["lockstep"]
    if lock is not None:
        tester = lock["tester"] or {}
        lines.append(f"  lock-step {lock['duration_s']:g} s without / with the tester ({tester.get('answered', 0)} "
                     f"answered of {tester.get('sent', 0)}): {lock['metrics_compared']} metrics "
                     f"({len(lock['metrics_differing'])} differ), {lock['command_frames'][0]}/{lock['command_frames'][1]}"
                     f" command frames ({lock['command_frames_differing']} differ), {lock['force_records'][0]} force "
                     f"records ({lock['force_records_differing']} differ): "
                     f"{'bit for bit' if lock['bit_for_bit'] else 'DIFFERENT'}")
    lines.append(f"  overall: {verdict(r['pass'])}")
    return lines
