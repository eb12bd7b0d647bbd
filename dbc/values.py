"""Values read and checked the same way everywhere: one line of an error, ``NAME=VALUE`` lists, and
the checks of a configured number (finite, sign, range, with its unit in the message).

It sits at the bottom of the layers (beside the error classes) so that the DBC, the nodes, the
configuration and the command line share one implementation of each.

>>> parse_pairs("std=0.01,hold=0.05", "road 'paper'")
{'std': '0.01', 'hold': '0.05'}
>>> parse_pairs("30,axle=rear", "fault 'drop'", positional=("percent",))
{'percent': '30', 'axle': 'rear'}
>>> check_number(-1.0, "road_tau", unit="s", positive=True)
Traceback (most recent call last):
...
hil_suspension.dbc.values.ConfigError: road_tau must be > 0 s, got -1.0
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .errors import HilError

__all__ = ["ConfigError", "one_line", "parse_pairs", "check_number", "check_int", "json_safe"]


class ConfigError(HilError, ValueError):
    """A configured value (flag, scenario key, Python argument) that is not allowed."""


def one_line(exc: BaseException | object) -> str:
    """The text of an error (or any object) on one line; the exception's type when it has none."""
    text = " ".join(str(exc).split())
    return text or (type(exc).__name__ if isinstance(exc, BaseException) else "")


def parse_pairs(text: str | Iterable[str], what: str, *, names: Sequence[str] | None = None,
                positional: Sequence[str] = (), error: type[Exception] = ConfigError) -> dict[str, str]:
    """``'a=1,b=2'`` (or ``['a=1', 'b=2']``) as ``{'a': '1', 'b': '2'}``, the values still text.

    ``positional`` names the keys of leading items given without ``NAME=``; ``names`` (if given)
    are the keys allowed. A key given twice, an unknown key or an item without ``=`` is one
    ``error`` naming ``what``.
    """
    items = [i for i in text.split(",")] if isinstance(text, str) else list(text)
    out: dict[str, str] = {}
    for i, item in enumerate(x for x in items if x.strip()):
        key, eq, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not eq:
            if i >= len(positional):
                raise error(f"{what}: expected NAME=VALUE, got {item.strip()!r}")
            key, value = positional[i], item.strip()
        if not key:
            raise error(f"{what}: expected NAME=VALUE, got {item.strip()!r}")
        if names is not None and key not in names:
            raise error(f"{what} has no parameter {key!r}; choose from {sorted(names)}")
        if key in out:
            raise error(f"{what}: parameter {key!r} given twice")
        out[key] = value
    return out


def _number(value: Any, name: str, error: type[Exception]) -> float:
    if isinstance(value, bool):
        raise error(f"{name} must be a number, got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise error(f"{name} must be a number, got {value!r}") from None


def check_number(value: Any, name: str, *, unit: str = "", positive: bool = False, nonnegative: bool = False,
                 low: float | None = None, high: float | None = None,
                 error: type[Exception] = ConfigError) -> float:
    """``value`` as a finite float, or one ``error`` naming ``name``, the bound and the unit."""
    x = _number(value, name, error)
    u = f" {unit}" if unit else ""
    if not math.isfinite(x):
        raise error(f"{name} must be a finite number{' of' + u if unit else ''}, got {value!r}")
    if positive and not x > 0:
        raise error(f"{name} must be > 0{u}, got {value!r}")
    if nonnegative and not x >= 0:
        raise error(f"{name} must be >= 0{u}, got {value!r}")
    if low is not None and x < low:
        raise error(f"{name} must be >= {low:g}{u}, got {value!r}")
    if high is not None and x > high:
        raise error(f"{name} must be <= {high:g}{u}, got {value!r}")
    return x


def check_int(value: Any, name: str, *, low: int | None = None, high: int | None = None,
              error: type[Exception] = ConfigError) -> int:
    """``value`` as an int (an integral float is accepted), or one ``error``."""
    x = _number(value, name, error)
    if not math.isfinite(x) or x != int(x):
        raise error(f"{name} must be a whole number, got {value!r}")
    n = int(x)
    if low is not None and n < low:
        raise error(f"{name} must be >= {low}, got {value!r}")
    if high is not None and n > high:
        raise error(f"{name} must be <= {high}, got {value!r}")
    return n


def json_safe(value: Any) -> Any:
    """``value`` with NaN and infinities as ``None`` (JSON has no such numbers), in nested mappings,
    lists and tuples; what the reports and result files write."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value
