"""A scenario: what ``hil run`` runs, as one typed, checked object.

A :class:`Scenario` is the plant's :class:`~hil_suspension.plant.config.PlantConfig`, the
ECU's :class:`~hil_suspension.ecu.config.EcuConfig` and the run's own :class:`RunSettings`
(bus, output), built from the values a user set. Every default is the configuration
dataclasses' own and every value is checked by their constructors, so a bad value (a flag, a
TOML key, a Python keyword) is one error naming it. A TOML file sets them by key::

    name = "paper-iwm-groundhook"          # name and description: for people
    mode = "lockstep"                       # any key also works at the top level by its flag's name
    duration = 30.0

    [vehicle]                               # variant, then HalfCarParams fields (--param)
    variant = "iwm"
    ms = 1200.0

    [law]                                   # --law and its gains (--gain), floats to the law
    name = "groundhook"
    gains = { c_grd = 5000.0 }

    [road]                                  # spec, speed, seed
    [sensors]                               # the plant's truth: body_noise, wheel_noise, bias_mg, seed, height
    [ecu]                                   # the ECU's assumptions and supervision: body_noise, road_tau, ...
    [actuator]                              # force_limit, tau, command_timeout
    [bus]                                   # interface, channel, bitrate, emulate_bitrate, in_process, dbc
    [realtime]                              # priority, cpu, mlock
    [run]                                   # mode, duration, settle, out, json, lockstep_timeout

    [[faults]]                              # each table -> one --fault (plant.faults)
    kind = "drop"

:data:`KEYS` is the one table from keys to configuration fields; ``hil run``'s flags are
generated from it (:func:`add_run_arguments`). Options given on the command line override
the file; repeatable ones (``--gain``, ``--param``, ``--fault``) add to the file's, and for
``NAME=VALUE`` options the later value of a name wins. Relative paths are relative to the
working directory, as on the command line.
"""

from __future__ import annotations

import argparse
import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from hil_suspension.dbc.errors import HilError
from hil_suspension.dbc.values import ConfigError, check_int
from hil_suspension.ecu.config import EcuConfig
from hil_suspension.plant.config import PlantConfig, as_fault, settle_error
from hil_suspension.plant.faults import Fault
from hil_suspension.plant.params import HalfCarParams
from hil_suspension.runtime.bus import add_bus_arguments
from hil_suspension.runtime.options import add_options, convert, option, options_of
from hil_suspension.runtime.rt import RtConfig, add_rt_arguments, parse_cpus

#: the ECU's innovation (NIS) limit in hil run: above the largest two-cycle NIS of clean runs (see README)
HIL_NIS_LIMIT = 200.0

#: keys that describe a scenario and set no option
META_KEYS = ("name", "description")


class ScenarioError(HilError, ValueError):
    """A scenario file or mapping that cannot be read or has unknown or bad keys."""


@dataclass(frozen=True)
class RunSettings:
    """How ``hil run`` runs a scenario: the bus and where the results go."""

    interface: str | None = option(None, flag=None, kind="str", help="python-can interface (default socketcan)")
    channel: str | None = option(None, flag=None, kind="str", help="CAN channel (default vcan0)")
    bitrate: int | None = option(None, flag=None, kind="int", help="bit rate, bit/s")
    emulate_bitrate: int | None = option(None, flag=None, kind="int", help="emulated bit rate, bit/s")
    in_process: bool = option(False, flag="--in-process", kind="bool", help="both nodes in this process (threads)")
    out: str = option("out/run", flag="--out", kind="path", help="folder for the log and results")
    json: bool = option(False, flag="--json", kind="bool", help="print the report as JSON")
    no_secoc: bool = option(False, flag="--no-secoc", kind="bool",
                            help="run the plain contract (classical CAN, E2E only): no SecOC, no key")

    def __post_init__(self) -> None:
        for name in ("bitrate", "emulate_bitrate"):
            if getattr(self, name) is not None:
                check_int(getattr(self, name), name, low=1)


@dataclass(frozen=True)
class Key:
    """One scenario key: its section (``''``: top level only), the fields it sets and its flag."""

    section: str
    name: str
    targets: tuple[str, ...]  # "plant.road", "ecu.gains", "run.out", "rt.priority"
    dest: str  # the hil run flag's destination, also the key's name at the top level
    flag: str | None = None  # None: the target field's own flag; "" : no flag of this table's making

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}" if self.section else self.name


