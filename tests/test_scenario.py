"""Scenario files: every ``hil run`` flag is a key, sections map onto flags, errors name the key."""

from __future__ import annotations

import argparse
import json
import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from hil_suspension.bench.scenario import (KEYS, RUNNER_SET, SECTIONS, Scenario, ScenarioError, add_run_arguments,
                                           all_fields, command_line, field_targets, given_values, keys, run_flags,
                                           shipped, shipped_dir)
from hil_suspension.cli import build_parser, main
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.plant.config import PlantConfig, vehicle_params
from hil_suspension.plant.params import HALF_CARS, ParameterError
from hil_suspension.sim.paper import PAPER_HALF_CAR_C_GRD, cases

pytestmark = pytest.mark.timeout(60)


def toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return json.dumps(value)  # a TOML basic string for plain text


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def run_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(exit_on_error=False)
    add_run_arguments(p)
    return p


def given(argv: list[str]) -> dict:
    """The scenario values ``hil run ARGV`` sets, typed."""
    return given_values(run_parser().parse_args(argv))


#: a valid value of each repeatable or free-text option, as a TOML key takes it
SAMPLES = {"gain": ["c_sky=3000"], "param": ["ms=1300"], "fault": ["silent@1"], "law": "groundhook",
           "road": "iso:C", "interface": "virtual", "channel": "x", "cpu": "0", "dbc": "my.dbc", "out": "runs/x",
           "key": "my.key",  # a path: a run needs the file (mode 0600), a Scenario only stores the path
           "dtc_memory": "ecu-1.dtc.json",  # a path: the ECU's fault memory file
           "ecu_road_adapt_every": 1024}  # updates per adaptation window (0 or at least 64)


def sample_for(action: argparse.Action):
    """A value for ``action`` as a TOML key takes it, and its command-line equivalent."""
    opt = max(action.option_strings, key=len)
    if isinstance(action, argparse._StoreTrueAction):
        return True, [opt]
    if isinstance(action, argparse.BooleanOptionalAction):  # on by default: the sample is its --no- form
        return False, [next(o for o in action.option_strings if o.startswith("--no-"))]
    if action.choices:
        choice = sorted(action.choices)[-1]
        return choice, [f"{opt}={choice}"]
    if action.dest in SAMPLES:
        value = SAMPLES[action.dest]
        return value, [f"{opt}={v}" for v in (value if isinstance(value, list) else [value])]
    for candidate in (7, 1.5):
        try:
            Scenario(given([f"{opt}={candidate}"]))
        except (argparse.ArgumentError, ScenarioError):
            continue
        return candidate, [f"{opt}={candidate}"]
    raise AssertionError(f"no sample value accepted by {opt}")


def run_actions() -> list[argparse.Action]:
    return [a for a in run_parser()._actions if a.option_strings and a.dest != "help"]


def test_every_configuration_field_has_a_key_and_every_key_a_flag():
    # a field added to PlantConfig, EcuConfig, RunSettings or RtConfig without a key fails here
    assert all_fields() - set(RUNNER_SET) == field_targets()
    dests = {a.dest for a in run_actions()}
    assert {k.dest for k in KEYS} == dests
    assert set(run_flags()) == dests


def test_every_hil_run_flag_is_a_scenario_key(tmp_path):
    actions = run_actions()
    cli = build_parser()
    assert {"speed", "gain", "param", "body_noise", "ecu_road_tau", "height", "in_process", "out"} <= {
        a.dest for a in actions}
    for action in actions:
        value, argv = sample_for(action)
        path = write(tmp_path, f"{action.dest} = {toml_value(value)}\n")
        got = Scenario.from_file(path).values
        expected = given(argv)
        assert got == expected, f"{action.option_strings}: scenario key {action.dest!r} gave {got}, flag {expected}"
        # and ``hil run FILE`` (no flags) runs with the file's value
        args = cli.parse_args(["run", str(path)])
        assert command_line(args.scenario, args).values == expected, action.option_strings


