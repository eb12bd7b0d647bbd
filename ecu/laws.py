"""Control laws: pure functions from a per-corner state estimate to actuator forces.

Every law maps a :class:`CornerEstimate` (one value per corner) to the force
demand per corner, N, positive pushing the body up and the wheel down (the
actuator sits between body and wheel).  The linear laws are

* passive:            ``F = 0`` (the physical spring and damper only);
* sky-hook (Karnopp 1974, paper eq. 26): ``F = -c_sky * zs'`` with ``zs'`` the
  absolute body velocity at the corner;
* ground-hook, absolute (Valasek et al. 1997): ``F = +c_grd * zu'``, the wheel's
  reaction ``-F`` damps the wheel against the ground;
* ground-hook, road-relative (paper eq. 18): ``F = +c_grd * (zu' - zr')``; on a
  car ``zu' - zr'`` is only known as the estimated tyre deflection rate;
* hybrid: ``F = alpha * F_sky + (1 - alpha) * F_grd`` (absolute ground-hook).

Options on every law: ``semi_active=True`` keeps only forces a damper could
produce (dissipative: ``F * (zs' - zu') <= 0``, else 0), and ``f_max`` saturates
the demand at ``+-f_max`` N.

A law is a callable; a user's own law is any class with the same call signature,
loaded by import path ``package.module:Name`` (see :func:`make_law`).

Examples
--------
>>> import numpy as np
>>> law = make_law("skyhook", c_sky=2000.0)
>>> law(CornerEstimate(np.array([0.1]), np.array([0.0]), np.array([0.0])))
array([-200.])
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from typing import Any, Callable, ClassVar

import numpy as np

from .law_types import CornerEstimate, CycleEstimate, LawError

__all__ = ["LawError", "CornerEstimate", "CycleEstimate", "ControlLaw", "Passive", "Skyhook", "Groundhook",
           "GroundhookRoad", "Hybrid", "LAWS", "Law", "is_firmware", "make_law", "law_gains", "describe_law", "linear_gains"]


class ControlLaw:
    """Base of the built-in laws: a linear part plus the semi-active and limit options.

    Subclasses set ``name`` and return their gains ``(g_body, g_wheel, g_tire)`` from
    :meth:`gains`, so ``F = g_body zs' + g_wheel zu' + g_tire (zu' - zr')``.
    """

    name: ClassVar[str] = "law"
    parameters: ClassVar[tuple[str, ...]] = ()
    #: :meth:`float_law`'s ``(g_body, g_wheel, g_tire, semi_active, f_max as a float or None)``, made at
    #: its first call after any attribute of the law was set (a gain written by UDS, a test's own)
    _float_terms: tuple[float, float, float, bool, float | None] | None = None

    def __init__(self, *, semi_active: bool = False, f_max: float | None = None) -> None:
        if f_max is not None and not f_max > 0:
            raise LawError(f"f_max must be > 0 N, got {f_max!r}")
        self.semi_active = bool(semi_active)
        self.f_max = f_max

    def __setattr__(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)
        if name != "_float_terms":  # what float_law read may have changed: read again at its next call
            object.__setattr__(self, "_float_terms", None)

    def gains(self) -> tuple[float, float, float]:
        raise NotImplementedError

    @property
    def is_linear(self) -> bool:
        """True when the law is exactly ``F = gains . features`` (no clipping)."""
        return not self.semi_active and self.f_max is None

    def __call__(self, est: CornerEstimate) -> np.ndarray:
        g_body, g_wheel, g_tire = self.gains()
        force = g_body * est.body_vel + g_wheel * est.wheel_vel + g_tire * est.tire_defl_rate
        if self.semi_active:
            force = np.where(force * est.susp_defl_rate <= 0.0, force, 0.0)
        if self.f_max is not None:
            force = np.clip(force, -self.f_max, self.f_max)
        return force

    def float_law(self) -> Callable[[float, float, float, float, float, float], tuple[float, float]] | None:
        """:meth:`__call__` on Python floats, ``f(bv_f, bv_r, wv_f, wv_r, rate_f, rate_r) -> (u_f, u_r)``:
        the same operations in the same order per corner, so the same numbers (the ECU's steady fast
        path calls it); None when a subclass has its own ``__call__``."""
        if type(self).__call__ is not ControlLaw.__call__:
            return None
        law = self
        # a built-in law's gains are its attributes' (set -> _float_terms made again); another
        # subclass's gains() may depend on anything: asked every call
        cached = type(self).gains in _ATTRIBUTE_GAINS

        def forces(b0: float, b1: float, w0: float, w1: float, r0: float, r1: float) -> tuple[float, float]:
            terms = law._float_terms
            if terms is None or not cached:
                terms = law._terms()
            g_body, g_wheel, g_tire, semi_active, m = terms
            f0 = g_body * b0 + g_wheel * w0 + g_tire * r0
            f1 = g_body * b1 + g_wheel * w1 + g_tire * r1
            if semi_active:  # np.where(force * (zs' - zu') <= 0, force, 0); NaN gives 0, as there
                f0 = f0 if f0 * (b0 - w0) <= 0.0 else 0.0
                f1 = f1 if f1 * (b1 - w1) <= 0.0 else 0.0
            if m is not None:  # np.clip(force, -m, m); NaN stays NaN, as there
                f0 = -m if f0 < -m else m if f0 > m else f0
                f1 = -m if f1 < -m else m if f1 > m else f1
            return f0, f1

        return forces

    def _terms(self) -> tuple[float, float, float, bool, float | None]:
        """What :meth:`float_law`'s forces read, now (kept in ``_float_terms`` until an attribute is set)."""
        g_body, g_wheel, g_tire = self.gains()
        terms = (g_body, g_wheel, g_tire, bool(self.semi_active), None if self.f_max is None else float(self.f_max))
        object.__setattr__(self, "_float_terms", terms)
        return terms

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {"law": self.name}
        d.update({p: getattr(self, p) for p in self.parameters})
        d.update(semi_active=self.semi_active, f_max=self.f_max)
        return d

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.describe().items() if k != "law")
        return f"{type(self).__name__}({args})"