def _k(section: str, name: str, targets: str, dest: str, flag: str | None = None) -> Key:
    return Key(section, name, tuple(targets.split()), dest, flag)


#: every scenario key and the configuration fields it sets
KEYS: tuple[Key, ...] = (
    _k("vehicle", "variant", "plant.variant", "variant"),
    _k("vehicle", "params", "plant.params", "param"),  # also each HalfCarParams field by name in [vehicle]
    _k("law", "name", "ecu.law", "law"),
    _k("law", "gains", "ecu.gains", "gain"),
    _k("road", "spec", "plant.road", "road"),
    _k("road", "speed", "plant.speed", "speed"),
    _k("road", "seed", "plant.seed", "seed"),
    _k("sensors", "body_noise", "plant.body_noise", "body_noise"),
    _k("sensors", "wheel_noise", "plant.wheel_noise", "wheel_noise"),
    _k("sensors", "bias_mg", "plant.bias_mg", "bias_mg"),
    _k("sensors", "seed", "plant.sensor_seed", "sensor_seed"),
    _k("sensors", "height", "plant.height", "height"),
    _k("ecu", "body_noise", "ecu.body_density", "ecu_body_noise", "--ecu-body-noise"),
    _k("ecu", "wheel_noise", "ecu.wheel_density", "ecu_wheel_noise", "--ecu-wheel-noise"),
    _k("ecu", "road_model", "ecu.road_model", "ecu_road_model", "--ecu-road-model"),
    _k("ecu", "road_std", "ecu.road_std", "ecu_road_std", "--ecu-road-std"),
    _k("ecu", "road_tau", "ecu.road_tau", "ecu_road_tau", "--ecu-road-tau"),
    _k("ecu", "road_adapt_every", "ecu.road_adapt_every", "ecu_road_adapt_every", "--ecu-road-adapt-every"),
    _k("ecu", "road_adapt_band", "ecu.road_adapt_band", "ecu_road_adapt_band", "--ecu-road-adapt-band"),
    _k("ecu", "model_psd", "ecu.model_psd", "ecu_model_psd", "--ecu-model-psd"),
    _k("ecu", "height_timeout", "ecu.height_timeout", "ecu_height_timeout", "--ecu-height-timeout"),
    _k("ecu", "fade", "ecu.fade", "ecu_fade", "--ecu-fade"),
    _k("ecu", "timeout_cycles", "ecu.timeout_cycles", "ecu_timeout_cycles", "--ecu-timeout-cycles"),
    _k("ecu", "recover_cycles", "ecu.recover_cycles", "ecu_recover_cycles", "--ecu-recover-cycles"),
    _k("ecu", "stuck_count", "ecu.stuck_count", "ecu_stuck_count", "--ecu-stuck-count"),
    _k("ecu", "nis_limit", "ecu.nis_limit", "ecu_nis_limit", "--ecu-nis-limit"),
    _k("ecu", "nis_cycles", "ecu.nis_cycles", "ecu_nis_cycles", "--ecu-nis-cycles"),
    _k("ecu", "capacity", "ecu.capacity", "ecu_capacity", "--ecu-capacity"),
    _k("ecu", "dtc_memory", "ecu.dtc_memory", "dtc_memory"),
    _k("actuator", "force_limit", "plant.force_limit", "force_limit"),
    _k("actuator", "tau", "plant.actuator_tau", "actuator_tau"),
    _k("actuator", "command_timeout", "plant.command_timeout", "command_timeout"),
    _k("faults", "", "plant.faults", "fault"),  # [[faults]] tables, or --fault texts
    _k("", "fault_seed", "plant.fault_seed", "fault_seed"),
    _k("bus", "interface", "run.interface", "interface", ""),
    _k("bus", "channel", "run.channel", "channel", ""),
    _k("bus", "bitrate", "run.bitrate", "bitrate", ""),
    _k("bus", "emulate_bitrate", "run.emulate_bitrate", "emulate_bitrate", ""),
    _k("bus", "in_process", "run.in_process", "in_process"),
    _k("bus", "dbc", "plant.dbc ecu.dbc", "dbc"),
    _k("bus", "key", "plant.secoc_key ecu.secoc_key", "key"),
    _k("bus", "no_secoc", "run.no_secoc", "no_secoc"),
    _k("realtime", "priority", "rt.priority", "rt_priority", ""),
    _k("realtime", "cpu", "rt.cpus", "cpu", ""),
    _k("realtime", "mlock", "rt.mlock", "mlock", ""),
    _k("run", "mode", "plant.mode ecu.mode", "mode"),
    _k("run", "duration", "plant.duration", "duration"),
    _k("run", "settle", "plant.settle", "settle"),  # the start left out of the metrics (plant.config)
    _k("run", "lockstep_timeout", "plant.lockstep_timeout", "lockstep_timeout"),
    _k("run", "out", "run.out", "out"),
    _k("run", "json", "run.json", "json"),
)

