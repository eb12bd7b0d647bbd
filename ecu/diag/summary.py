"""The diagnostics in a run's report: the ECU's fault memory at its shutdown and the gain writes.

:func:`run_section` is the run report's ``diag`` section, made from the ECU's own report (the
``diag`` entry of its result file, written after the operation cycle ended); :func:`diag_line`
is the line ``hil run`` prints about it::

    diagnostics: 1 DTC pending (C1001 0x26); 1 gain write at cycle 1234: c_sky 2500 -> 3000
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .memory import CDTC, PDTC, TF, status_names

__all__ = ["run_section", "diag_line", "dtc_state"]


def dtc_state(status: int) -> str:
    """How a DTC stands, by its status byte: ``confirmed``, ``pending``, ``failed`` (testFailed
    without pending: never after a cycle's end) or ``stored`` (only failed since the last clear)."""
    if status & CDTC:
        return "confirmed"
    if status & PDTC:
        return "pending"
    if status & TF:
        return "failed"
    return "stored"


def run_section(ecu_result: str | Path | Mapping[str, Any]) -> dict[str, Any] | None:
    """The run report's ``diag`` section from the ECU's result file (``ecu.npz``) or its report
    dictionary; ``None`` when the ECU reported no diagnostics.

    ``dtcs``: every DTC not in its cleared state, ``{code: {"status": byte, "bits": [ISO 14229-1
    names], "state": dtc_state}}``; ``gain_writes``: each write's ``cycle``, ``gains``, ``changed``
    (name -> [before, after]) and ``in_force``; the rest as the ECU reported it (session,
    requests by outcome, operation cycle, fault memory file, ISO-TP errors)."""
    if isinstance(ecu_result, Mapping):
        report = ecu_result
    else:
        with np.load(ecu_result) as data:
            report = json.loads(str(data["report"]))
    diag = report.get("diag")
    if diag is None:
        return None
    dtcs = {code: {"status": int(s), "bits": status_names(int(s)), "state": dtc_state(int(s))}
            for code, s in sorted(diag.get("dtcs", {}).items())}
    return {**diag, "dtcs": dtcs, "gain_writes": [dict(w) for w in diag.get("gain_writes", [])]}


def _number(v: float) -> str:
    return f"{v:g}"


def diag_line(section: Mapping[str, Any] | None) -> str:
    """One line about a run's diagnostics (see the module docstring); the DTCs grouped by state,
    each with its status byte, and each gain write with the cycle it took effect at."""
    if section is None:
        return "diagnostics: none (the ECU reported no diagnostics)"
    groups: dict[str, list[str]] = {}
    for code, d in section["dtcs"].items():
        groups.setdefault(d["state"], []).append(f"{code.removesuffix('-00')} 0x{d['status']:02X}")
    parts = [f"{len(v)} DTC{'s' if len(v) > 1 else ''} {state} ({', '.join(v)})"
             for state in ("confirmed", "pending", "failed", "stored") if (v := groups.get(state))]
    text = "diagnostics: " + (", ".join(parts) if parts else "no DTC")
    writes = section["gain_writes"]
    if writes:
        shown = []
        for w in writes:
            changed = ", ".join(f"{k} {_number(a)} -> {_number(b)}" for k, (a, b) in w["changed"].items()) or "no change"
            shown.append(f"at cycle {w['cycle']}: {changed}" + ("" if w["in_force"] else " (NOT in force)"))
        text += f"; {len(writes)} gain write{'s' if len(writes) > 1 else ''} " + "; ".join(shown)
    return text
