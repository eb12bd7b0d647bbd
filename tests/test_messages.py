"""Messages in the user's words (issue 15): each bad input is one ``error:`` line naming the flag,
key, law or file and what to give instead, exit status 2; a closed standard output is no error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hil_suspension.bench import vm
from hil_suspension.bench.scenario import Scenario, ScenarioError
from hil_suspension.cli import BROKEN_PIPE_STATUS, main
from hil_suspension.dbc import Contract, PACKAGED_DBC
from hil_suspension.dbc.errors import DbcError
from hil_suspension.ecu.laws import LawError, law_gains, make_law
from hil_suspension.runtime import bus as bus_mod

ROOT = Path(__file__).resolve().parents[1]
HIL = Path(sys.executable).with_name("hil")


def one_error_line(capsys, argv) -> str:
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse exits; ours return
        status = exc.code
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert status == 2 and out == "" and len(lines) == 1 and lines[0].startswith("error: "), (status, out, err)
    return lines[0]


# the fixture that fails a test when a node is built (one definition; conftest.py would be its home)
from test_bad_values import nothing_runs  # noqa: E402,F401  pylint: disable=wrong-import-position,unused-import


# --------------------------------------------------------------------------- 1. gains of a law
def test_a_gain_the_law_does_not_have_lists_the_laws_gains(capsys, nothing_runs, tmp_path):
    line = one_error_line(capsys, ["run", "--in-process", "--out", str(tmp_path), "--gain", "c_grd=3"])
    assert line == "error: control law 'skyhook' has no gain 'c_grd'; its gains: c_sky, semi_active, f_max"


def test_gains_of_every_kind_of_law():
    with pytest.raises(LawError) as info:
        make_law("passive", c_grd=1.0, x=2.0)
    assert str(info.value) == "control law 'passive' has no gains 'c_grd', 'x'; its gains: semi_active, f_max"
    with pytest.raises(LawError) as info:
        make_law("_user_law:HalfSkyhook", k=2.0)  # a user's law: its gains from its signature
    assert str(info.value) == "control law '_user_law:HalfSkyhook' has no gain 'k'; its gains: c"
    with pytest.raises(LawError) as info:
        make_law("hybrid", alpha="half")
    assert str(info.value) == "alpha must be a number, got 'half'"
    with pytest.raises(LawError) as info:
        make_law("_user_law:NOT_A_CLASS")
    assert str(info.value) == "control law '_user_law:NOT_A_CLASS' is not a class or function (it is 42)"
    assert law_gains(make_law("hybrid").__class__) == (["c_sky", "c_grd", "alpha", "semi_active", "f_max"], [])


def test_a_required_gain_of_a_users_law_is_named(tmp_path, monkeypatch):
    (tmp_path / "needs_k.py").write_text(
        "class Law:\n    def __init__(self, k, m=1.0):\n        self.k = k\n    def __call__(self, est):\n"
        "        return -self.k * est.body_vel\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(LawError) as info:
        make_law("needs_k:Law", m=2.0)
    assert str(info.value) == "control law 'needs_k:Law' needs the gain 'k' (--gain NAME=VALUE); its gains: k, m"
    assert law_gains(type("Any", (), {"__init__": lambda self, **kw: None})) is None  # **kwargs: anything goes


# --------------------------------------------------------------------------- 2. the run's duration
@pytest.mark.parametrize("argv, says", [
    (["--duration", "0.0001"], "error: --duration: duration must be at least one control cycle, 0.001 s "
                               "(the DBC's SENS_FRONT cycle time), got 0.0001 s"),
    (["--duration", "0"], "error: --duration: duration must be > 0 s, got 0.0"),
    (["--ecu-road-tau", "-1"], "error: --ecu-road-tau: ECU road_tau must be > 0 s, got -1.0"),
])
def test_a_bad_run_value_names_its_flag_and_unit(argv, says, capsys, nothing_runs, tmp_path):
    assert one_error_line(capsys, ["run", "--in-process", "--out", str(tmp_path / "o"), *argv]) == says


@pytest.mark.parametrize("text, says", [
    ("[run]\nduration = 0.0001\n", "run.duration: duration must be at least one control cycle, 0.001 s"),
    ("duration = -2\n", "duration: duration must be > 0 s, got -2.0"),
])
def test_a_bad_scenario_value_names_its_file_and_key(text, says, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        Scenario.load(path)
    assert str(info.value).startswith(f"{path}: {says}"), str(info.value)


def test_a_value_from_python_is_named_by_its_key():
    with pytest.raises(ScenarioError) as info:
        Scenario().with_values(duration=0.0002)
    assert str(info.value).startswith("<python>: run.duration: duration must be at least one control cycle")
    assert Scenario().with_values(duration=0.001).plant.duration == 0.001  # one cycle is a run


# --------------------------------------------------------------------------- 3. a DBC's problems at once
def test_a_dbc_lacking_three_things_names_all_three(tmp_path):
    dropped = ("SG_ FORCE_R ", "SG_ 512 FORCE_R", "SG_ ECU_OVERRUNS ", "SG_ 768 ECU_OVERRUNS",
               'BA_ "GenMsgCycleTime" BO_ 768')
    text = (ROOT / "dbc" / PACKAGED_DBC).read_text().splitlines()
    path = tmp_path / "three.dbc"
    path.write_text("\n".join(line for line in text if not any(d in line for d in dropped)) + "\n")
    with pytest.raises(DbcError) as info:
        Contract.load(path)
    assert str(info.value) == (
        f"DBC {path}: 3 problems: message ACT_CMD lacks signal(s) FORCE_R; "
        "message ECU_STATUS lacks signal(s) ECU_OVERRUNS; ECU_STATUS needs GenMsgCycleTime > 0 ms, got 0")


def test_very_many_problems_are_shortened():
    from hil_suspension.dbc.contract import _listed

    assert _listed([f"p{i}" for i in range(10)]) == "10 problems: p0; p1; p2; p3; p4; p5; and 4 more"
    assert _listed(["only"]) == "only"


# --------------------------------------------------------------------------- 4. no SocketCAN: short
def test_the_no_socketcan_reason_is_short_and_keeps_the_fix(monkeypatch):
    import errno
    import socket

    def no_af_can(*args):
        raise OSError(errno.EAFNOSUPPORT, "Address family not supported by protocol")

    monkeypatch.setattr(socket, "socket", no_af_can)
    ok, why = bus_mod.socketcan_available("vcan9")
    assert not ok and why == "no SocketCAN (AF_CAN: not in this kernel) for 'vcan9'; use hil vm or --interface virtual"
    assert len(why) <= 100


# --------------------------------------------------------------------------- 5. a closed stdout
def _many_ids_log(path: Path) -> Path:
    """A candump -L log of 2000 IDs: hil jitter prints a row each, far more than a pipe holds."""
    path.write_text("".join(f"({k * 0.01 + i * 1e-6:.6f}) vcan0 {i:03X}#00\n" for k in range(3) for i in range(1, 2001)))
    return path


def test_a_reader_that_goes_away_ends_the_command_quietly(tmp_path):
    proc = subprocess.Popen([str(HIL), "jitter", str(_many_ids_log(tmp_path / "many.log"))],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = proc.stdout.readline()  # as head -1 does: one line, then the reader is gone
    proc.stdout.close()
    err = proc.stderr.read().decode()
    status = proc.wait(timeout=120)
    assert first.startswith(b"hil jitter ")
    assert err == "" and status == BROKEN_PIPE_STATUS == 141, (status, err)


def test_a_broken_pipe_that_is_not_stdout_stays_an_error(capsys, monkeypatch):
    from hil_suspension.cli import keys

    def broken(args):
        raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr(keys, "main", broken)
    assert one_error_line(capsys, ["keys", "new", "x"]) == "error: [Errno 32] Broken pipe"


# --------------------------------------------------------------------------- 7. hil vm
def test_hil_vm_help_names_the_extra_and_bad_sizes_are_one_line(capsys):
    out = subprocess.run([str(HIL), "vm", "--help"], capture_output=True, text=True, check=True).stdout
    assert "pip install -e '.[vm]'" in out and "pip install 'hil-suspension[vm]'" in out
    assert one_error_line(capsys, ["vm", "--cpus", "0", "--", "true"]) == "error: --cpus must be a whole number >= 1, got 0"
    assert one_error_line(capsys, ["vm", "--memory", "2GB", "--", "true"]).startswith(
        "error: --memory must be a size such as 2G or 512M")
    vm.check_vm_size(2, "512M")  # the ordinary sizes pass


def test_hil_keys_and_vcan_errors_are_one_line_with_the_cause(capsys, tmp_path):
    key = tmp_path / "k"
    key.write_text("x")
    assert one_error_line(capsys, ["keys", "new", str(key)]) == \
        f"error: key file {key} already exists; refusing to overwrite it"
    assert one_error_line(capsys, ["vcan", "sideways"]).startswith("error: hil vcan: argument action: invalid choice")


# --------------------------------------------------------------------------- 8. the node command lines
@pytest.mark.parametrize("argv, says", [
    (["plant", "--duration", "0"], "error: hil plant: --duration: duration must be > 0 s, got 0.0"),
    (["plant", "--speed", "-1"], "error: hil plant: --speed: speed must be > 0 m/s, got -1.0"),
    (["ecu", "--road-tau", "-1"], "error: hil ecu: --road-tau: ECU road_tau must be > 0 s, got -1.0"),
    (["ecu", "--gain", "c_grd=2"],
     "error: hil ecu: control law 'skyhook' has no gain 'c_grd'; its gains: c_sky, semi_active, f_max"),
    (["plant", "--bogus"], "error: hil plant: unrecognized arguments: --bogus (see hil plant --help)"),
    (["plant", "--duration", "0.0001", "-i", "virtual", "--dbc", str(ROOT / "dbc" / "suspension-plain.dbc")],
     "error: hil plant: --duration: duration must be at least one control cycle, 0.001 s (the DBC's SENS_FRONT "
     "cycle time), got 0.0001 s"),
])
def test_a_bad_node_flag_is_one_line_naming_it(argv, says, capsys):
    assert one_error_line(capsys, argv) == says