#: fields no key sets: the runner puts each node's results in the run's folder
RUNNER_SET = ("plant.result", "ecu.result")

#: the defaults of a scenario: the nodes' own, with hil run's NIS limit on
BASE = {"plant": PlantConfig(), "ecu": EcuConfig(nis_limit=HIL_NIS_LIMIT), "run": RunSettings()}

_PARTS = {"plant": PlantConfig, "ecu": EcuConfig, "run": RunSettings}
_BY_DEST = {k.dest: k for k in KEYS}
_BY_KEY = {k.key: k for k in KEYS}
SECTIONS = sorted({k.section for k in KEYS if k.section and k.section != "faults"})
_REPEATABLE = ("gain", "param", "fault")


def _vehicle_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(HalfCarParams)]


def _target_field(target: str) -> dataclasses.Field | None:
    part, name = target.split(".")
    if part == "rt":
        return None
    return options_of(_PARTS[part])[name]


def _convert(key: Key, value: Any, where: str) -> Any:
    """``value`` of ``key`` typed as its field holds it (range checks come with construction)."""
    try:
        return _typed(key, value, where)
    except (HilError, ValueError) as exc:
        raise ScenarioError(str(exc)) from None


def _typed(key: Key, value: Any, where: str) -> Any:
    target = key.targets[0]
    if target == "rt.priority":
        return None if value is None else check_int(value, where, low=1, high=99)
    if target == "rt.cpus":
        if isinstance(value, (set, frozenset)):
            return frozenset(value)
        return parse_cpus(str(value))
    if target == "rt.mlock":
        return convert(options_of(RunSettings)["json"], value, where)  # a bool, checked as one
    f = _target_field(target)
    assert f is not None
    typed = convert(f, value, where)
    if target == "plant.faults":
        return tuple(as_fault(item) for item in typed)
    return typed


def read_toml(path: Path, error: type[HilError]) -> dict[str, Any]:
    """A TOML file's table, or one ``error`` naming the file (not valid TOML, or cannot be read)."""
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise error(f"{path}: {exc.strerror or exc}") from None


def shipped_dir() -> Path:
    """The folder of the scenarios shipped with the package."""
    return Path(str(resources.files("hil_suspension.bench.scenarios")))


def shipped() -> list[str]:
    """Names of the shipped scenarios (``hil run NAME``)."""
    return sorted(p.stem for p in shipped_dir().glob("*.toml"))


def keys() -> dict[str, str]:
    """Every scenario key (``'speed'``, ``'road.speed'``, ...) and the hil run flag destination it sets."""
    out = {k.dest: k.dest for k in KEYS}
    out.update({k.key: k.dest for k in KEYS if k.section and k.name not in ("", "params")})
    return out


