"""pytest plugin (registered by the ``pytest11`` entry point, so installing the package is enough).

The fixture ``hil_bench`` runs a scenario and returns its :class:`~hil_suspension.bench.report.RunReport`::

    def test_road_holding(hil_bench):
        report = hil_bench("scenarios/mine.toml", duration=2.0)
        assert report.tire_deflection_rms_front < 0.008

A relative scenario path is looked up beside the test file first.  The fixture ``hil_diag``
reads a finished run's fault memory through UDS (udsoncan's client, as ``hil diag`` does), as
the run's ECU left it at its shutdown::

    def test_dropout_is_a_pending_dtc(hil_bench, hil_diag):
        report = hil_bench("paper-iwm-groundhook", duration=0.6, faults=["silent@0.3+0.1"])
        with hil_diag(report) as ecu:
            status = ecu.dtc_status("C1001-00")
        assert status.test_failed_this_operation_cycle and status.pending and not status.test_failed

Options:

* ``--hil-bus inprocess|vcan|vm``: both nodes in the test's process over python-can's
  ``virtual`` bus (default), separate processes on socketcan ``vcan0``, or ``hil run``
  inside ``hil vm``;
* ``--hil-artifacts DIR`` (default ``hil-artifacts``): when a test that ran scenarios
  fails, each run's log, report and plots go to ``DIR/<test node id>/run-<n>/``.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

BUSES = ("inprocess", "vcan", "vm")

#: per test item: the output folders of the runs it made
_RUNS = pytest.StashKey[list[Path]]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hil", "hardware-in-the-loop bench (hil-suspension)")
    group.addoption("--hil-bus", choices=BUSES, default="inprocess",
                    help="where hil_bench runs scenarios: inprocess (virtual bus, default), vcan (socketcan "
                         "vcan0, separate processes) or vm (hil run inside hil vm)")
    group.addoption("--hil-artifacts", default="hil-artifacts", metavar="DIR",
                    help="where a failed test's runs leave their log, report and plots (default hil-artifacts)")


def _scenario_arg(scenario: Any, test_dir: Path) -> Any:
    if isinstance(scenario, (str, Path)):
        beside = test_dir / scenario
        if not Path(scenario).is_absolute() and beside.is_file():
            return beside
    return scenario


@pytest.fixture
def hil_bench(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """``hil_bench(scenario=None, **keys) -> RunReport``: run a scenario on the bus chosen by ``--hil-bus``."""
    from hil_suspension.bench.api import Bench

    bus = request.config.getoption("hil_bus")
    runs = request.node.stash.setdefault(_RUNS, [])
    test_dir = Path(request.path).parent

    def run(scenario: Any = None, **keys: Any) -> Any:
        out = tmp_path / f"hil-run-{len(runs)}"
        runs.append(out)
        return Bench(_scenario_arg(scenario, test_dir), bus=bus, out=out, **keys).run()

    yield run


def memory_file(report: Any) -> Path:
    """The fault memory file of a run (:class:`~hil_suspension.bench.report.RunReport`): the one its
    report names, else ``ecu.dtc.json`` in its folder (a run made in ``hil vm`` names the guest's path)."""
    named = (report.to_dict().get("diag") or {}).get("memory_file")
    if named and Path(named).is_file():
        return Path(named)
    return Path(report.out_dir) / "ecu.dtc.json"


@pytest.fixture
def hil_diag() -> Callable[..., Any]:
    """``hil_diag(report) -> DiagClient``: UDS to the fault memory of a finished run, as its ECU left it
    at the end of the run's operation cycle (no new power-up); use it as a context manager."""
    from hil_suspension.ecu.diag.client import open_memory

    def connect(report: Any) -> Any:
        return open_memory(memory_file(report), power_up=False)

    return connect


def _folder_name(nodeid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", nodeid).strip("_") or "test"


def plot_run(out: Path, png: Path) -> Path | None:
    """The vehicle response of a run folder as a PNG (``hil plot --run``), or ``None`` when the run
    left no plant record."""
    if not (out / "plant.npz").is_file():
        return None
    from hil_suspension.canlog.plot import plot_run as plot_run_folder

    plot_run_folder(out, png)
    return png


def save_artifacts(runs: list[Path], dest: Path) -> list[Path]:
    """Copy each run's log and report to ``dest/run-<n>/`` and plot it there."""
    saved = []
    for i, out in enumerate(runs):
        if not out.is_dir():
            continue
        target = dest / f"run-{i}"
        target.mkdir(parents=True, exist_ok=True)
        for name in ("run.log", "report.json"):
            if (out / name).is_file():
                shutil.copy2(out / name, target / name)
        plot_run(out, target / "response.png")
        saved.append(target)
    return saved


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()
    runs = item.stash.get(_RUNS, None)
    if not (report.failed and runs):
        return
    dest = Path(item.config.getoption("hil_artifacts")) / _folder_name(item.nodeid)
    try:
        saved = save_artifacts(runs, dest)
    except Exception as exc:  # an artifact problem must not hide the test's own failure
        report.sections.append(("hil artifacts", f"could not save the runs' artifacts: {exc}"))
        return
    if saved:
        report.sections.append(("hil artifacts", "\n".join(str(p) for p in saved)))
