"""One run of a campaign, as a worker does it: the scenario through the CAN path, its metrics and
verdict as one row.

:func:`run_one` is what Dask sends to a worker (and what ``--serial`` calls in the campaign's own
process): a plain function of picklable arguments returning a plain dict, so a worker needs only
this package installed. The run goes through :class:`~hil_suspension.bench.api.Bench`, as
``hil run`` would: the plant and the ECU in lock-step over python-can's ``virtual`` bus in the
worker's process (``bus='inprocess'``), or as separate processes on socketcan ``vcan0`` where the
worker has it (``bus='auto'``). A run that passes every oracle leaves no folder behind (unless
``keep``); a failing one, or one that raised, keeps its log, report and node output in
``runs/<hash>/``.
"""

from __future__ import annotations

import os
import platform
import shutil
import time
from pathlib import Path
from typing import Any

from hil_suspension.bench.api import Bench
from hil_suspension.bench.scenario import Scenario
from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import one_line
from hil_suspension.runtime import socketcan_available

from .oracle import Oracle, run_metrics

#: the buses a campaign runs on: in the worker's process, or vcan0 where the worker has it
BUSES = ("inprocess", "auto")


def worker_bus(bus: str) -> str:
    """The :class:`Bench` bus for this worker: ``'vcan'`` when ``bus`` is ``'auto'`` and vcan0 is usable here."""
    if bus == "auto" and socketcan_available("vcan0")[0]:
        return "vcan"
    return "inprocess"


def verdict(metrics: dict[str, Any], oracles: list[Oracle]) -> tuple[str, list[bool | None]]:
    """``'pass'`` or ``'fail'`` (any oracle false) and each oracle's result (``None``: not applicable)."""
    checks = [o.check(metrics) for o in oracles]
    return ("fail" if any(c is False for c in checks) else "pass"), checks


def run_one(key: str, scenario: Scenario, oracles: list[Oracle], runs_dir: str, bus: str = "inprocess",
            keep: bool = False) -> dict[str, Any]:
    """Run ``scenario`` in ``runs_dir/key`` and return its row: ``key``, ``status`` (``pass``,
    ``fail`` or ``error``), ``metrics``, ``error`` (the one-line reason of a run that raised),
    ``folder`` (kept, else ``None``), ``wall_s``, ``worker`` and ``bus``."""
    out = Path(runs_dir) / key
    chosen = worker_bus(bus)
    start = time.perf_counter()
    row: dict[str, Any] = {"key": key, "metrics": {}, "error": None, "bus": chosen,
                           "worker": f"{platform.node()}:{os.getpid()}"}
    try:
        report = Bench(scenario, bus=chosen, out=out).run()
        row["metrics"] = run_metrics(report.to_dict())
        row["status"], _ = verdict(row["metrics"], oracles)
    except Exception as exc:  # a run that cannot complete is a result of the campaign, kept with its folder
        row["status"] = "error"
        row["error"] = one_line(exc) if isinstance(exc, HilError) else f"{type(exc).__name__}: {one_line(exc)}"
    row["wall_s"] = time.perf_counter() - start
    if row["status"] == "pass" and not keep:
        shutil.rmtree(out, ignore_errors=True)
        row["folder"] = None
    else:
        row["folder"] = str(out)
    return row