@dataclass(frozen=True)
class Scenario:
    """The values a user set (by flag destination, typed), and the configurations they make.

    >>> s = Scenario.from_dict({"law": {"name": "groundhook", "gains": {"c_grd": 5000}}, "road": {"speed": 15}})
    >>> s.values
    {'law': 'groundhook', 'gain': {'c_grd': 5000.0}, 'speed': 15.0}
    >>> s.ecu.gains, s.plant.speed, s.plant.road
    ({'c_grd': 5000.0}, 15.0, 'paper')
    """

    values: dict[str, Any] = field(default_factory=dict)
    source: str = "<defaults>"
    name: str | None = None
    description: str | None = None
    #: where each value was set, by flag destination, as an error names it: ``'--duration'``,
    #: ``'s.toml: run.duration'``; a value without one is named by its key after :attr:`source`
    origins: Mapping[str, str] = field(default_factory=dict, repr=False, compare=False)
    plant: PlantConfig = field(init=False, repr=False, compare=False)
    ecu: EcuConfig = field(init=False, repr=False, compare=False)
    run: RunSettings = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        changes: dict[str, dict[str, Any]] = {"plant": {}, "ecu": {}, "run": {}, "rt": {}}
        for dest, value in self.values.items():
            if dest not in _BY_DEST:
                raise ScenarioError(f"{self.source}: unknown option {dest!r}")
            for target in _BY_DEST[dest].targets:
                part, name = target.split(".")
                changes[part][name] = value
        self._check_each()
        self._check_settle(changes["plant"])
        if changes["rt"]:
            rt = dataclasses.replace(RtConfig(), **changes["rt"])
            changes["plant"]["rt"] = changes["ecu"]["rt"] = rt
        try:
            for part in ("plant", "ecu", "run"):
                object.__setattr__(self, part, dataclasses.replace(BASE[part], **changes[part]))
        except (HilError, ValueError, TypeError) as exc:
            # several values together (a law and its gains): the command line alone needs no name
            where = "" if self.source == "the command line" else f"{self.source}: "
            raise ScenarioError(f"{where}{exc}") from None
        self._check_duration()
        self._check_faults()

    def origin(self, dest: str) -> str:
        """Where the value of ``dest`` was set, as an error names it (``--duration``, ``s.toml: run.duration``)."""
        return self.origins.get(dest) or f"{self.source}: {_BY_DEST[dest].key if dest in _BY_DEST else dest}"

    def _check_each(self) -> None:
        """Each value alone by its field's own check, so that an error names the flag or key that set it."""
        for dest, value in self.values.items():
            for target in _BY_DEST[dest].targets:
                part, name = target.split(".")
                check = getattr(_PARTS.get(part), "CHECKS", {}).get(name)
                try:
                    if check is not None:
                        check(value, getattr(_PARTS[part], "LABELS", {}).get(name, name))
                except (HilError, ValueError) as exc:
                    raise ScenarioError(f"{self.origin(dest)}: {exc}") from None

    def _check_settle(self, plant: Mapping[str, Any]) -> None:
        """A settle time given must be shorter than the duration: one error naming where it was set."""
        settle = plant.get("settle")
        duration = plant.get("duration", BASE["plant"].duration)
        if settle is None or settle < duration:
            return
        given = f", {self.origin('duration')}" if "duration" in self.values else ""
        raise ScenarioError(settle_error(settle, duration, f"{self.origin('settle')}: settle", given))

    def _check_duration(self) -> None:
        """A run of at least one control cycle: the DBC's step (its metrics need one sample)."""
        from hil_suspension.dbc.errors import DbcError
        from hil_suspension.sim.offline import contract_dt

        try:
            step = contract_dt(self.plant.dbc)
        except DbcError:
            return  # the run says what is wrong with the DBC, naming it
        if round(self.plant.duration / step) < 1:
            raise ScenarioError(f"{self.origin('duration')}: duration must be at least one control cycle, "
                                f"{step:g} s (the DBC's SENS_FRONT cycle time), got {self.plant.duration:g} s")

    def _check_faults(self) -> None:
        """A fault that needs the contract to be judged (``range``: its value against the DBC signal's
        range and field) is checked here, before any node starts (an ECU that powered up on its fault
        memory would count an operation cycle for a run that never ran)."""
        if not any(f.kind == "range" for f in self.plant.faults):
            return
        from hil_suspension.dbc import Codec, Contract
        from hil_suspension.dbc.errors import DbcError
        from hil_suspension.plant.faults import FaultSchedule

        try:
            contract = Contract.load(self.plant.dbc)
        except DbcError:
            return  # the run says what is wrong with the DBC, naming it
        try:
            FaultSchedule(self.plant.faults, contract.cycle_time_s("SENS_FRONT"), Codec(contract).encode,
                          contract=contract)
        except HilError as exc:
            raise ScenarioError(f"{self.origin('fault')}: {exc}") from None

    # ------------------------------------------------------------------ reading
    @classmethod
    def load(cls, name_or_path: str | Path) -> Scenario:
        """A scenario file, or a shipped scenario by name (``paper-iwm-groundhook``)."""
        path = Path(name_or_path)
        if path.is_file():
            return cls.from_file(path)
        text = str(name_or_path)
        if path.suffix != ".toml" and "/" not in text and (shipped_dir() / f"{text}.toml").is_file():
            return cls.from_file(shipped_dir() / f"{text}.toml")
        raise ScenarioError(f"no scenario file {text!r} and no shipped scenario of that name; shipped: {shipped()}")

    @classmethod
    def from_file(cls, path: str | Path) -> Scenario:
        path = Path(path)
        return cls.from_dict(read_toml(path, ScenarioError), source=str(path))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
        """Read the keys of a scenario (the parsed TOML, or the same as a dict)."""
        values, meta, origins = _read_keys(data, source)
        return cls(values, source, meta.get("name"), meta.get("description"), origins)

    # ------------------------------------------------------------------ combining
    def updated(self, values: Mapping[str, Any], source: str, origins: Mapping[str, str] | None = None) -> Scenario:
        """This scenario with typed ``values`` on top (repeatable options add up); checked as a whole.

        ``origins``: where each of ``values`` was set (see :attr:`origins`); default its key after ``source``."""
        merged = dict(self.values)
        where = dict(self.origins)
        for dest, value in values.items():
            merged[dest] = _add(dest, merged.get(dest), value) if dest in _REPEATABLE else value
            where[dest] = (origins or {}).get(dest) or f"{source}: {_BY_DEST[dest].key if dest in _BY_DEST else dest}"
        joined = source if self.source == "<defaults>" else f"{self.source} + {source}"
        return Scenario(merged, joined, self.name, self.description, where)

    def merged(self, over: Scenario) -> Scenario:
        """This scenario with ``over``'s values on top (repeatable options add up)."""
        out = self.updated(over.values, over.source, over.origins)
        return dataclasses.replace(out, name=over.name or self.name, description=over.description or self.description)

    def with_keys(self, source: str = "keyword arguments", **data: Any) -> Scenario:
        """This scenario with the keys of a scenario file on top (``duration=2.0``, ``law={...}``)."""
        values, _, origins = _read_keys(data, source)
        return self.updated(values, source, origins)

    def with_values(self, source: str = "<python>", **values: Any) -> Scenario:
        """This scenario with values set by flag destination (``out=...``, ``in_process=True``)."""
        return self.updated({d: _convert(_BY_DEST[d], v, d) if d in _BY_DEST else v for d, v in values.items()}, source)

    def to_argv(self) -> list[str]:
        """``hil run`` options that set the same values (``hil vm -- hil run ...``)."""
        argv: list[str] = []
        flags = run_flags()
        for dest, value in self.values.items():
            flag = flags[dest]
            if isinstance(value, bool):
                argv += [flag] if value else []
            elif isinstance(value, Mapping):
                argv += [f"{flag}={k}={v!r}" for k, v in value.items()]
            elif isinstance(value, tuple):
                argv += [f"{flag}={f.to_text() if isinstance(f, Fault) else f}" for f in value]
            elif isinstance(value, frozenset):
                argv.append(f"{flag}={','.join(str(c) for c in sorted(value))}")
            elif value is not None:
                argv.append(f"{flag}={value}")
        return argv


