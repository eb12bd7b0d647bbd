"""What the data identifiers report: the ECU's view, read from :class:`EcuCore` and the law from outside.

Gain writes are staged (:meth:`EcuView.stage_gains`, checked by building a law of the same class
with them, so the law's own checks apply) and take effect at the next cycle boundary
(:meth:`EcuView.apply_staged`), never in the middle of a control step.
"""

from __future__ import annotations

import functools
from importlib import metadata
from typing import Any

from hil_suspension.ecu.core import EcuCore
from hil_suspension.ecu.laws import ControlLaw, LawError, describe_law
from hil_suspension.ecu.nominal import N_BIAS, N_VEHICLE

from .spec import DiagSpec, DidSpec

__all__ = ["EcuView", "GainError", "format_gains", "parse_gains"]


class GainError(ValueError):
    """A gain write the law refuses (unknown name, bad value): NRC requestOutOfRange."""


def format_gains(gains: dict[str, float]) -> str:
    """``{'c_sky': 2500.0}`` -> ``'c_sky=2500'`` (the gains DID's text, ``;`` between gains)."""
    return ";".join(f"{k}={v:.17g}" for k, v in gains.items())


def parse_gains(text: str) -> dict[str, float]:
    """``'c_sky=3000;alpha=0.4'`` -> ``{'c_sky': 3000.0, 'alpha': 0.4}``."""
    out: dict[str, float] = {}
    for part in text.split(";"):
        name, eq, value = part.partition("=")
        try:
            if not eq or not name.strip():
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise GainError(f"gain {part!r} is not name=value") from None
    return out


@functools.lru_cache(maxsize=1)
def _software_version() -> str:
    """Read once: ``importlib.metadata`` parses the package's METADATA file (about 1 ms a read)."""
    return f"hil-suspension {metadata.version('hil-suspension')}"


class EcuView:
    """The values behind the DIDs, and staged gain writes.

    Parameters
    ----------
    spec
        The diagnostics contract.
    core
        The ECU's logic (read only: mode, fault flags, estimator, cycles).
    law
        The control law as made (its gains are what the gains DID reads and writes).
    operation_cycle
        Called for the fault memory's operation cycle number.
    """

    def __init__(self, spec: DiagSpec, core: EcuCore, law: Any, operation_cycle: Any = lambda: 0) -> None:
        self.spec = spec
        self.core = core
        self.law = law
        self._operation_cycle = operation_cycle
        self._staged: dict[str, float] | None = None
        #: gain writes carried out at a cycle boundary: ``cycle`` (the control cycles run before the
        #: first one with the new gains), ``gains`` (all, as written), ``changed`` (name -> [before,
        #: after]) and ``in_force`` (the law reads back every written value)
        self.applied: list[dict[str, Any]] = []

    @property
    def tunable(self) -> bool:
        """Whether the law's gains can be written (a built-in law; a firmware or user law cannot)."""
        return isinstance(self.law, ControlLaw) and bool(self.law.parameters)

    def gains(self) -> dict[str, float]:
        if not self.tunable:
            return {}
        return {p: float(getattr(self.law, p)) for p in self.law.parameters}

    def value(self, source: str) -> Any:
        core, est = self.core, self.core.estimator
        if source == "software_version":
            return _software_version()
        if source == "calibration_version":
            return self.spec.calibration_version
        if source == "mode":
            return int(core.mode)
        if source == "fault_flags":
            return int(core.faults)
        if source == "estimated_velocities":
            return tuple(float(v) for v in est.last_quantities[0:4])
        if source == "estimated_deflections":
            return tuple(float(v) for v in est.last_quantities[4:8])
        if source == "estimated_biases":
            return tuple(float(v) for v in est.x[N_VEHICLE:N_VEHICLE + N_BIAS])
        if source == "law_name":
            return str(describe_law(self.law).get("law", type(self.law).__name__))
        if source == "gains":
            return format_gains(self.gains())
        if source == "ecu_cycle":
            return core.cycles & 0xFFFFFFFF
        if source == "operation_cycle":
            return int(self._operation_cycle()) & 0xFFFFFFFF
        raise KeyError(source)

    def read(self, did: DidSpec) -> bytes:
        return did.encode(self.value(did.source))

    def snapshot(self) -> dict[int, bytes]:
        """The snapshot DIDs' bytes now (a DTC's freeze frame)."""
        return {i: self.read(self.spec.dids[i]) for i in self.spec.snapshot_dids}

    def stage_gains(self, text: str) -> None:
        """Check ``text`` (``name=value;...``, any subset of the law's gains) and stage it for the next
        cycle boundary; :class:`GainError` when the law refuses it."""
        new = parse_gains(text)
        unknown = sorted(set(new) - set(self.law.parameters))
        if unknown:
            raise GainError(f"the law has no gain {', '.join(unknown)}")
        merged = {**self.gains(), **(self._staged or {}), **new}
        options = {k: v for k, v in describe_law(self.law).items() if k in ("semi_active", "f_max")}
        try:
            type(self.law)(**merged, **options)  # the law's own checks (finite, >= 0, alpha in [0, 1], ...)
        except (LawError, TypeError, ValueError) as exc:
            raise GainError(str(exc)) from None
        self._staged = merged

    def apply_staged(self) -> dict[str, float] | None:
        """At a cycle boundary: the staged gains into the law; the gains applied, or None."""
        staged, self._staged = self._staged, None
        if staged is None:
            return None
        before = self.gains()
        for name, value in staged.items():
            setattr(self.law, name, value)
        after = self.gains()
        self.applied.append({"cycle": self.core.cycles, "gains": staged,
                             "changed": {k: [before[k], after[k]] for k in staged if before.get(k) != after.get(k)},
                             "in_force": all(after.get(k) == v for k, v in staged.items())})
        return staged
