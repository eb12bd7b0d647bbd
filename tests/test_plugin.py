"""The pytest plugin: registered by entry point, ``hil_bench`` fixture, artifacts of failed tests.

The example folder ``examples/user_tests`` runs in its own pytest process, as a user runs it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import distributions
from pathlib import Path

import numpy as np
import pytest

from hil_suspension.bench import pytest_plugin

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(120)


def pytest_in(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    env.pop("PYTEST_ADDOPTS", None)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, stdin=subprocess.DEVNULL)


def test_plugin_is_registered_by_entry_point():
    # as pytest looks for plugins: every installed distribution's pytest11 entry points
    found = [ep for dist in distributions() for ep in dist.entry_points if ep.group == "pytest11" and ep.name == "hil"]
    assert found, "no pytest11 entry point 'hil': reinstall with pip install -e ."
    assert {ep.value for ep in found} == {"hil_suspension.bench.pytest_plugin"}
    assert found[0].load() is pytest_plugin


def test_example_user_tests_pass(tmp_path):
    art = tmp_path / "artifacts"
    proc = pytest_in(ROOT, "examples/user_tests", "--hil-artifacts", str(art))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "5 passed" in proc.stdout
    assert not art.exists()  # nothing failed, nothing left


FAILING = '''
def test_passes(hil_bench):
    assert hil_bench("paper-iwm-passive", duration=0.3).body_accel_rms > 0

def test_fails(hil_bench):
    hil_bench("paper-iwm-passive", duration=0.3)
    report = hil_bench("mine.toml")
    assert report.tire_deflection_rms_front < 0, "deliberately"
'''


def test_a_failing_test_leaves_its_logs_and_plots(tmp_path):
    (tmp_path / "test_user.py").write_text(FAILING)
    (tmp_path / "mine.toml").write_text('duration = 0.4\n[law]\nname = "skyhook"\n')
    proc = pytest_in(tmp_path, "--hil-artifacts", "art")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "1 failed, 1 passed" in proc.stdout and "deliberately" in proc.stdout
    folders = sorted((tmp_path / "art").iterdir())
    assert [f.name for f in folders] == ["test_user.py_test_fails"]  # one per failed test
    runs = sorted(p.name for p in folders[0].iterdir())
    assert runs == ["run-0", "run-1"]
    for run, steps in (("run-0", 300), ("run-1", 400)):
        d = folders[0] / run
        assert (d / "response.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert json.loads((d / "report.json").read_text())["plant"]["steps"] == steps
        first = (d / "run.log").read_text().splitlines()[0]
        assert first.startswith("(") and "#" in first  # candump: (time) channel ID#DATA
    assert json.loads((folders[0] / "run-1" / "report.json").read_text())["scenario"]["law"]["law"] == "skyhook"
    assert str(Path("art") / "test_user.py_test_fails" / "run-0") in proc.stdout  # the report names them


def test_hil_bus_option_is_checked(tmp_path):
    (tmp_path / "test_x.py").write_text("def test_x():\n    pass\n")
    proc = pytest_in(tmp_path, "--hil-bus", "can0")
    assert proc.returncode == 4 and "invalid choice: 'can0'" in proc.stderr


def test_plot_run_draws_the_recorded_outputs(tmp_path):
    n = 50
    rng = np.random.default_rng(0)
    arrays = {f"out_{k}": rng.normal(size=n) for k in (
        "body_accel", "body_accel_front", "body_accel_rear", "pitch_accel", "tire_deflection_front",
        "tire_deflection_rear", "susp_deflection_front", "susp_deflection_rear")}
    np.savez(tmp_path / "plant.npz", force=rng.normal(size=(2, n)), report='{"dt": 0.001}', **arrays)
    png = pytest_plugin.plot_run(tmp_path, tmp_path / "r.png")
    assert png is not None and png.read_bytes()[:4] == b"\x89PNG"
    assert pytest_plugin.plot_run(tmp_path / "empty", tmp_path / "x.png") is None


def test_scenario_paths_are_found_beside_the_test(tmp_path):
    (tmp_path / "s.toml").write_text("")
    assert pytest_plugin._scenario_arg("s.toml", tmp_path) == tmp_path / "s.toml"
    assert pytest_plugin._scenario_arg("paper-iwm-passive", tmp_path) == "paper-iwm-passive"
    assert pytest_plugin._scenario_arg({"duration": 1.0}, tmp_path) == {"duration": 1.0}
    assert pytest_plugin._folder_name("tests/test_a.py::test_b[x-1]") == "tests_test_a.py_test_b_x-1"