def values_from_dict(data: Mapping[str, Any], source: str) -> tuple[dict[str, Any], dict[str, str]]:
    """The typed values (by flag destination) and the name/description a scenario's keys set."""
    values, meta, _ = _read_keys(data, source)
    return values, meta


def _read_keys(data: Mapping[str, Any], source: str) -> tuple[dict[str, Any], dict[str, str], dict[str, str]]:
    """:func:`values_from_dict` and where each value was set (``'s.toml: run.duration'``)."""
    values: dict[str, Any] = {}
    where_set: dict[str, str] = {}
    origins: dict[str, str] = {}
    unknown: list[str] = []
    meta: dict[str, str] = {}

    def put(key: Key, value: Any, where: str) -> None:
        typed = _convert(key, value, f"{source}: {where}")
        origins[key.dest] = f"{source}: {where}"
        if key.dest in _REPEATABLE:
            values[key.dest] = _add(key.dest, values.get(key.dest), typed)
            return
        if key.dest in where_set:
            raise ScenarioError(f"{source}: {where_set[key.dest]} and {where} set the same option; give one")
        where_set[key.dest] = where
        values[key.dest] = typed

    for top, value in data.items():
        if top in META_KEYS:
            meta[top] = str(value)
        elif top == "faults":
            if not isinstance(value, list):
                raise ScenarioError(f"{source}: faults must be an array of tables ([[faults]]), got {value!r}")
            put(_BY_DEST["fault"], value, "faults")
        elif top in SECTIONS and isinstance(value, Mapping):
            for name, v in value.items():
                where = f"{top}.{name}"
                if where in _BY_KEY and _BY_KEY[where].name != "params":
                    put(_BY_KEY[where], v, where)
                elif top == "vehicle" and name in _vehicle_fields():
                    put(_BY_DEST["param"], {name: v}, where)
                else:
                    unknown.append(where)
        elif top in _BY_DEST:
            put(_BY_DEST[top], value, top)
        else:
            unknown.append(top)
    if unknown:
        raise ScenarioError(f"{source}: unknown keys {unknown}; " + _known_hint(unknown))
    return values, meta, origins


