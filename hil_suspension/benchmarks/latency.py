"""``hil bench latency``: the ECU pipeline's sensor-to-actuator latency against a bare echo.

One driver (this process) plays the plant's side: it sends a ``SENS_FRONT``/``SENS_REAR``
pair, and times from the return of the ``SENS_REAR`` send to the receipt of the answer
(``ACT_CMD``'s ID), one request at a time on a fixed grid (``--period-us``; a late answer
pushes the next request to the next free slot, so requests never queue). The same driver
measures, on the same bus in the same run:

* **echo**: a bare python-can process (``can.Bus`` + ``recv`` + ``send``, no decoding) that
  answers each ``SENS_REAR`` with a fixed ``ACT_CMD``-sized frame: the transport's floor;
* **ecu**: the real ECU process (``hil_suspension.ecu``, lock-step: decode, E2E, Kalman filter,
  law, encode, send).

Rounds run echo, ecu, echo (the echo twice, before and after, so drift in the host's load
shows). Target: ECU p99 <= 1.5x echo p99. It needs SocketCAN (``vcan0``); where the kernel
has none, ``--vm`` runs the whole benchmark inside ``hil vm``. Both sides use the driver's
monotonic clock only (kernel receive timestamps are CLOCK_REALTIME; not mixed in).
"""

from __future__ import annotations

import gc
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can
import numpy as np

from hil_suspension.dbc.guard import SecOcGuard
from hil_suspension.dbc.secoc import generate_key_file
from hil_suspension.dbc import Axle, Codec, Contract, SensorFrame
from hil_suspension.runtime import TimingRecorder, socketcan_available
from hil_suspension.runtime.errors import RuntimeConfigError
from hil_suspension.runtime.process import NodeProcess, NodeProcessError, preload

from hil_suspension.bench.vm import run_hil_in_vm_json
from hil_suspension.benchmarks.common import Limit, check_limits, percentiles_us, verdict, where

TARGET_RATIO = 1.5
#: ranges of :func:`bench_latency`'s arguments (at most some 20 minutes of requests a round)
LIMITS = {
    "samples": Limit(1, 100_000, "requests"),
    "warmup": Limit(0, 100_000, "requests"),
    "ecu_requests": Limit(1, 1_000_000, "requests"),
    "period_us": Limit(100, 1_000_000, "us"),
}

preload("hil_suspension.benchmarks.latency", "hil_suspension.ecu.__main__")


class LatencyBenchError(RuntimeConfigError):
    """The benchmark cannot run here, or a responder failed."""


def sensor_frames(codec: Codec, n: int, seed: int = 0) -> list[tuple[can.Message, can.Message]]:
    """``n`` encoded front/rear pairs with consecutive counters and plausible accelerations."""
    rng = np.random.default_rng(seed)
    acc = rng.normal(0.0, [0.5, 0.5, 5.0, 5.0], size=(n, 4))
    return [(codec.encode(SensorFrame(Axle.FRONT, k & 0xF, float(a[0]), float(a[2]))),
             codec.encode(SensorFrame(Axle.REAR, k & 0xF, float(a[1]), float(a[3])))) for k, a in enumerate(acc)]


def measure(bus: can.BusABC, pairs: list[tuple[can.Message, can.Message]], answer_id: int,
            period_ns: int, timeout_s: float = 2.0) -> tuple[np.ndarray, int]:
    """Round trips in ns (one per answered pair) and the number of pairs left unanswered."""
    rec = TimingRecorder("round_trip", max(len(pairs), 1))
    lost = 0
    now = time.monotonic_ns
    t_next = now()
    for front, rear in pairs:
        while (wait := t_next - now()) > 0:
            time.sleep(wait * 1e-9)
        while bus.recv(timeout=0.0) is not None:
            pass  # a late answer to an earlier, already timed-out request
        bus.send(front)
        bus.send(rear)
        t_send = now()
        deadline = t_send + int(timeout_s * 1e9)
        while True:
            msg = bus.recv(timeout=max(0.0, (deadline - now()) * 1e-9))
            if msg is None:
                lost += 1
                break
            if msg.arbitration_id == answer_id:
                rec.record(now() - t_send)
                break
        t_next = max(t_next + period_ns, now())
    return rec.samples(), lost