def test_section_keys_map_onto_flags(tmp_path):
    path = write(tmp_path, """
name = "all sections"
description = "one of each"
[vehicle]
variant = "normal"
ms = 1300
inertia = 1800.5
[law]
name = "groundhook"
gains = { c_grd = 4000, semi_active = 1 }
[road]
spec = "iso:C"
speed = 15
seed = 4
[sensors]
body_noise = 2e-4
wheel_noise = 5e-4
bias_mg = -1.5
seed = 9
height = true
[ecu]
body_noise = 3e-4
wheel_noise = 6e-4
road_std = 0.02
road_tau = 0.5
[actuator]
force_limit = 2500
tau = 0.004
[bus]
interface = "virtual"
channel = "x"
bitrate = 500000
in_process = true
[run]
mode = "realtime"
duration = 2
out = "runs/a"
json = true
""")
    s = Scenario.from_file(path)
    assert s.name == "all sections" and s.description == "one of each"
    assert s.values == {
        "variant": "normal", "param": {"ms": 1300.0, "inertia": 1800.5},
        "law": "groundhook", "gain": {"c_grd": 4000.0, "semi_active": 1.0},
        "road": "iso:C", "speed": 15.0, "seed": 4,
        "body_noise": 2e-4, "wheel_noise": 5e-4, "bias_mg": -1.5, "sensor_seed": 9, "height": True,
        "ecu_body_noise": 3e-4, "ecu_wheel_noise": 6e-4, "ecu_road_std": 0.02, "ecu_road_tau": 0.5,
        "force_limit": 2500.0, "actuator_tau": 0.004,
        "interface": "virtual", "channel": "x", "bitrate": 500000, "in_process": True,
        "mode": "realtime", "duration": 2.0, "out": "runs/a", "json": True,
    }
    assert isinstance(s.values["speed"], float) and isinstance(s.values["seed"], int)
    # and the configurations they make
    assert (s.plant.variant, s.plant.params, s.plant.sensor_seed, s.plant.mode) == (
        "normal", {"ms": 1300.0, "inertia": 1800.5}, 9, "realtime")
    assert (s.ecu.law, s.ecu.gains, s.ecu.road_tau, s.ecu.mode) == ("groundhook", {"c_grd": 4000.0, "semi_active": 1.0},
                                                                  0.5, "realtime")
    assert (s.run.interface, s.run.in_process, s.run.out) == ("virtual", True, "runs/a")


def test_bus_key_and_no_secoc_reach_both_nodes_and_the_run(tmp_path):
    # the SecOC key file: one key for both nodes; only the path is stored (a run checks the file)
    s = Scenario.from_file(write(tmp_path, '[bus]\nkey = "keys/bench.key"\nno_secoc = true\n'))
    assert s.values == {"key": "keys/bench.key", "no_secoc": True}
    assert (s.plant.secoc_key, s.ecu.secoc_key, s.run.no_secoc) == ("keys/bench.key", "keys/bench.key", True)
    plain = Scenario.from_file(write(tmp_path, 'name = "n"\n'))
    assert plain.run.no_secoc is False and plain.plant.secoc_key is None and plain.ecu.secoc_key is None


def test_every_section_key_names_an_existing_flag():
    dests = {a.dest for a in run_actions()}
    assert {d for k, d in keys().items() if "." in k} <= dests
    assert {k.partition(".")[0] for k in keys() if "." in k} == set(SECTIONS)


def test_unknown_keys_are_all_named(tmp_path):
    path = write(tmp_path, 'speeed = 3\n[law]\nname = "skyhook"\ngainz = 1\n[vehicle]\nmass = 3\n[wheels]\nx = 1\n')
    with pytest.raises(ScenarioError) as err:
        Scenario.from_file(path)
    msg = str(err.value)
    for key in ("'speeed'", "'law.gainz'", "'vehicle.mass'", "'wheels'"):
        assert key in msg
    assert "\n" not in msg and str(path) in msg
    assert "'ms'" in msg  # [vehicle] lists the HalfCarParams fields


@pytest.mark.parametrize("text, where, what", [
    ('mode = "fast"', "mode", "must be one of"),
    ('[road]\nspeed = "fast"', "road.speed", "must be a number"),
    ("speed = true", "speed", "must be a number"),
    ("[sensors]\nheight = 1", "sensors.height", "true or false"),
    ('[law]\ngains = { c = [1] }', "law.gains c", "must be a number"),
    ("[bus]\nbitrate = -5", "bitrate", "must be >= 1"),
    ('[vehicle]\nms = "heavy"', "vehicle.ms", "must be a number"),
    ("[ecu]\nroad_tau = -1", "road_tau", "must be > 0 s"),
    ("[vehicle]\nms = inf", "ms", "finite number"),
])
def test_bad_values_say_which_key(tmp_path, text, where, what):
    with pytest.raises(ScenarioError, match=what) as err:
        Scenario.from_file(write(tmp_path, text + "\n"))
    assert where in str(err.value)


