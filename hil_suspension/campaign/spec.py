"""A campaign file: a base scenario, a matrix of axes over scenario keys, and oracles.

::

    name = "laws-on-roads"
    scenario = "paper-iwm-groundhook"      # optional base: a shipped scenario or a file (relative to this one)
    oracles = ["tire_deflection_rms_front < 0.007", "cycles_to_detection <= 3"]

    [base]                                 # scenario keys on top of the base, exactly as in a scenario file
    duration = 5.0

    [matrix]                               # axis = the values it takes; the runs are every combination
    law = [{ name = "skyhook", gains = { c_sky = 2500.0 } }, { name = "groundhook", gains = { c_grd = 4000.0 } }]
    "law.gains" = ...                      # any key of a scenario file: a section ("law", "vehicle") takes tables,
    "road.spec" = ["paper", "iso:C"]       # "section.key" or a top-level key takes that key's values
    "road.speed" = [10.0, 20.0]
    "vehicle.variant" = ["normal", "iwm"]
    "road.seed" = [1, 2]
    faults = [[], [{ kind = "silent", start = 2.0, duration = 0.05 }]]

Every run is a :class:`~hil_suspension.bench.scenario.Scenario` built and checked here, before
anything runs, so a bad value on any axis is one error naming the axis. Each run is keyed by the
hash of its scenario (:func:`scenario_hash`: the sorted ``hil run`` options that make it), which is
what a resumed campaign matches. The campaign chooses the bus and the folders (``bus.*``, ``run.out``
are refused) and runs lock-step only: the same scenario then gives the same metrics bit for bit,
on any worker and in any order.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil_suspension.bench.scenario import SECTIONS, Scenario, ScenarioError, read_toml

from .oracle import CampaignError, Oracle, known_metrics, parse_oracle

#: top-level keys of a campaign file
CAMPAIGN_KEYS = ("name", "description", "scenario", "base", "matrix", "oracles")

#: scenario keys (flag destinations) the campaign sets itself
CAMPAIGN_SET = ("out", "json", "in_process", "interface", "channel")

#: most runs one campaign may have (a matrix that multiplies out beyond it is a mistake, said before it runs)
MAX_RUNS = 100_000


@dataclass(frozen=True)
class Run:
    """One run of the matrix: its scenario, its hash and the value it takes on each axis."""

    index: int
    key: str
    scenario: Scenario = field(repr=False)
    axes: dict[str, Any]

    @property
    def duration(self) -> float:
        return float(self.scenario.plant.duration)


@dataclass(frozen=True)
class Campaign:
    """A campaign read and checked: its runs (the matrix in file order) and oracles."""

    name: str
    source: str
    axes: dict[str, list[Any]]
    runs: list[Run] = field(repr=False)
    oracles: list[Oracle]
    description: str | None = None

    @property
    def simulated_s(self) -> float:
        """Simulated seconds of all runs together."""
        return sum(r.duration for r in self.runs)


def scenario_hash(scenario: Scenario) -> str:
    """The key of a run: a hash of the ``hil run`` options that make ``scenario`` (sorted, so the
    order keys were given in does not matter; typed, so ``2500`` and ``2500.0`` are one scenario)."""
    values = {k: v for k, v in scenario.values.items() if k not in CAMPAIGN_SET}
    text = "\n".join(sorted(Scenario(values, scenario.source).to_argv()))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def label(value: Any) -> Any:
    """An axis value as a table cell: numbers and texts as they are, tables and lists as compact JSON."""
    if isinstance(value, (str, int, float)) and not isinstance(value, bool):
        return value
    return json.dumps(value, sort_keys=True, separators=(",", ":"))


def _nested(axis: str, value: Any) -> dict[str, Any]:
    """The scenario-file keys that set ``axis`` to ``value`` (``road.spec`` -> ``{"road": {"spec": v}}``)."""
    section, _, name = axis.partition(".")
    if not name:
        return {axis: value}
    if section not in SECTIONS:
        raise CampaignError(f"matrix axis {axis!r}: [{section}] is not a scenario section; sections: {SECTIONS}")
    return {section: {name: value}}


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Scenario-file keys ``over`` on ``base``, tables merged key by key (``faults`` lists add up)."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _merge(dict(out[k]), v)
        elif k == "faults" and isinstance(v, list) and isinstance(out.get(k), list):
            out[k] = [*out[k], *v]
        else:
            out[k] = v
    return out


def _check_axes(matrix: Any, source: str) -> dict[str, list[Any]]:
    if not isinstance(matrix, Mapping):
        raise CampaignError(f"{source}: [matrix] must be a table of axes (key = [values]), got {matrix!r}")
    axes: dict[str, list[Any]] = {}
    for axis, values in matrix.items():
        if isinstance(values, Mapping) and axis in SECTIONS:  # [matrix.road] spec = [...]: one axis per key
            for name, v in values.items():
                axes.update(_check_axes({f"{axis}.{name}": v}, source))
            continue
        if not isinstance(values, list) or not values:
            raise CampaignError(f"{source}: matrix axis {axis!r} needs a non-empty list of values, got {values!r}")
        axes[axis] = values
    count = 1
    for values in axes.values():
        count *= len(values)
    if count > MAX_RUNS:
        raise CampaignError(f"{source}: the matrix has {count} runs ({' x '.join(str(len(v)) for v in axes.values())}), "
                            f"more than {MAX_RUNS}; split it into campaigns")
    return axes


def _base_scenario(name: Any, folder: Path, source: str) -> Scenario:
    if name is None:
        return Scenario()
    if not isinstance(name, str):
        raise CampaignError(f"{source}: scenario must be a shipped scenario name or a file, got {name!r}")
    path = folder / name
    try:
        return Scenario.load(path if path.is_file() else name)
    except ScenarioError as exc:
        raise CampaignError(f"{source}: scenario: {exc}") from None


def _refuse_campaign_keys(scenario: Scenario, where: str) -> None:
    set_here = sorted(scenario.origin(d) for d in scenario.values if d in CAMPAIGN_SET)
    if set_here:
        raise CampaignError(f"{where}: {', '.join(set_here)}: the campaign chooses the bus and the folders "
                            f"(hil campaign --bus, --out); leave these out")
    if scenario.plant.mode != "lockstep":
        raise CampaignError(f"{where}: a campaign runs lock-step only (its results must not depend on the "
                            f"machine's speed), got mode {scenario.plant.mode!r}")


def from_dict(data: Mapping[str, Any], source: str = "<campaign>", folder: Path | None = None) -> Campaign:
    """A campaign from the parsed TOML of a campaign file (or the same as a dict)."""
    unknown = sorted(set(data) - set(CAMPAIGN_KEYS))
    if unknown:
        raise CampaignError(f"{source}: unknown keys {unknown}; a campaign file takes {list(CAMPAIGN_KEYS)} "
                            f"(scenario keys go in [base], axes in [matrix])")
    base_keys = data.get("base", {})
    if not isinstance(base_keys, Mapping):
        raise CampaignError(f"{source}: [base] must be a table of scenario keys, got {base_keys!r}")
    oracle_texts = data.get("oracles", [])
    if not isinstance(oracle_texts, list):
        raise CampaignError(f"{source}: oracles must be a list of texts such as ['cycles_to_detection <= 3']")
    names = known_metrics()
    oracles = [parse_oracle(t, names, f"{source}: oracle {i + 1}") for i, t in enumerate(oracle_texts)]
    axes = _check_axes(data.get("matrix", {}), source)
    base = _base_scenario(data.get("scenario"), folder or Path.cwd(), source)
    try:
        base = base.with_keys(f"{source}: base", **dict(base_keys))
    except ScenarioError as exc:
        raise CampaignError(str(exc)) from None
    _refuse_campaign_keys(base, source)
    runs: list[Run] = []
    seen: dict[str, int] = {}
    for index, combo in enumerate(itertools.product(*axes.values())):
        keys: dict[str, Any] = {}
        for axis, value in zip(axes, combo):
            keys = _merge(keys, _nested(axis, value))
        where = f"{source}: run {index + 1} ({', '.join(f'{a}={label(v)}' for a, v in zip(axes, combo))})"
        try:
            scenario = base.with_keys(where, **keys)
        except ScenarioError as exc:
            raise CampaignError(str(exc)) from None
        _refuse_campaign_keys(scenario, where)
        key = scenario_hash(scenario)
        if key in seen:
            raise CampaignError(f"{where} is the same scenario as run {seen[key] + 1}; every run must differ")
        seen[key] = index
        runs.append(Run(index, key, scenario, {a: label(v) for a, v in zip(axes, combo)}))
    name = str(data.get("name") or Path(source).stem)
    return Campaign(name, source, axes, runs, oracles, data.get("description"))


def load(path: str | Path) -> Campaign:
    """A campaign file (TOML); the base scenario named in it is found beside it first."""
    path = Path(path)
    return from_dict(read_toml(path, CampaignError), str(path), path.parent)