def echo_main(argv: list[str]) -> int:
    """The bare responder: ``python -m hil_suspension.benchmarks.latency echo CHANNEL TRIGGER ANSWER DLC READY``."""
    channel, trigger, answer, dlc, ready = argv[0], int(argv[1], 0), int(argv[2], 0), int(argv[3]), argv[4]
    gc.freeze()  # forked from the preloaded server: its inherited heap is never scanned, as in the nodes
    bus = can.Bus(interface="socketcan", channel=channel, can_filters=[{"can_id": trigger, "can_mask": 0x7FF}],
                  fd=True)
    # the answer has the command's shape (CAN FD beyond 8 bytes, as the secured contract's)
    reply = can.Message(arbitration_id=answer, data=bytes(dlc), is_extended_id=False, is_fd=dlc > 8,
                        bitrate_switch=dlc > 8)
    Path(ready).write_text("ready\n")
    try:
        while True:
            msg = bus.recv()
            if msg is not None and msg.arbitration_id == trigger:
                bus.send(reply)
    except KeyboardInterrupt:
        return 0
    finally:
        bus.shutdown()


def ecu_steady_from(result: Path) -> int | None:
    """The update from which the ECU ran the steady-state Kalman gain (from its result file)."""
    try:
        with np.load(result) as npz:
            rep = json.loads(str(npz["report"]))
    except (OSError, KeyError, ValueError):
        return None
    return rep.get("estimator_consistency", {}).get("steady_state_from_update")


def _stats(ns: np.ndarray) -> dict[str, Any]:
    if not len(ns):
        return {"count": 0}
    return {"count": int(len(ns)), **percentiles_us(ns / 1e3), "mean_us": float(ns.mean() / 1e3)}


def _in_vm(samples: int, warmup: int, ecu_requests: int, period_us: int, channel: str,
           dbc: str | Path | None) -> tuple[dict[str, Any], list[str]]:
    """This benchmark as ``hil bench latency`` inside ``hil vm``; its report read back."""
    result = (Path("out") / "bench" / "latency.json").resolve()
    argv = ["bench", "latency", "--samples", str(samples), "--ecu-requests", str(ecu_requests),
            "--warmup", str(warmup), "--period-us", str(period_us), "-c", channel, "--json-out", str(result)]
    if dbc:
        argv += ["--dbc", str(Path(dbc).resolve())]
    status, report = run_hil_in_vm_json(argv, result, channels=[channel])
    if report is None:
        raise LatencyBenchError(f"the benchmark failed inside the VM (status {status})")
    report.pop("lines")  # the run inside the VM printed them already
    return report, [f"(measured inside the VM, printed above; the report is in {result})"]


def _responder(kind: str, channel: str, contract: Contract, dbc: str | Path | None, ready: Path,
               result: Path, key: Path | None = None) -> NodeProcess:
    """The echo or the ECU, each a process forked from the same preloaded server (runtime.process)."""
    if kind == "echo":
        trigger, answer = contract.frame_id("SENS_REAR"), contract.frame_id("ACT_CMD")
        return NodeProcess("hil_suspension.benchmarks.latency",
                           [channel, hex(trigger), hex(answer), str(contract.dlc("ACT_CMD")), str(ready)],
                           ready_file=ready, function="echo_main", name="echo")
    return NodeProcess("hil_suspension.ecu.__main__",
                       ["-i", "socketcan", "-c", channel, "--mode", "lockstep", "--ready-file", str(ready),
                        "--result", str(result)] + (["--dbc", str(dbc)] if dbc else [])
                       + (["--key", str(key)] if key else []), ready_file=ready)


