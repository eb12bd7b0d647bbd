"""``hil bench lockstep``: the lock-step closed loop's real-time factor in one process, the
cooperative scheduler (:mod:`runtime.coop`, the default) against a thread per node
(``hil run --threads``), in the same run.

Each round runs the default scenario twice through :func:`~hil_suspension.bench.runner.execute`,
exactly as ``hil run --in-process --no-png`` does (SecOC on with a fresh key per run, ``run.log``
recorded, truth frames sent, the report built), once per scheduler, alternating which goes first,
so a change in host load hits both. Three factors per run, simulated seconds over wall seconds:

- ``loop``: the stepping alone, from the plant's send time of its first step to that of its last
  (``send_time_ns`` in ``plant.npz``, the monotonic clock), over the steps in between;
- ``run``: the whole call, start-up of the nodes and the report (offline twin) included: what a
  user waits for, less the interpreter's own start;
- ``sim/cpu``: simulated seconds over the CPU time of the whole call (all threads), which a host
  busy with other work changes less than the wall time; ``cpu us`` and ``cpu x`` are the stepping's
  CPU time per step and its factor (``process_cpu_ns`` in ``plant.npz``). On a loaded host a thread
  per node can win on wall time while costing more CPU: the kernel shares the CPUs per thread.

Both schedulers must give the same run bit for bit (the plant's forces and outputs, the ECU's
estimates); the report says whether they did. Targets (issue 16): the whole run >= 5x real time
(30 s simulated in <= 6 s), the cooperative loop >= 10x.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil_suspension.benchmarks.common import Limit, check_limits, verdict, where

#: whole-run real-time factor targeted (30 s simulated in 6 s), and the cooperative loop's
TARGET_RUN = 5.0
TARGET_LOOP = 10.0
LIMITS = {
    "duration_s": Limit(0.5, 600.0, "s", whole=False),
    "rounds": Limit(1, 20, "rounds"),
}
SCHEDULERS = ("cooperative", "threads")


def _loop_factor(plant: Any, dt: float) -> tuple[float, float]:
    """Real-time factor and microseconds per step of the stepping, from the plant's send times."""
    sent = np.asarray(plant["send_time_ns"], dtype=np.int64)
    if sent.size < 2:
        return float("nan"), float("nan")
    per_step_ns = (int(sent[-1]) - int(sent[0])) / (sent.size - 1)
    return dt * 1e9 / per_step_ns, per_step_ns / 1e3


def _loop_cpu_us(plant: Any) -> float:
    """CPU microseconds per step the process (all its threads) spent stepping, from the plant's
    ``process_cpu_ns`` (first step's start, last step's end); NaN when it is not recorded."""
    cpu = np.asarray(plant["process_cpu_ns"], dtype=np.int64) if "process_cpu_ns" in plant else np.zeros(2)
    steps = int(np.asarray(plant["send_time_ns"]).size)
    if not (cpu[0] and cpu[1] > cpu[0] and steps):
        return float("nan")
    return (int(cpu[1]) - int(cpu[0])) / steps / 1e3


def _same(a: Path, b: Path) -> bool:
    """Whether two run folders hold the same run bit for bit (plant forces and outputs, ECU estimates)."""
    with np.load(a / "plant.npz") as p1, np.load(b / "plant.npz") as p2, \
            np.load(a / "ecu.npz") as e1, np.load(b / "ecu.npz") as e2:
        plant = [n for n in p1.files if n == "force" or n.startswith("out_")]
        ecu = [n for n in ("force", "estimate") if n in e1.files]
        return (set(p1.files) == set(p2.files) and all(np.array_equal(p1[n], p2[n]) for n in plant)
                and all(np.array_equal(e1[n], e2[n]) for n in ecu))


def run_once(duration_s: float, scheduler: str, out: Path) -> dict[str, Any]:
    """One ``hil run --in-process --no-png`` of the default scenario with ``scheduler``, timed."""
    from hil_suspension.bench.runner import execute
    from hil_suspension.bench.scenario import Scenario

    scenario = Scenario().with_values(duration=duration_s, in_process=True, out=str(out))
    wall, cpu = time.perf_counter(), time.process_time()
    execute(scenario, png=False, scheduler=scheduler)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    with np.load(out / "plant.npz") as plant:
        dt = json.loads(str(plant["report"]))["dt"]
        loop, us_per_step = _loop_factor(plant, dt)
        cpu_us = _loop_cpu_us(plant)
        steps = int(plant["send_time_ns"].size)
    return {"scheduler": scheduler, "steps": steps, "wall_s": wall, "cpu_s": cpu, "run_factor": steps * dt / wall,
            "cpu_factor": steps * dt / cpu, "loop_factor": loop, "us_per_step": us_per_step,
            "cpu_us_per_step": cpu_us, "loop_cpu_factor": dt * 1e6 / cpu_us}