def test_one_option_set_twice_is_an_error(tmp_path):
    with pytest.raises(ScenarioError, match=r"speed and road.speed set the same option"):
        Scenario.from_file(write(tmp_path, "speed = 3\n[road]\nspeed = 4\n"))


def test_bad_toml_and_missing_scenario_are_one_line_errors(tmp_path):
    with pytest.raises(ScenarioError, match="not valid TOML"):
        Scenario.from_file(write(tmp_path, "speed = [\n"))
    with pytest.raises(ScenarioError, match=r"no shipped scenario of that name; shipped: \['paper-"):
        Scenario.load("no-such-scenario")
    with pytest.raises(ScenarioError, match="no scenario file"):
        Scenario.load(tmp_path / "missing.toml")


def test_shipped_scenarios_are_the_papers_half_car_cases():
    half = [c for c in cases(5000.0, 5000.0, 2500.0)["half"] if c.gains.get("c_grd") != PAPER_HALF_CAR_C_GRD]
    for case in half:
        name = f"paper-{case.name.replace('_', '-')}"
        s = Scenario.load(name)
        assert s.name == name
        assert s.values["variant"] == case.variant and s.values["law"] == case.law
        assert s.ecu.gains == case.gains
        assert (s.values["road"], s.values["speed"], s.values["duration"], s.values["mode"]) == \
            ("paper", 20.0, 30.0, "lockstep")
    assert {f"paper-{c.name.replace('_', '-')}" for c in half} <= set(shipped())
    for name in shipped():  # every shipped file reads
        Scenario.load(name)
    # the wheel carries them (package data)
    assert (shipped_dir() / "paper-iwm-groundhook.toml").is_file()


def test_command_line_overrides_the_file_and_repeatable_options_add(tmp_path):
    path = write(tmp_path, 'speed = 15.0\nlaw = "groundhook"\ngain = ["c_grd=4000", "semi_active=1"]\n'
                           '[vehicle]\nms = 1300\n[sensors]\nseed = 5\n')
    args = build_parser().parse_args(["run", str(path), "--speed", "20", "--gain", "c_grd=3000", "--seed", "2"])
    s = command_line(args.scenario, args)
    assert s.plant.speed == 20.0  # given on the command line, even though it is the default value
    assert s.ecu.law == "groundhook" and s.plant.sensor_seed == 5 and s.plant.seed == 2
    assert s.ecu.gains == {"c_grd": 3000.0, "semi_active": 1.0}  # a later value of a name wins
    assert s.plant.params == {"ms": 1300.0}
    # everything else keeps the configurations' defaults
    plain = Scenario()
    assert (plain.plant, plain.run) == (PlantConfig(), s.run)
    assert plain.ecu == EcuConfig(nis_limit=200.0)  # hil run's NIS limit
    assert (plain.plant.duration, plain.plant.mode, plain.run.out) == (30.0, "lockstep", "out/run")


def test_to_argv_gives_the_same_values_back():
    s = Scenario.from_dict({"law": {"name": "groundhook", "gains": {"c_grd": 4000}}, "vehicle": {"ms": 1300},
                            "sensors": {"height": True, "bias_mg": -2.0}, "bus": {"in_process": True},
                            "realtime": {"cpu": "0-1"}, "faults": [{"kind": "drop", "start": 1, "percent": 30}],
                            "out": "a/b", "duration": 1.5})
    assert given(s.to_argv()) == s.values


def test_the_nodes_get_the_scenarios_values_as_objects():
    s = Scenario.from_dict({"sensors": {"body_noise": 2e-4, "wheel_noise": 5e-4, "seed": 9, "height": True},
                            "ecu": {"body_noise": 3e-4, "wheel_noise": 6e-4, "road_std": 0.02, "road_tau": 0.5},
                            "vehicle": {"ms": 1300, "lf": 1.2}, "law": {"gains": {"c_sky": 3000}}})
    assert (s.plant.body_noise, s.plant.wheel_noise, s.plant.sensor_seed, s.plant.height) == (2e-4, 5e-4, 9, True)
    assert s.plant.params == {"ms": 1300.0, "lf": 1.2}
    assert (s.ecu.body_density, s.ecu.wheel_density, s.ecu.road_std, s.ecu.road_tau) == (3e-4, 6e-4, 0.02, 0.5)
    assert s.ecu.gains == {"c_sky": 3000.0} and isinstance(s.ecu.gains["c_sky"], float)
    # without the keys: the ECU keeps its own assumptions, the plant its defaults
    plain = Scenario()
    assert (plain.ecu.body_density, plain.ecu.road_tau) == (EcuConfig().body_density, EcuConfig().road_tau)
    assert (plain.plant.body_noise, plain.plant.sensor_seed, plain.plant.height, plain.plant.params) == (
        PlantConfig().body_noise, 1, True, {})  # the ride height is sent by default (the ECU's velocity model)


