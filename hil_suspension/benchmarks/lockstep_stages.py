"""``hil bench lockstep --stages``: where a cooperative lock-step step's time goes, stage by stage.

One ``hil run --in-process --no-png`` of the default scenario (as :mod:`.lockstep` runs it) with a
timer around each stage of a step: the methods in :data:`STAGES` are wrapped for the run and put
back after it. Each stage is charged its *exclusive* time (what its own code took, the wrapped
stages it called taken out) under the node it ran for (``plant``, ``ecu``, ``recorder``, or
``scheduler`` for the loop itself), so the figures add up to the timed loop. A wrapper costs some
tenths of a microsecond (a clock read on each side), charged to its caller: the small stages are
a little high, ``scheduler:loop`` and the nodes' own ``(rest)`` too. ``clock="thread"`` times
with the thread's CPU clock (a busy host then inflates less, each read costs more).
"""

from __future__ import annotations

import importlib
import os
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

#: (module, class or None for a module function, attribute, stage, node it opens or None)
STAGES: tuple[tuple[str, str | None, str, str, str | None], ...] = (
    ("hil_suspension.runtime.coop", None, "run_lockstep", "loop", "scheduler"),
    ("hil_suspension.plant.node", "PlantNode", "begin_step", "begin_step", "plant"),
    ("hil_suspension.plant.node", "PlantNode", "take_frame", "take_frame", "plant"),
    ("hil_suspension.plant.node", "PlantNode", "end_step", "end_step", "plant"),
    ("hil_suspension.ecu.node", "EcuNode", "take_lockstep_frame", "take_lockstep_frame", "ecu"),
    ("hil_suspension.canlog.record", "Recorder", "drain", "drain", "recorder"),
    ("hil_suspension.plant.core", "PlantCore", "advance", "physics.advance", None),
    ("hil_suspension.plant.core", "PlantCore", "sense", "physics.sense", None),
    ("hil_suspension.plant.core", "PlantCore", "truth", "physics.truth", None),
    ("hil_suspension.plant.faults", "FaultSchedule", "step", "faults.step", None),
    ("hil_suspension.plant.faults", "FaultSchedule", "values", "faults.values", None),
    ("hil_suspension.plant.faults", "FaultSchedule", "frames", "faults.frames", None),
    ("hil_suspension.dbc.codec", "Codec", "encode", "codec.encode", None),
    ("hil_suspension.dbc.codec", "Codec", "decode", "codec.decode", None),
    ("hil_suspension.dbc.guard", "SecOcGuard", "sign", "secoc.sign", None),
    ("hil_suspension.dbc.guard", "SecOcGuard", "verify", "secoc.verify", None),
    ("hil_suspension.ecu.core", "EcuCore", "cycle", "ecu.cycle", None),
    ("hil_suspension.ecu.core", "EcuCore", "on_frame", "ecu.on_frame", None),
    ("hil_suspension.ecu.node", "EcuNode", "_record", "ecu.record", None),
    ("hil_suspension.ecu.diag.ecu", "EcuDiagnostics", "cycle", "ecu.diag", None),
    ("hil_suspension.runtime.virtual", "LocalVirtualBus", "send", "bus.send", None),
    ("hil_suspension.runtime.virtual", "LocalVirtualBus", "recv", "bus.recv", None),
    ("hil_suspension.runtime.virtual", "LocalVirtualBus", "take_all", "bus.take_all", None),
    ("hil_suspension.runtime.node", "BusNode", "tick_status", "status", None),
    ("hil_suspension.runtime.timing", "TimingRecorder", "record", "timing.record", None),
    ("hil_suspension.canlog.stamps", "SimulatedStamps", "restamp", "log.stamps", None),
    ("hil_suspension.canlog.candump", None, "write_candump", "log.write", None),
    ("can.io.canutils", "CanutilsLogWriter", "on_message_received", "log.write", None),
)