def _add(dest: str, base: Any, over: Any) -> Any:
    if base is None:
        return over
    if dest == "fault":
        return tuple(base) + tuple(over)
    return {**base, **over}  # NAME=VALUE: a later value of a name wins


def _known_hint(unknown: list[str]) -> str:
    hints = []
    if any("." not in u for u in unknown):
        hints.append(f"top-level keys are {sorted([*_BY_DEST, *META_KEYS, 'faults'])} and sections {SECTIONS}")
    for s in sorted({u.partition(".")[0] for u in unknown if "." in u}):
        known = sorted(k.name for k in KEYS if k.section == s and k.name != "params")
        known += _vehicle_fields() if s == "vehicle" else []
        hints.append(f"[{s}] takes {known}")
    return "; ".join(hints)


# ---------------------------------------------------------------------- the hil run flags
def run_flags() -> dict[str, str]:
    """Each key's ``hil run`` flag, by destination."""
    out: dict[str, str] = {}
    bus = {"interface": "--interface", "channel": "--channel", "bitrate": "--bitrate",
           "emulate_bitrate": "--emulate-bitrate", "rt_priority": "--rt-priority", "cpu": "--cpu", "mlock": "--mlock"}
    for k in KEYS:
        if k.flag == "":
            out[k.dest] = bus[k.dest]
        else:
            f = _target_field(k.targets[0])
            out[k.dest] = k.flag or f.metadata["flag"]  # type: ignore[union-attr]
    return out


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """``hil run``'s options, generated from :data:`KEYS` and the fields they set: each flag returns
    only what is given (so it can be layered over a scenario file), its help shows the default."""
    add_bus_arguments(p)
    add_rt_arguments(p)
    flags = run_flags()
    groups = {"sensors": p.add_argument_group("sensors (the plant's truth)"),
              "ecu": p.add_argument_group("ECU assumptions and supervision (its estimator's noise and road model)")}
    for k in KEYS:
        if k.flag == "":
            continue  # the bus and real-time flags above
        part, name = k.targets[0].split(".")
        add_options(groups.get(k.section, p), _PARTS[part], names=[name], flags={name: flags[k.dest]},
                    dests={name: k.dest}, base=BASE[part], typed_numbers=True)


def given_values(args: argparse.Namespace) -> dict[str, Any]:
    """The scenario values of ``hil run``'s flags that were given, typed (as keys of a file)."""
    values = vars(args)
    out: dict[str, Any] = {}
    for k in KEYS:  # a False is given only by an on-by-default flag's --no- form (store_true: not given)
        if k.dest in values and values[k.dest] is not None and (values[k.dest] is not False or _on_by_default(k)):
            out[k.dest] = _convert(k, values[k.dest], run_flags()[k.dest])
    return out


def _on_by_default(k: Key) -> bool:
    """Whether the field ``k`` sets is a bool that is on by default (its flag has a ``--no-`` form)."""
    for target in k.targets:
        part, _, name = target.partition(".")
        f = options_of(_PARTS[part]).get(name) if part in _PARTS else None
        if f is not None and f.metadata["kind"] == "bool" and f.default is True:
            return True
    return False


def command_line(scenario: str | None, args: argparse.Namespace) -> Scenario:
    """The scenario of a ``hil run`` command line: the file (or the defaults), then the flags."""
    base = Scenario.load(scenario) if scenario else Scenario()
    given = given_values(args)
    flags = run_flags()
    return base.updated(given, "the command line", {dest: flags[dest] for dest in given})


def field_targets() -> set[str]:
    """Every configuration field some key sets (a test keeps this equal to the fields)."""
    return {t for k in KEYS for t in k.targets}


def all_fields() -> set[str]:
    """Every field of the configurations a scenario makes, as ``part.name``."""
    out = {f"{p}.{n}" for p, c in _PARTS.items() for n in options_of(c) if n != "rt"}
    return out | {f"rt.{f.name}" for f in dataclasses.fields(RtConfig)}
