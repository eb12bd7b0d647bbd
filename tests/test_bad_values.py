"""Bad values are one error line and exit status 2 before anything is simulated, whether they come
as a flag, a scenario key or a Python argument (each value is checked once, where it is defined)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil_suspension import Bench
from hil_suspension.bench import runner
from hil_suspension.cli import main
from hil_suspension.dbc import PACKAGED_DBC
from hil_suspension.dbc.errors import HilError

DBC = Path(__file__).resolve().parents[1] / "dbc" / PACKAGED_DBC


@pytest.fixture
def nothing_runs(monkeypatch):
    """Fails the test if a node is built: a bad value must be refused before."""
    def refuse(*args, **kwargs):
        raise AssertionError("a node was started with a bad value")

    monkeypatch.setattr(runner, "run_in_process", refuse)
    monkeypatch.setattr(runner, "run_processes", refuse)


@pytest.mark.parametrize("argv, says", [
    (["--param", "ms=inf"], "vehicle parameter ms must be a finite number"),
    (["--actuator-tau", "inf"], "actuator_tau must be a finite number"),
    (["--ecu-road-tau", "-1"], "ECU road_tau must be > 0 s"),
    (["--ecu-road-tau", "0"], "ECU road_tau must be > 0 s"),
    (["--ecu-road-std", "nan"], "ECU road_std must be a finite number"),
    (["--wheel-noise", "inf"], "wheel_noise must be a finite number"),
    (["--duration", "inf"], "duration must be a finite number"),
    (["--duration", "0"], "duration must be > 0 s"),
    (["--speed", "-3"], "speed must be > 0 m/s"),
    (["--force-limit", "0"], "force_limit must be > 0 N"),
    (["--law", "groundhook", "--gain", "c_sky=1"], "control law 'groundhook' has no gain 'c_sky'; its gains: c_grd"),
    (["--gain", "c_sky=inf"], "gain c_sky must be a finite number"),
    (["--ecu-nis-cycles", "0"], "nis_cycles must be >= 1"),
    (["--fault", "drop@-1"], "start must be >= 0"),
])
def test_a_bad_hil_run_value_is_one_line_and_nothing_runs(argv, says, tmp_path, capsys, nothing_runs):
    assert main(["run", "--in-process", "--out", str(tmp_path / "out"), *argv]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert captured.out == "" and len(err) == 1 and err[0].startswith("error: ") and says in err[0], err
    assert not (tmp_path / "out").exists()


def test_the_same_value_is_refused_the_same_way_from_a_file_and_from_python(tmp_path, nothing_runs):
    path = tmp_path / "s.toml"
    path.write_text("[ecu]\nroad_tau = -1\n")
    with pytest.raises(HilError, match="road_tau must be > 0 s"):
        Bench(path, bus="inprocess", out=tmp_path)
    with pytest.raises(HilError, match="road_tau must be > 0 s"):
        Bench(bus="inprocess", out=tmp_path, ecu={"road_tau": -1})
    from hil_suspension.ecu.config import EcuConfig

    with pytest.raises(HilError, match="road_tau must be > 0 s"):
        EcuConfig(road_tau=-1)


def test_a_dbc_whose_range_is_upside_down_is_refused(tmp_path, capsys, nothing_runs):
    bad = tmp_path / "bad.dbc"
    bad.write_text(DBC.read_text().replace('FORCE_F : 16|16@1- (0.5,0) [-10000|10000]',
                                           'FORCE_F : 16|16@1- (0.5,0) [10000|-10000]'))
    assert main(["run", "--in-process", "--dbc", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "FORCE_F" in err[0] and "[10000|-10000]" in err[0], err