class _Timers:
    """Exclusive time and calls per ``node:stage``."""

    def __init__(self, clock: Callable[[], int]) -> None:
        self.clock = clock
        self.ns: dict[str, int] = defaultdict(int)
        self.calls: dict[str, int] = defaultdict(int)
        self._child: list[int] = []  # per open stage: the time of the stages it called
        self._node = ["scheduler"]

    def wrap(self, func: Callable[..., Any], stage: str, node: str | None) -> Callable[..., Any]:
        clock, child, nodes, ns, calls = self.clock, self._child, self._node, self.ns, self.calls

        def timed(*args: Any, **kwargs: Any) -> Any:
            if node is not None:
                nodes.append(node)
            label = f"{nodes[-1]}:{stage}"
            child.append(0)
            t = clock()
            try:
                return func(*args, **kwargs)
            finally:
                d = clock() - t
                ns[label] += d - child.pop()
                calls[label] += 1
                if child:
                    child[-1] += d
                if node is not None:
                    nodes.pop()
        return timed


@contextmanager
def _patched(timers: _Timers) -> Iterator[None]:
    saved: list[tuple[Any, str, Any]] = []
    try:
        for module, cls, attr, stage, node in STAGES:
            owner: Any = importlib.import_module(module)
            owner = getattr(owner, cls) if cls else owner
            if attr not in vars(owner):
                continue  # a stage this version does not have
            saved.append((owner, attr, vars(owner)[attr]))
            setattr(owner, attr, timers.wrap(getattr(owner, attr), stage, node))
        # the names imported from the modules whose functions are wrapped
        for module, attr, source in (("hil_suspension.bench.runner", "run_lockstep", "hil_suspension.runtime.coop"),
                                     ("hil_suspension.canlog.record", "write_candump", "hil_suspension.canlog.candump")):
            mod = importlib.import_module(module)
            if hasattr(mod, attr):
                saved.append((mod, attr, getattr(mod, attr)))
                setattr(mod, attr, getattr(importlib.import_module(source), attr))
        yield
    finally:
        for owner, attr, old in reversed(saved):
            setattr(owner, attr, old)


def stage_profile(duration_s: float, out: str | Path, clock: str = "wall") -> tuple[dict[str, Any], list[str]]:
    """One cooperative in-process lock-step run of ``duration_s`` simulated seconds into ``out``,
    its steps timed stage by stage (see the module docstring); the report and its lines."""
    from hil_suspension.bench.runner import execute
    from hil_suspension.bench.scenario import Scenario

    timers = _Timers(time.thread_time_ns if clock == "thread" else time.perf_counter_ns)
    scenario = Scenario().with_values(duration=duration_s, in_process=True, out=str(out))
    wall = time.perf_counter()
    with _patched(timers):
        execute(scenario, png=False, scheduler="cooperative")
    wall = time.perf_counter() - wall
    with np.load(Path(out) / "plant.npz") as plant:
        steps = max(1, int(plant["send_time_ns"].size))
    total = sum(timers.ns.values())
    stages = {k: {"us_per_step": v / steps / 1e3, "calls_per_step": timers.calls[k] / steps}
              for k, v in sorted(timers.ns.items(), key=lambda kv: -kv[1])}
    by_node: dict[str, float] = defaultdict(float)
    for k, v in stages.items():
        by_node[k.split(":")[0]] += v["us_per_step"]
    report = {"duration_s": duration_s, "steps": steps, "clock": clock, "wall_s": wall,
              "timed_us_per_step": total / steps / 1e3, "by_node_us_per_step": dict(by_node), "stages": stages,
              "load_average": os.getloadavg()}
    lines = [f"hil bench lockstep --stages: one cooperative run of {duration_s:g} s simulated ({steps} steps), "
             f"{clock} clock, load average {report['load_average'][0]:.2f}; {report['timed_us_per_step']:.1f} us "
             f"per step timed, whole run {wall:.2f} s",
             "  by node: " + ", ".join(f"{n} {us:.1f} us" for n, us in sorted(by_node.items(), key=lambda x: -x[1]))]
    lines += [f"  {k:34s} {v['us_per_step']:7.2f} us/step {v['calls_per_step']:6.2f} calls/step"
              for k, v in stages.items()]
    return report, lines