def bench_lockstep(duration_s: float = 5.0, rounds: int = 2, out: str | Path | None = None,
                   names: dict[str, str] | None = None) -> tuple[dict[str, Any], list[str]]:
    """``rounds`` interleaved pairs of in-process lock-step runs of ``duration_s`` simulated seconds,
    cooperative and threads; the report and its lines (medians over the rounds). Run folders go
    under ``out`` (default: a temporary folder, removed)."""
    given = check_limits(LIMITS, {"duration_s": duration_s, "rounds": rounds}, names)
    duration_s, rounds = given["duration_s"], given["rounds"]
    holder = None
    if out is None:
        holder = tempfile.TemporaryDirectory(prefix="hil-bench-lockstep-")
        out = holder.name
    base = Path(out)
    runs: dict[str, list[dict[str, Any]]] = {s: [] for s in SCHEDULERS}
    identical = True
    try:
        for r in range(rounds):
            order = SCHEDULERS if r % 2 == 0 else SCHEDULERS[::-1]
            for scheduler in order:
                runs[scheduler].append(run_once(duration_s, scheduler, base / f"{scheduler}-{r}"))
            identical = identical and _same(base / f"cooperative-{r}", base / f"threads-{r}")
    finally:
        if holder is not None:
            holder.cleanup()
    med = {s: {k: statistics.median(x[k] for x in runs[s])
               for k in ("wall_s", "cpu_s", "run_factor", "cpu_factor", "loop_factor", "us_per_step",
                         "cpu_us_per_step", "loop_cpu_factor")}
           for s in SCHEDULERS}
    coop, threads = med["cooperative"], med["threads"]
    loop_ratio = coop["loop_factor"] / threads["loop_factor"]
    cpu_ratio = threads["cpu_us_per_step"] / coop["cpu_us_per_step"]
    run_ok, loop_ok = coop["run_factor"] >= TARGET_RUN, coop["loop_factor"] >= TARGET_LOOP
    report = {"where": where(), "load_average": os.getloadavg(), "duration_s": duration_s, "rounds": rounds, "runs": runs, "median": med,
              "loop_ratio_cooperative_over_threads": loop_ratio,
              "run_ratio_cooperative_over_threads": coop["run_factor"] / threads["run_factor"],
              "loop_cpu_ratio_threads_over_cooperative": cpu_ratio,
              "identical": identical, "target_run_factor": TARGET_RUN, "target_loop_factor": TARGET_LOOP,
              "pass_run": run_ok, "pass_loop": loop_ok}
    lines = [f"hil bench lockstep ({report['where']}): {rounds} x 2 in-process lock-step runs of {duration_s:g} s "
             f"simulated (default scenario, SecOC, run.log), alternating; medians; load average "
             f"{report['load_average'][0]:.2f} on {os.cpu_count()} CPUs",
             f"  {'scheduler':12s} {'loop x':>7s} {'us/step':>8s} {'cpu us':>7s} {'cpu x':>6s} {'run x':>7s} "
             f"{'wall s':>7s} {'cpu s':>7s} {'sim/cpu':>7s}"]
    for s in SCHEDULERS:
        m = med[s]
        lines.append(f"  {s:12s} {m['loop_factor']:7.2f} {m['us_per_step']:8.1f} {m['cpu_us_per_step']:7.1f} "
                     f"{m['loop_cpu_factor']:6.2f} {m['run_factor']:7.2f} {m['wall_s']:7.2f} {m['cpu_s']:7.2f} "
                     f"{m['cpu_factor']:7.2f}")
    lines += [f"  cooperative / threads: loop {loop_ratio:.2f}x faster (wall), {cpu_ratio:.2f}x less CPU per step, "
              f"whole run {report['run_ratio_cooperative_over_threads']:.2f}x"
              f"; results bit for bit the same: {'yes' if identical else 'NO'}",
              f"  cooperative whole run {coop['run_factor']:.2f}x real time (target >= {TARGET_RUN:g}): {verdict(run_ok)}; "
              f"loop {coop['loop_factor']:.2f}x (target >= {TARGET_LOOP:g}): {verdict(loop_ok)}"]
    return report, lines


def add_arguments(p: Any, number: Any) -> None:
    """``hil bench lockstep``'s flags; ``number(p, flag, limit, default, help)`` adds a checked one."""
    number(p, "--duration", LIMITS["duration_s"], 5.0, "simulated seconds per run", "duration_s")
    number(p, "--rounds", LIMITS["rounds"], 2, "interleaved pairs of runs")
    p.add_argument("--out", default=None, help="keep the run folders here (default: a temporary folder)")
    p.add_argument("--stages", choices=("wall", "thread"), default=None,
                   help="instead: one cooperative run timed stage by stage (plant, ECU, bus, recorder, scheduler) "
                        "on the wall or the thread's CPU clock")


def run(args: Any, names: dict[str, str]) -> tuple[dict[str, Any], list[str]]:
    """``hil bench lockstep`` from its parsed flags."""
    if getattr(args, "stages", None):
        from .lockstep_stages import stage_profile

        duration_s = check_limits(LIMITS, {"duration_s": args.duration, "rounds": 1}, names)["duration_s"]
        with tempfile.TemporaryDirectory(prefix="hil-bench-stages-") as tmp:
            return stage_profile(duration_s, args.out or tmp, args.stages)
    return bench_lockstep(duration_s=args.duration, rounds=args.rounds, out=args.out, names=names)
