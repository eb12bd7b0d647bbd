"""hil bench: benchmarks, each against a reference measured in the same run (PASS/MISS against
its target; --json for the whole report).

hil bench offline
    A half-car run (IWM, ground-hook c_grd = 5000, paper road, dt = the DBC's
    sensor cycle, 1 ms) with hil_suspension.sim.offline (close_loop + simulate +
    metrics), against scipy.integrate.solve_ivp (RK45, max_step = dt, road
    velocity held per step; timed on a slice and scaled linearly when the run is
    long) and scipy.signal.lsim (ZOH input) on the same continuous closed loop
    and road; then batches of linear and of nonlinear (semi-active, force-limited)
    scenarios (gains x variants x roads) through hil_suspension.sim.batch.simulate_batch
    with the method it chooses, against today's stepped batch in the same run.  Prints
    real-time factors, ratios, PASS/MISS per target and how closely the methods agree.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Callable

from hil_suspension.benchmarks import attack, busload, compute, diag_load, latency, lockstep, loop, secoc, uds
from hil_suspension.benchmarks.attack import KINDS as ATTACKS
from hil_suspension.benchmarks.busload import bench_busload
from hil_suspension.benchmarks.common import Limit, check_limits
from hil_suspension.benchmarks.compute import bench_offline, sensor_cycle_s
from hil_suspension.benchmarks.ecu import ECU_LIMITS, bench_ecu
from hil_suspension.benchmarks.latency import bench_latency
from hil_suspension.benchmarks.loop import bench_loop
from hil_suspension.cli.vm import missing_on_stderr

Result = tuple[dict[str, Any], list[str]]


def _number(p: argparse.ArgumentParser, flag: str, limit: Limit, default: Any, help_text: str,
            param: str | None = None, shown: str | None = None) -> None:
    """A numeric flag whose range (``limit``, the library's) is in its help and checked before the
    benchmark starts (:func:`_check_flags`); ``param`` is the library argument it sets."""
    dest = flag.lstrip("-").replace("-", "_")
    p.add_argument(flag, type=int if limit.whole else float, default=default,
                   help=f"{help_text}: {limit.describe()} (default {shown or default})")
    flags = dict(p.get_default("bench_flags") or {})
    flags[param or dest] = (dest, flag, limit)
    p.set_defaults(bench_flags=flags)


def _check_flags(args: argparse.Namespace) -> dict[str, str]:
    """Every numeric flag of the chosen benchmark in its range, or one error naming the flag; the
    flag of each library argument (what the library's own checks call them)."""
    flags = getattr(args, "bench_flags", None) or {}
    values = {param: getattr(args, dest) for param, (dest, _, _) in flags.items()}
    limits = {param: limit for param, (_, _, limit) in flags.items()}
    names = {param: flag for param, (_, flag, _) in flags.items()}
    for param, value in check_limits(limits, values, names).items():
        setattr(args, flags[param][0], value)
    return names


def _offline_args(p: argparse.ArgumentParser) -> None:
    lim = compute.OFFLINE_LIMITS
    _number(p, "--duration", lim["duration"], 600.0, "simulated seconds", shown="600")
    _number(p, "--batch", lim["batch"], 256, "scenarios in each batch run, linear and nonlinear (gains x 2 variants x 2 roads)")
    _number(p, "--dt", lim["dt"], None, "step, s", shown=f"{sensor_cycle_s():g}")
    _number(p, "--repeats", lim["repeats"], 3, "best of this many runs where cheap")
    _number(p, "--ivp-slice", lim["ivp_slice"], 20.0, "longest solve_ivp run, s; longer runs are timed on this "
            "slice and scaled", shown="20")


def _offline(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return bench_offline(duration=args.duration, batch=args.batch, dt=args.dt, repeats=args.repeats,
                         ivp_slice=args.ivp_slice, names=names)


def _ecu_args(p: argparse.ArgumentParser) -> None:
    _number(p, "--cycles", ECU_LIMITS["cycles"], 20000, "control cycles timed (the first 200 are warm-up)")
    p.add_argument("--law", default="skyhook", help="control law (default skyhook)")


def _ecu(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return bench_ecu(cycles=args.cycles, law=args.law, names=names)


def _secoc_args(p: argparse.ArgumentParser) -> None:
    _number(p, "--frames", secoc.LIMITS["n"], 20000, "frames protected and verified", param="n")
    _number(p, "--forgeries", secoc.LIMITS["forgeries"], 1 << 16, "random-MAC forgeries verified")


def _secoc(args: argparse.Namespace, names: dict[str, str]) -> Result:
    report = secoc.bench_secoc(n=args.frames, forgeries=args.forgeries, names=names)
    return report, secoc.format_secoc(report)


def _attack_args(p: argparse.ArgumentParser) -> None:
    _number(p, "--frames", attack.LIMITS["frames"], 100_000, "forged frames of each kind")
    _number(p, "--duration", attack.LIMITS["duration"], 10.0, "simulated seconds of each run", shown="10")
    p.add_argument("--kinds", default=",".join(ATTACKS), help=f"attacks, comma-separated (default all: {','.join(ATTACKS)})")
    p.add_argument("--out", type=Path, default=None, help="folder for the runs (default: a temporary one)")


def _attack(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return attack.bench_attack(frames=args.frames, kinds=tuple(k for k in args.kinds.split(",") if k),
                               duration=args.duration, out=args.out, names=names)


def _loop_args(p: argparse.ArgumentParser) -> None:
    lim = loop.LIMITS
    _number(p, "--period-us", lim["period_us"], 1000, "loop period, us")
    _number(p, "--loops", lim["loops"], 5000, "wake-ups per chunk")
    _number(p, "--rounds", lim["rounds"], 4, "interleaved chunks of each")
    _number(p, "--priority", lim["priority"], 80, "SCHED_FIFO priority for both, 0 for none")
    _number(p, "--cpu", lim["cpu"], None, "CPU for both", shown="the highest one available")
    p.add_argument("--no-mlock", action="store_true", help="do not lock memory")
    _number(p, "--spin-us", lim["spin_us"], 0, "our clock's spin window, us, below the period (0 is like cyclictest)")


def _loop(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return bench_loop(period_us=args.period_us, loops=args.loops, rounds=args.rounds, priority=args.priority,
                      cpu=args.cpu, mlock=not args.no_mlock, spin_us=args.spin_us, names=names)


def _latency_args(p: argparse.ArgumentParser) -> None:
    lim = latency.LIMITS
    _number(p, "--samples", lim["samples"], 2000, "requests per round")
    _number(p, "--warmup", lim["warmup"], 200, "requests per round left out at the start")
    _number(p, "--ecu-requests", lim["ecu_requests"], 14000,
            "requests in the ECU round (its Kalman gain reaches the steady gain after some 10000 updates; "
            "the steady part is what is compared)")
    _number(p, "--period-us", lim["period_us"], 1000, "request grid, us")
    p.add_argument("-c", "--channel", default="vcan0", help="SocketCAN channel (default vcan0)")
    p.add_argument("--dbc", default=None, help="DBC file (default: the packaged one)")
    p.add_argument("--vm", action="store_true", help="run the benchmark inside 'hil vm' (no SocketCAN here)")
    p.add_argument("--json-out", default=None, help=argparse.SUPPRESS)  # used by --vm


def _latency(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return bench_latency(samples=args.samples, warmup=args.warmup, ecu_requests=args.ecu_requests,
                         period_us=args.period_us, channel=args.channel, dbc=args.dbc, vm=args.vm,
                         json_out=args.json_out, names=names)


def _busload_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vm", action="store_true", help="run inside 'hil vm' (for hosts without vcan) and read the report back")
    p.add_argument("--channel", default="vcan0", help="vcan interface (default vcan0)")
    lim = busload.LIMITS
    _number(p, "--bitrate", lim["bitrate"], 500_000, "bit rate given to canbusload, bit/s")
    _number(p, "--frames", lim["frames"], 4000, "11-bit frames sent (and half as many 29-bit ones)")
    _number(p, "--gap-ms", lim["gap_ms"], 1.0, "cangen gap between 11-bit frames, ms", shown="1")
    p.add_argument("--out", type=Path, default=Path("out/bench/busload"),
                   help="folder for candump.log, canbusload.txt and report.json (default out/bench/busload)")


def _busload(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return bench_busload(channel=args.channel, bitrate=args.bitrate, frames=args.frames, gap_ms=args.gap_ms,
                         out=args.out, vm=args.vm, names=names)

def _uds_args(p: argparse.ArgumentParser) -> None:
    _number(p, "--requests", uds.LIMITS["requests"], 100_000, "fuzzed requests")
    _number(p, "--idle-cycles", uds.LIMITS["idle_cycles"], 2000, "control cycles timed without a request")


def _uds(args: argparse.Namespace, names: dict[str, str]) -> Result:
    report = uds.fuzz_uds(args.requests, idle_cycles=args.idle_cycles, names=names)
    return report, uds.format_fuzz(report)


def _diag_load_args(p: argparse.ArgumentParser) -> None:
    lim = diag_load.LIMITS
    _number(p, "--rounds", lim["rounds"], 3, "real-time rounds of each kind, interleaved A B A B ...")
    _number(p, "--duration", lim["duration"], 10.0, "simulated (= real) seconds of each round", shown="10")
    _number(p, "--rate", lim["rate"], 20.0, "the tester's requests per second in the B rounds", shown="20")
    _number(p, "--tester-present-s", lim["tester_present_s"], 2.0, "TesterPresent period, s", shown="2")
    _number(p, "--lockstep-duration", lim["lockstep_duration"], 2.0,
            "seconds of each lock-step run compared bit for bit (0: none)", shown="2")
    _number(p, "--rt-priority", lim["rt_priority"], None,
            "SCHED_FIFO priority of the plant's and the ECU's loops in every round, as a HIL bench runs them "
            "(default: none, as 'hil run' does); the report says what the kernel granted", shown="none")
    p.add_argument("-c", "--channel", default="vcan0", help="SocketCAN channel (default vcan0; without it: in-process)")
    p.add_argument("--vm", action="store_true", help="run the benchmark inside 'hil vm' (processes on its vcan0)")
    p.add_argument("--out", type=Path, default=None, help="folder for the runs (default: a temporary one)")
    p.add_argument("--json-out", default=None, help=argparse.SUPPRESS)  # used by --vm


def _diag_load(args: argparse.Namespace, names: dict[str, str]) -> Result:
    return diag_load.bench_diag_load(rounds=args.rounds, duration=args.duration, rate=args.rate,
                                     tester_present_s=args.tester_present_s, lockstep_duration=args.lockstep_duration,
                                     rt_priority=args.rt_priority, channel=args.channel, vm=args.vm, out=args.out,
                                     json_out=args.json_out, names=names)


# Benchmarks by name: (help, add_args, run). Adding a benchmark is one function pair and one dict
# entry: add_args(parser) adds its options (numeric ones with _number, so their range is checked
# before it runs), run(args, names) returns (report, lines), a JSON-ready dict and the text printed
# without --json, its first line a summary of what was measured.
BENCHES: dict[str, tuple[str, Callable[[argparse.ArgumentParser], None],
                         Callable[[argparse.Namespace, dict[str, str]], Result]]] = {
    "offline": ("offline closed loop vs solve_ivp and lsim, plus a vectorised batch", _offline_args, _offline),
    "ecu": ("per-cycle ECU compute (decode + estimate + law + encode)", _ecu_args, _ecu),
    "loop": ("periodic loop wake-up lateness vs cyclictest (same CPU, priority, run)", _loop_args, _loop),
    "lockstep": ("lock-step closed loop in one process: real-time factor, cooperative vs threads, same run",
                 lambda p: lockstep.add_arguments(p, _number), lockstep.run),
    "latency": ("ECU sensor-to-actuator latency vs a bare python-can echo on vcan (--vm here)",
                _latency_args, _latency),
    "busload": ("our bus load vs canbusload -e on the same vcan traffic (--vm here)", _busload_args, _busload),
    "secoc": ("SecOC: AES-128-CMAC protect / verify per frame, and random-MAC forgeries accepted", _secoc_args,
              _secoc),
    "attack": ("a third node forging, replaying and brute-forcing frames against a lock-step loop", _attack_args,
               _attack),
    "uds-fuzz": ("random UDS requests over ISO-TP against the ECU's diagnostics, each answer checked, the loop "
                 "compared", _uds_args, _uds),
    "diag-load": ("ECU lateness with and without a tester's steady UDS load (interleaved real-time rounds), and "
                  "lock-step results bit for bit (--vm here)", _diag_load_args, _diag_load),
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks (timings, targets PASS/MISS)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    bsub = p.add_subparsers(dest="bench", metavar="BENCH")
    bsub.required = True
    for name, (help_text, add_args, run) in BENCHES.items():
        bp = bsub.add_parser(name, help=help_text)
        add_args(bp)
        bp.add_argument("--json", action="store_true", help="print the report as JSON")
        bp.set_defaults(func=main, bench_run=run)


def main(args: argparse.Namespace) -> int:
    names = _check_flags(args)  # every number in its range before anything runs (or a VM starts)
    with missing_on_stderr():  # --vm: the prerequisites the VM lacks, one a line, as hil vm prints them
        report, lines = args.bench_run(args, names)
    if args.json:
        print(json.dumps({"bench": args.bench, **report}, indent=2, default=float))
    else:
        print("\n".join(lines))
    return 0
