"""The plant node's configuration: one typed, checked dataclass, the only home of its defaults.

Its flags (``hil plant``), the keys of a scenario file and the file a plant process is given
are all generated from these fields (:mod:`hil_suspension.runtime.options`). Values that
belong to the wire (the step, scaling, ranges) are the DBC's and are not here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, ClassVar

from hil_suspension.dbc import Contract
from hil_suspension.dbc.datasheet import BODY_NOISE_DENSITY, WHEEL_NOISE_DENSITY
from hil_suspension.dbc.values import ConfigError, check_int, check_number
from hil_suspension.runtime.options import option
from hil_suspension.runtime.rt import RtConfig

from .actuator import Actuator, wire_bounds
from .faults import KINDS, Fault, fault_from_mapping, parse_fault
from .params import HALF_CARS, HalfCarParams, ParameterError
from .road import make_road

MODES = ("lockstep", "realtime")

#: seconds at the start of a run left out of its vehicle metrics (the plant's and the offline
#: twin's) and of the estimator error, when no settle time is given: the estimator's start-up.
#: Measured (issue 14) on ground-hook, 5 mg bias, 12 s: the loop-twin RMS difference of the front
#: suspension travel per 1 s window is 6.0, 15.7, 12.6, 10.8, 9.2, 5.0, 4.9, 2.5, 2.0, 1.5, 1.1,
#: 0.7 mm; it is down to a few per cent of the travel only after 8 to 10 s.
DEFAULT_SETTLE_S = 10.0


def vehicle_params(variant: str, params: Mapping[str, float] | None = None) -> HalfCarParams:
    """``HALF_CARS[variant]`` with ``params`` (``{'ms': 1300.0}``) applied, each a finite number."""
    if variant not in HALF_CARS:
        raise ConfigError(f"variant must be one of {sorted(HALF_CARS)}, got {variant!r}")
    names = [f.name for f in fields(HalfCarParams)]
    for key, value in (params or {}).items():
        if key not in names:
            raise ParameterError(f"vehicle parameter {key!r} is not a HalfCarParams field; choose from {names}")
        check_number(value, f"vehicle parameter {key}", error=ParameterError)
    return replace(HALF_CARS[variant], **dict(params or {}))


def settle_error(settle: float, duration: float, label: str, duration_from: str = "") -> str:
    """The error of a settle time not shorter than the run, beginning with ``label``
    (``duration_from``: where the duration was set, ``', --duration'``)."""
    return (f"{label} must be less than the duration ({duration:g} s{duration_from}): the metrics are over "
            f"the time after it, got {settle:g} s")


def _choice(value: Any, name: str, choices: list[str]) -> None:
    if value not in choices:
        raise ConfigError(f"{name} must be one of {choices}, got {value!r}")


def as_fault(item: Any) -> Fault:
    """A :class:`Fault` from itself, its ``--fault`` text or its scenario table."""
    if isinstance(item, Fault):
        return item
    if isinstance(item, str):
        return parse_fault(item)
    return fault_from_mapping(item)


@dataclass(frozen=True)
class PlantConfig:
    """What the plant simulates and how it runs (``hil plant --help`` lists the same)."""

    variant: str = option("iwm", flag="--variant", kind="str", choices=sorted(HALF_CARS), help="vehicle")
    params: dict[str, float] = option(flag="--param", kind="pairs", factory=dict, metavar="NAME=VALUE",
                                      help="vehicle parameter over the variant's, repeatable (e.g. ms=1300); "
                                           f"NAME: {', '.join(f.name for f in fields(HalfCarParams))} (SI units)")
    road: str = option("paper", flag="--road", kind="str", help="road spec: paper, iso:C, bump, ...")
    speed: float = option(20.0, flag="--speed", help="forward speed", unit="m/s")
    seed: int = option(0, flag="--seed", kind="int", help="road seed")
    duration: float = option(30.0, flag="--duration", help="simulated time", unit="s")
    mode: str = option("lockstep", flag="--mode", kind="str", choices=MODES, help="lockstep or realtime")
    force_limit: float | None = option(None, flag="--force-limit", unit="N",
                                       help="actuator force limit (default: the DBC's FORCE_F/FORCE_R range, "
                                            "which also bounds a larger limit)")
    actuator_tau: float = option(0.0, flag="--actuator-tau", help="actuator lag time constant", unit="s")
    body_noise: float = option(BODY_NOISE_DENSITY, flag="--body-noise", help="body accelerometer noise",
                               unit="g/sqrt(Hz)")
    wheel_noise: float = option(WHEEL_NOISE_DENSITY, flag="--wheel-noise", help="wheel accelerometer noise",
                                unit="g/sqrt(Hz)")
    bias_mg: float = option(0.0, flag="--bias-mg", help="accelerometer bias (+ front, - rear)", unit="mg")
    sensor_seed: int = option(1, flag="--sensor-seed", kind="int", help="sensor noise seed")
    height: bool = option(True, flag="--height", kind="bool",
                          help="send the ride-height frame (the ECU's velocity road model needs it; --no-height: "
                               "accelerometers only, the ECU then falls back to its displacement road model)")
    command_timeout: int = option(3, flag="--command-timeout", kind="int",
                                  help="cycles without a valid command before the force goes to zero")
    lockstep_timeout: float = option(5.0, flag="--lockstep-timeout", unit="s",
                                     help="time to wait for a command in lock-step before giving up")
    #: None: :data:`DEFAULT_SETTLE_S`, and in a run not longer than it the metrics cover the whole run
    #: (given, it must be shorter than the duration); see :meth:`settle_s`
    settle: float | None = option(None, flag="--settle", unit="s",
                                  help="start of the run left out of the vehicle metrics (over CAN and "
                                       "offline alike) and of the estimator error: the estimator's "
                                       f"start-up (default {DEFAULT_SETTLE_S:g} s; a run not longer than "
                                       "that has its metrics over the whole run)")
    faults: tuple[Fault, ...] = option(flag="--fault", kind="list", factory=tuple,
                                       metavar="KIND@START[+DURATION][:PARAMS]",
                                       help="inject a fault from START s for DURATION s (default: to the "
                                            "end), repeatable, e.g. drop@2+0.5:30,axle=rear; KIND: "
                                            f"{', '.join(KINDS)}")
    fault_seed: int = option(0, flag="--fault-seed", kind="int", help="seed of the random faults (drop, noise)")
    dbc: str | None = option(None, flag="--dbc", kind="path", metavar="FILE", help="DBC file (default: the packaged suspension.dbc)")
    secoc_key: str | None = option(None, flag="--key", kind="path", metavar="FILE",
                                   help="SecOC key file of the plant-ECU pair (hil keys new FILE); a secured "
                                        "contract needs one, its freshness values are kept beside it")
    result: str | None = option(None, flag="--result", kind="path", metavar="FILE",
                                help="write the plant's report and records here (.npz)")
    rt: RtConfig = option(flag=None, kind="config", factory=RtConfig, help="real-time scheduling of the node")

    #: each field's own check, ``check(value, label)``: one error line that begins with ``label``
    #: (the field's name here; hil plant's flag or a scenario's key where those set it)
    CHECKS: ClassVar[dict[str, Callable[[Any, str], Any]]] = {
        "variant": lambda v, n: _choice(v, n, sorted(HALF_CARS)),
        "speed": lambda v, n: check_number(v, n, unit="m/s", positive=True),
        "duration": lambda v, n: check_number(v, n, unit="s", positive=True),
        "force_limit": lambda v, n: v is None or check_number(v, n, unit="N", positive=True),
        "actuator_tau": lambda v, n: check_number(v, n, unit="s", nonnegative=True),
        "body_noise": lambda v, n: check_number(v, n, unit="g/sqrt(Hz)", nonnegative=True),
        "wheel_noise": lambda v, n: check_number(v, n, unit="g/sqrt(Hz)", nonnegative=True),
        "bias_mg": lambda v, n: check_number(v, n, unit="mg"),
        "command_timeout": lambda v, n: check_int(v, n, low=1),
        "lockstep_timeout": lambda v, n: check_number(v, n, unit="s", positive=True),
        "settle": lambda v, n: v is None or check_number(v, n, unit="s", nonnegative=True),
        "mode": lambda v, n: _choice(v, n, list(MODES)),
    }

    def __post_init__(self) -> None:
        for name, check in self.CHECKS.items():
            check(getattr(self, name), name)
        if self.settle is not None and not self.settle < self.duration:
            raise ConfigError(settle_error(self.settle, self.duration, "settle"))
        vehicle_params(self.variant, self.params)  # each parameter known, finite and physical
        make_road(self.road, speed=self.speed, seed=self.seed)
        object.__setattr__(self, "params", {k: float(v) for k, v in self.params.items()})
        object.__setattr__(self, "faults", tuple(as_fault(f) for f in self.faults))

    def settle_s(self) -> float:
        """The settle time asked for: :attr:`settle`, or :data:`DEFAULT_SETTLE_S` when not given
        (a run not longer than it has metrics over the whole run:
        :func:`~hil_suspension.plant.metrics.metrics_settle`)."""
        return DEFAULT_SETTLE_S if self.settle is None else float(self.settle)

    def vehicle(self) -> HalfCarParams:
        """The half car simulated: the variant with :attr:`params` applied."""
        return vehicle_params(self.variant, self.params)

    def actuator(self, contract: Contract) -> Actuator:
        """The plant's actuators on ``contract``'s wire.

        Their force is always bounded by the DBC range of ``FORCE_F`` / ``FORCE_R``
        (:func:`~hil_suspension.plant.actuator.wire_bounds`; the wire cannot carry more, and the
        plant rejects a command outside it), so with :attr:`force_limit` None that range is the
        limit; an explicit :attr:`force_limit` is kept as given and the tighter of the two wins.
        """
        return Actuator(self.force_limit, self.actuator_tau, wire_bounds(contract))