def bench_latency(samples: int = 2000, warmup: int = 200, ecu_requests: int = 14000, period_us: int = 1000,
                  channel: str = "vcan0", dbc: str | Path | None = None, vm: bool = False,
                  json_out: str | Path | None = None,
                  names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """Rounds echo, ECU, echo on SocketCAN ``channel``: ``samples`` requests per round on a grid of
    ``period_us`` (the echo's after ``warmup`` more; the ECU's the last of ``ecu_requests``).

    ``vm``: run it inside ``hil vm`` and read the report back. ``json_out``: also write the report
    and its lines there as JSON (what the run inside the VM does). Returns the report and its lines.
    The numbers are checked against :data:`LIMITS` first (an error names them as ``names`` says).
    """
    given = check_limits(LIMITS, dict(samples=samples, warmup=warmup, ecu_requests=ecu_requests,
                                      period_us=period_us), names)
    samples, warmup, ecu_requests, period_us = (given[k] for k in ("samples", "warmup", "ecu_requests", "period_us"))
    if vm:
        return _in_vm(samples, warmup, ecu_requests, period_us, channel, dbc)
    ok, why = socketcan_available(channel)
    if not ok:
        raise LatencyBenchError(f"{why}; this benchmark needs SocketCAN: run `hil bench latency --vm`")
    contract = Contract.load(dbc)
    codec = Codec(contract)
    answer = contract.frame_id("ACT_CMD")
    pairs = sensor_frames(codec, samples + warmup)
    ecu_pairs = sensor_frames(codec, max(ecu_requests, samples + warmup), seed=1)
    steady_at: int | None = None
    window_steady = False
    period = period_us * 1000
    bus = can.Bus(interface="socketcan", channel=channel, can_filters=[{"can_id": answer, "can_mask": 0x7FF}],
                  fd=True)
    rounds: list[tuple[str, np.ndarray, int]] = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            result = Path(tmp) / "ecu.npz"
            key = None
            if contract.secured:  # the ECU gets the pair's key; its requests are signed as the plant signs
                key = generate_key_file(Path(tmp) / "secoc.key")
                plant = SecOcGuard(contract, "PLANT", key)
                ecu_pairs = [(plant.sign(front), plant.sign(rear)) for front, rear in ecu_pairs]
            for i, kind in enumerate(("echo", "ecu", "echo")):
                with _responder(kind, channel, contract, dbc, Path(tmp) / f"ready-{i}", result, key) as proc:
                    try:
                        proc.wait_ready()
                    except NodeProcessError as exc:
                        raise LatencyBenchError(f"responder {exc}") from None
                    ns, lost = measure(bus, pairs if kind == "echo" else ecu_pairs, answer, period)
                if kind == "ecu":  # compare its last requests: on the steady Kalman gain if it got there
                    steady_at = ecu_steady_from(result)
                    window_steady = steady_at is not None and steady_at <= len(ns) - samples
                    ns = ns[-samples:]
                else:
                    ns = ns[warmup:]
                rounds.append((kind, ns, lost))
    finally:
        bus.shutdown()
    echo = np.concatenate([ns for kind, ns, _ in rounds if kind == "echo"])
    ecu = rounds[1][1]
    es, cs = _stats(echo), _stats(ecu)
    ratio50, ratio99 = cs["p50_us"] / es["p50_us"], cs["p99_us"] / es["p99_us"]
    passed = ratio99 <= TARGET_RATIO
    report = {"where": where(), "channel": channel, "samples_per_round": samples, "warmup": warmup,
              "ecu_requests": ecu_requests, "ecu_steady_gain_from_update": steady_at,
              "ecu_window_on_steady_gain": window_steady,
              "period_us": period_us, "echo": es, "ecu": cs,
              "echo_rounds": [_stats(ns) for kind, ns, _ in rounds if kind == "echo"],
              "lost": {f"{kind}{i}": lost for i, (kind, _, lost) in enumerate(rounds)},
              "p50_ratio": ratio50, "p99_ratio": ratio99, "target_ratio": TARGET_RATIO, "pass": passed}
    lines = [f"hil bench latency ({report['where']}, {channel}): SENS_REAR sent -> answer received, "
             f"{samples} requests per round (echo: after {warmup} warm-up; ECU: the last of "
             f"{ecu_requests}, steady Kalman gain from update {steady_at}: "
             f"{'all' if window_steady else 'NOT all'} of them on it)",
             f"  {'':22s} {'p50':>8s} {'p99':>8s} {'p99.9':>8s} {'max':>8s}  (us)"]
    for name, st in (("bare python-can echo", es), ("ECU pipeline", cs)):
        lines.append(f"  {name:22s} {st['p50_us']:8.0f} {st['p99_us']:8.0f} {st['p99_9_us']:8.0f} {st['max_us']:8.0f}")
    lines.append(f"  echo rounds before/after: p99 {report['echo_rounds'][0]['p99_us']:.0f} / "
                 f"{report['echo_rounds'][1]['p99_us']:.0f} us; unanswered {report['lost']}")
    lines.append(f"  ECU/echo: p50 {ratio50:.2f}x, p99 {ratio99:.2f}x (target p99 <= {TARGET_RATIO:g}x): "
                 f"{verdict(passed)}")
    if json_out:
        Path(json_out).write_text(json.dumps({**report, "lines": lines}, indent=2))
    return report, lines


if __name__ == "__main__":
    if sys.argv[1:2] == ["echo"]:
        sys.exit(echo_main(sys.argv[2:]))
    sys.exit("usage: python -m hil_suspension.benchmarks.latency echo CHANNEL TRIGGER ANSWER DLC READYFILE")
