"""Pass/fail oracles of a campaign: ``METRIC OP NUMBER`` over one run's metrics.

An oracle is a comparison written in the campaign file, ``"tire_deflection_rms_front < 0.007"`` or
``"cycles_to_detection <= 3"``. It is parsed by a regular expression, never evaluated as Python, so
a campaign file cannot run code; a malformed oracle or an unknown metric is one error before any
run starts.

The metrics of a run (:func:`run_metrics`) are the report's vehicle metrics over CAN
(``body_accel_rms``, ``tire_deflection_rms_front``, ...), the offline twin's same metrics with
``_offline`` appended, and a few of the run's counts (:data:`RUN_COUNTS`). ``cycles_to_detection``
is the largest over the run's faults; a run with a fault that was never detected has
``undetected_faults`` above 0 and fails every ``cycles_to_detection`` oracle; a run without faults
has no ``cycles_to_detection``, so an oracle on it is *not applicable* there (neither pass nor fail).

The ECU's fault memory at the end of the run (the report's ``diag`` section) gives, for each DTC of
``diagnostics.toml`` (code without its failure type when that is ``00``: ``C1001``), its status
byte ``dtc_C1001`` and one 0/1 metric per status bit (:data:`DTC_BITS`: ``dtc_pending_C1001 == 1``,
``dtc_failed_C1001 == 0``), and the counts ``dtc_pending_count``, ``dtc_confirmed_count`` and
``dtc_failed_count``; a report without diagnostics makes them not applicable.

>>> o = parse_oracle("tire_deflection_rms_front < 0.007", ["tire_deflection_rms_front"])
>>> o.check({"tire_deflection_rms_front": 0.0065}), o.check({"tire_deflection_rms_front": 0.0071})
(True, False)
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from hil_suspension.dbc.errors import HilError
from hil_suspension.ecu.diag.memory import CDTC, PDTC, TF, TFSLC, TFTOC
from hil_suspension.ecu.diag.spec import DiagSpec


class CampaignError(HilError, ValueError):
    """A campaign file, matrix or oracle that cannot be used as written."""


#: the comparisons an oracle may use
OPERATORS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le, ">=": operator.ge, "==": operator.eq, "!=": operator.ne, "<": operator.lt, ">": operator.gt,
}

_ORACLE = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(<=|>=|==|!=|<|>)\s*([^\s<>=!]+)\s*$")

#: counts of a run (besides its vehicle metrics) that oracles may name, with what each is
RUN_COUNTS = {
    "fallbacks": "times the ECU entered its passive fallback",
    "cycles_to_detection": "ECU cycles from a fault's start to its detection, the largest over the run's faults",
    "undetected_faults": "injected faults the ECU never flagged",
    "rejected_frames": "frames the ECU refused (E2E, SecOC, length), all reasons",
    "command_timeouts": "plant steps without a valid command in time",
    "nis_mean": "mean normalised innovation squared of the estimator (its dof when consistent)",
}

#: the DTC status bits an oracle may name (``dtc_<bit>_<code>``: 1 when set at the run's end)
DTC_BITS = {"failed": TF, "failed_this_cycle": TFTOC, "pending": PDTC, "confirmed": CDTC, "failed_since_clear": TFSLC}
#: the DTC counts: DTCs with this bit set at the run's end
DTC_COUNTS = {"dtc_pending_count": PDTC, "dtc_confirmed_count": CDTC, "dtc_failed_count": TF}


def dtc_metric_code(code: str) -> str:
    """A DTC's name in a metric: ``'C1001-00'`` -> ``'C1001'``, ``'C1001-1F'`` -> ``'C1001_1F'``."""
    return code.removesuffix("-00").replace("-", "_")


def dtc_metric_names(spec: DiagSpec | None = None) -> list[str]:
    """The DTC metrics an oracle may name: each DTC's status byte and bits, and the counts."""
    codes = [dtc_metric_code(d.code) for d in (spec or DiagSpec.load()).dtcs]
    return [*(f"dtc_{c}" for c in codes), *(f"dtc_{b}_{c}" for c in codes for b in DTC_BITS), *DTC_COUNTS]


def metric_value(metrics: Mapping[str, Any], name: str) -> Any:
    """``metrics[name]``; a DTC bit metric (``dtc_pending_C1001``) from its DTC's status byte."""
    if name in metrics or not name.startswith("dtc_"):
        return metrics.get(name)
    for bit_name, bit in DTC_BITS.items():
        prefix = f"dtc_{bit_name}_"
        if name.startswith(prefix) and f"dtc_{name[len(prefix):]}" in metrics:
            status = metrics[f"dtc_{name[len(prefix):]}"]
            return None if status is None else int(bool(int(status) & bit))
    return None


