"""What the benchmarks share: where they ran, latency percentiles, PASS/MISS, the ranges of their arguments."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil_suspension.dbc.values import ConfigError


def where() -> str:
    """``'VM (virtme-ng guest)'`` inside ``hil vm``, else ``'host'``."""
    try:
        if "virtme" in Path("/proc/cmdline").read_text():
            return "VM (virtme-ng guest, qemu TCG)"
    except OSError:
        pass
    return "host"


def percentiles_us(us: np.ndarray) -> dict[str, float]:
    """``p50_us``, ``p99_us``, ``p99_9_us`` and ``max_us`` of (at least one) samples in microseconds."""
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return {"p50_us": float(p50), "p99_us": float(p99), "p99_9_us": float(p999), "max_us": float(us.max())}


def verdict(ok: bool) -> str:
    """How a target is reported: ``PASS`` or ``MISS``."""
    return "PASS" if ok else "MISS"


def _plain_number(x: float) -> str:
    """``1000000`` rather than ``1e+06``; ``0.0001`` as is."""
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


class BenchArgumentError(ConfigError):
    """A benchmark's size or setting outside its range (one line naming it and the range)."""


@dataclass(frozen=True)
class Limit:
    """The allowed range of one numeric benchmark argument: a whole number (``whole``) or a
    finite float from ``low`` to ``high`` in ``unit``; ``above`` makes ``low`` itself excluded
    (``> 0 s``). The upper bounds keep a run to what a machine holds in memory and an hour or so."""

    low: float
    high: float
    unit: str
    whole: bool = True
    above: bool = False

    def describe(self) -> str:
        """The range in words: ``a whole number from 1 to 100 rounds``, ``more than 0 and at most 3600 s``."""
        unit = f" {self.unit}" if self.unit else ""
        low, high = _plain_number(self.low), _plain_number(self.high)
        if self.whole:
            return f"a whole number from {low} to {high}{unit}"
        if self.above:
            return f"more than {low} and at most {high}{unit}"
        return f"from {low} to {high}{unit}"

    def check(self, value: Any, name: str) -> float | int:
        """``value`` as an int (``whole``) or float inside the range, else one :class:`BenchArgumentError`."""
        bad = BenchArgumentError(f"{name} must be {self.describe()}, got {value!r}")
        if isinstance(value, bool):
            raise bad
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise bad from None
        if not math.isfinite(x) or (self.whole and x != int(x)):
            raise bad
        if x < self.low or x > self.high or (self.above and x <= self.low):
            raise bad
        return int(x) if self.whole else x


def check_limits(limits: Mapping[str, Limit], values: Mapping[str, Any],
                 names: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Every value of ``values`` that has a limit (``None`` left alone: a default), checked; an error
    names the argument as ``names`` says (the command line gives its flags), else by its key."""
    out = dict(values)
    for key, limit in limits.items():
        if out.get(key) is not None:
            out[key] = limit.check(out[key], (names or {}).get(key, key))
    return out