def test_vehicle_params_replace_fields_of_the_variant():
    got = vehicle_params("iwm", {"ms": 1300, "inertia": 1800, "kt_r": 150000})
    assert got == replace(HALF_CARS["iwm"], ms=1300.0, inertia=1800.0, kt_r=150000.0)
    assert vehicle_params("normal", None) == HALF_CARS["normal"]
    with pytest.raises(ParameterError, match=r"not a HalfCarParams field; choose from \['ms'"):
        vehicle_params("iwm", {"mass": 3})
    with pytest.raises(ParameterError, match="must be a number"):
        vehicle_params("iwm", {"ms": "heavy"})
    with pytest.raises(ParameterError, match="must be > 0"):
        vehicle_params("iwm", {"ms": -1})
    with pytest.raises(ParameterError, match="finite"):
        vehicle_params("iwm", {"ms": float("inf")})


def test_faults_map_onto_the_fault_option(tmp_path):
    from hil_suspension.plant import faults

    path = write(tmp_path, '[[faults]]\nkind = "drop"\nstart = 2.0\nduration = 0.5\npercent = 30\naxle = "rear"\n'
                           '[[faults]]\nkind = "silent"\nstart = 1.0\n')
    got = list(Scenario.from_file(path).plant.faults)
    assert got == [faults.fault_from_mapping({"kind": "drop", "start": 2.0, "duration": 0.5, "percent": 30,
                                              "axle": "rear"}),
                   faults.fault_from_mapping({"kind": "silent", "start": 1.0})]
    with pytest.raises(ScenarioError, match=r"unknown fault kind 'no-such-fault'"):
        Scenario.from_dict({"faults": [{"kind": "silent", "start": 1.0}, {"kind": "no-such-fault", "start": 1.0}]})
    with pytest.raises(ScenarioError, match="array of tables"):
        Scenario.from_dict({"faults": {"kind": "silent"}})


def test_a_range_fault_is_judged_against_the_dbc_when_the_scenario_is_built(tmp_path):
    """Before any node starts (an ECU would count an operation cycle in its fault memory)."""
    path = write(tmp_path, '[[faults]]\nkind = "range"\nstart = 0.1\nvalue = 5\n')
    with pytest.raises(ScenarioError, match=r"faults: fault range: value 5 m/s\^2 is inside BODY_ACC_F's DBC range"):
        Scenario.from_file(path)
    assert Scenario.from_dict({"faults": [{"kind": "range", "start": 0.1}]}).plant.faults[0].kind == "range"


def test_hil_run_runs_a_scenario_file(tmp_path, capsys):
    path = write(tmp_path, '[law]\nname = "groundhook"\ngains = { c_grd = 4000 }\n'
                           '[road]\nspeed = 15.0\n[vehicle]\nvariant = "normal"\nms = 1250\n')
    out = tmp_path / "out"
    assert main(["run", str(path), "--in-process", "--duration", "0.5", "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep == json.loads((out / "report.json").read_text())
    s = rep["scenario"]
    assert s["law"]["law"] == "groundhook" and s["law"]["c_grd"] == 4000.0
    assert s["vehicle"] == "normal" and s["vehicle_params"] == {"ms": 1250.0} and s["duration_s"] == 0.5
    assert "15 m/s" in s["road"]


def test_hil_run_bad_scenario_is_one_error_line(tmp_path, capsys):
    path = write(tmp_path, "speeed = 3\n")
    assert main(["run", str(path), "--in-process", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "'speeed'" in err[0]
    assert not (tmp_path / "run.log").exists()


def test_shipped_scenario_by_name_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", "paper-iwm-skyhook", "--in-process", "--duration", "0.3", "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["scenario"]["law"] == {"law": "skyhook", "c_sky": 2500.0, "semi_active": False, "f_max": None}


def test_the_readme_scenario_reads():
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = text.split("```toml\n", 1)[1].split("```", 1)[0]
    s = Scenario.from_dict(tomllib.loads(block), source="README")
    assert s.values["param"] == {"ms": 1300.0} and s.values["gain"] == {"c_grd": 4000.0}
    assert s.values["bias_mg"] == 2.0 and s.values["road"] == "iso:C"