@dataclass(frozen=True)
class Oracle:
    """One pass/fail condition: ``metric op value``."""

    text: str
    metric: str
    op: str
    value: float

    def check(self, metrics: Mapping[str, Any]) -> bool | None:
        """Whether the run passes; ``None`` when the run has no such metric (a fault count of a run
        without faults). ``cycles_to_detection`` of a run with an undetected fault always fails."""
        if self.metric == "cycles_to_detection" and (metrics.get("undetected_faults") or 0) > 0:
            return False
        got = metric_value(metrics, self.metric)
        if got is None:
            return None
        got = float(got)
        if math.isnan(got):
            return False
        return bool(OPERATORS[self.op](got, self.value))


def parse_oracle(text: Any, known: Iterable[str], where: str = "oracle") -> Oracle:
    """``text`` as an :class:`Oracle` whose metric is one of ``known``; else a :class:`CampaignError`."""
    if not isinstance(text, str):
        raise CampaignError(f"{where}: expected a text such as 'tire_deflection_rms_front < 0.007', got {text!r}")
    m = _ORACLE.match(text)
    if m is None:
        raise CampaignError(f"{where} {text!r}: expected METRIC OP NUMBER with OP one of "
                            f"{sorted(OPERATORS, key=len)}, e.g. 'cycles_to_detection <= 3'")
    name, op, number = m.groups()
    try:
        value = float(number)
    except ValueError:
        raise CampaignError(f"{where} {text!r}: {number!r} is not a number") from None
    if not math.isfinite(value):
        raise CampaignError(f"{where} {text!r}: the bound must be a finite number, got {number}")
    names = sorted(known)
    if name not in names:
        raise CampaignError(f"{where} {text!r}: unknown metric {name!r}; metrics: {names}")
    return Oracle(text.strip(), name, op, value)


def vehicle_metric_names() -> list[str]:
    """The vehicle metrics a ``hil run`` report has: those of the offline twin of the half car (the
    report names its CAN metrics exactly as the twin's), found from a run of a few steps."""
    from hil_suspension.ecu.laws import make_law
    from hil_suspension.plant.config import PlantConfig
    from hil_suspension.plant.road import make_road
    from hil_suspension.sim.offline import run_offline

    pc = PlantConfig()
    run = run_offline(pc.vehicle(), make_law("passive"), make_road("paper", speed=pc.speed, seed=1), 0.02)
    return sorted(run.metrics or {})


def known_metrics() -> list[str]:
    """Every metric name an oracle may use (see the module's text)."""
    vehicle = vehicle_metric_names()
    return sorted([*vehicle, *(f"{n}_offline" for n in vehicle), *RUN_COUNTS, *dtc_metric_names()])


def run_metrics(report: Mapping[str, Any]) -> dict[str, float | int | None]:
    """The metrics of one run from its report dictionary (``RunReport.to_dict()``), by name."""
    out: dict[str, float | int | None] = {}
    for name, m in report["metrics"].items():
        out[name] = m["can"]
        out[f"{name}_offline"] = m["offline"]
    faults = report.get("faults") or []
    detected = [f["cycles_to_detection"] for f in faults if f.get("cycles_to_detection") is not None]
    out["fallbacks"] = int(report["ecu"]["fallbacks"])
    out["undetected_faults"] = len(faults) - len(detected)
    out["cycles_to_detection"] = max(detected) if detected else None
    out["rejected_frames"] = int(sum((report["ecu"].get("rejected") or {}).values()))
    out["command_timeouts"] = int(report["plant"]["command_timeouts"])
    out["nis_mean"] = (report.get("estimator", {}).get("consistency") or {}).get("nis_mean")
    out.update(dtc_metrics(report.get("diag")))
    return out


def dtc_metrics(diag: Mapping[str, Any] | None, spec: DiagSpec | None = None) -> dict[str, int | None]:
    """The status byte of every DTC of ``spec`` (0 when the run's report does not list it: cleared
    state is bits 4 and 6 only, neither of which an oracle names) and the DTC counts, from a run
    report's ``diag`` section; all ``None`` without one. The bit metrics are derived from the
    bytes (:func:`metric_value`)."""
    spec = spec or DiagSpec.load()
    listed = (diag or {}).get("dtcs") or {}
    out: dict[str, int | None] = {}
    for d in spec.dtcs:
        entry = listed.get(d.code)
        status = entry["status"] if isinstance(entry, Mapping) else entry
        out[f"dtc_{dtc_metric_code(d.code)}"] = None if diag is None else int(status or 0)
    for name, bit in DTC_COUNTS.items():
        out[name] = None if diag is None else sum(1 for d in spec.dtcs
                                                  if int(out[f"dtc_{dtc_metric_code(d.code)}"] or 0) & bit)
    return out