def _number(name: str, value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise LawError(f"{name} must be a number, got {value!r}") from None


def _gain(name: str, value: float) -> float:
    value = _number(name, value)
    if not np.isfinite(value) or value < 0:
        raise LawError(f"gain {name} must be a finite number >= 0 N s/m, got {value!r}")
    return value


class Passive(ControlLaw):
    """No actuator force: the passive spring and damper only."""

    name = "passive"

    def gains(self) -> tuple[float, float, float]:
        return (0.0, 0.0, 0.0)


class Skyhook(ControlLaw):
    """``F = -c_sky * zs'`` (paper eq. 26)."""

    name = "skyhook"
    parameters = ("c_sky",)

    def __init__(self, c_sky: float = 2500.0, **options: Any) -> None:
        super().__init__(**options)
        self.c_sky = _gain("c_sky", c_sky)

    def gains(self) -> tuple[float, float, float]:
        return (-self.c_sky, 0.0, 0.0)


class Groundhook(ControlLaw):
    """``F = +c_grd * zu'``: ground-hook on the absolute wheel velocity."""

    name = "groundhook"
    parameters = ("c_grd",)

    def __init__(self, c_grd: float = 5000.0, **options: Any) -> None:
        super().__init__(**options)
        self.c_grd = _gain("c_grd", c_grd)

    def gains(self) -> tuple[float, float, float]:
        return (0.0, self.c_grd, 0.0)


class GroundhookRoad(Groundhook):
    """``F = +c_grd * (zu' - zr')``: the paper's eq. 18, relative to the road."""

    name = "groundhook_road"

    def gains(self) -> tuple[float, float, float]:
        return (0.0, 0.0, self.c_grd)


class Hybrid(ControlLaw):
    """``F = alpha * (-c_sky zs') + (1 - alpha) * (c_grd zu')``."""

    name = "hybrid"
    parameters = ("c_sky", "c_grd", "alpha")

    def __init__(self, c_sky: float = 2500.0, c_grd: float = 5000.0, alpha: float = 0.5,
                 **options: Any) -> None:
        super().__init__(**options)
        self.c_sky = _gain("c_sky", c_sky)
        self.c_grd = _gain("c_grd", c_grd)
        alpha = _number("alpha", alpha)
        if not 0.0 <= alpha <= 1.0:
            raise LawError(f"alpha must be in [0, 1], got {alpha!r}")
        self.alpha = alpha

    def gains(self) -> tuple[float, float, float]:
        return (-self.alpha * self.c_sky, (1.0 - self.alpha) * self.c_grd, 0.0)


#: Built-in laws by name.
LAWS: dict[str, type[ControlLaw]] = {
    cls.name: cls for cls in (Passive, Skyhook, Groundhook, GroundhookRoad, Hybrid)
}
#: the built-in laws' gains(): functions of the law's attributes only (ControlLaw.float_law caches them)
_ATTRIBUTE_GAINS = frozenset(cls.gains for cls in LAWS.values())

Law = Callable[[CornerEstimate], np.ndarray]


def _import_from_here(module_name: str) -> Any:
    """``importlib.import_module``, also finding a module in the working folder (``hil run --law
    my_law:MyLaw`` beside ``my_law.py``) as ``python -m`` would, when it is not found otherwise."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        top = module_name.partition(".")[0]
        here = os.getcwd()
        if exc.name != top or here in sys.path or "" in sys.path:
            raise
        sys.path.append(here)  # after everything else: never shadows an installed module
        try:
            return importlib.import_module(module_name)
        except ModuleNotFoundError:
            sys.path.remove(here)
            raise exc from None


def _import_law(path: str) -> type:
    module_name, _, attr = path.partition(":")
    if not module_name or not attr:
        raise LawError(f"control law import path must be 'package.module:Name', got {path!r}")
    try:
        module = _import_from_here(module_name)
    except ImportError as exc:
        raise LawError(f"cannot import control law module {module_name!r}: {exc}") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise LawError(f"module {module_name!r} has no control law {attr!r}") from None


def is_firmware(name: str) -> bool:
    """Whether ``name`` names C firmware (``firmware:PATH`` or a path ending in ``.so``)."""
    return name.startswith("firmware:") or name.endswith(".so")


#: options every built-in law takes besides its gains
_OPTIONS = ("semi_active", "f_max")


def law_gains(cls: Any) -> tuple[list[str], list[str]] | None:
    """``(gains, required)``: the keyword arguments the law class ``cls`` takes, in order, and
    those without a default; ``None`` when it takes any keyword (``**kwargs``) or has no
    signature. A built-in law's are its :attr:`ControlLaw.parameters` and the options."""
    if isinstance(cls, type) and issubclass(cls, ControlLaw):
        return [*cls.parameters, *_OPTIONS], []
    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    named = [p for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    return [p.name for p in named], [p.name for p in named if p.default is p.empty]


def _check_gains(name: str, cls: Any, gains: dict[str, Any]) -> None:
    """One line for a gain the law does not have or a required gain not given, listing its gains."""
    known = law_gains(cls)
    if known is None:
        return
    takes, required = known
    listed = f"its gains: {', '.join(takes)}" if takes else "it takes no gains"
    unknown = [g for g in gains if g not in takes]
    if unknown:
        which = "gain" if len(unknown) == 1 else "gains"
        raise LawError(f"control law {name!r} has no {which} {', '.join(map(repr, unknown))}; {listed}")
    missing = [g for g in required if g not in gains]
    if missing:
        which = "gain" if len(missing) == 1 else "gains"
        raise LawError(f"control law {name!r} needs the {which} {', '.join(map(repr, missing))} "
                       f"(--gain NAME=VALUE); {listed}")


def make_law(name: str, **gains: Any) -> Law:
    """Build a control law by registry name, import path ``package.module:Name``, or C
    firmware ``firmware:PATH`` / ``PATH.so`` (:class:`ecu.firmware.FirmwareLaw`).

    Raises
    ------
    LawError
        For an unknown name, an unknown gain or a bad value, in one line.
    """
    if is_firmware(name):
        from .firmware import FirmwareLaw  # ctypes only when firmware is asked for

        return FirmwareLaw(name.removeprefix("firmware:"), **gains)
    if ":" in name:
        cls: Any = _import_law(name)
    else:
        try:
            cls = LAWS[name]
        except KeyError:
            raise LawError(f"unknown control law {name!r}; choose from {sorted(LAWS)}") from None
    if not callable(cls):
        raise LawError(f"control law {name!r} is not a class or function (it is {cls!r})")
    _check_gains(name, cls, gains)
    try:
        law = cls(**gains)
    except TypeError as exc:  # a type error inside the law's own constructor
        raise LawError(f"control law {name!r}: {exc}") from None
    if not callable(law):
        raise LawError(f"control law {name!r} is not callable with a CornerEstimate")
    return law


def describe_law(law: Law) -> dict[str, Any]:
    """A JSON-ready description of any law (built-in or user)."""
    describe = getattr(law, "describe", None)
    if callable(describe):
        return dict(describe())
    cls = type(law)
    return {"law": f"{cls.__module__}:{cls.__qualname__}"}


def linear_gains(law: Law) -> tuple[float, float, float] | None:
    """The law's ``(g_body, g_wheel, g_tire)`` if it is exactly linear, else ``None``."""
    if isinstance(law, ControlLaw) and law.is_linear:
        return law.gains()
    return None
