"""The ECU node's configuration: one typed, checked dataclass, the only home of its defaults.

Its flags (``hil ecu``), the ``[law]`` and ``[ecu]`` keys of a scenario file and the file an
ECU process is given are all generated from these fields
(:mod:`hil_suspension.runtime.options`). The cycle time and the signal scaling are the DBC's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

from hil_suspension.dbc.datasheet import BODY_NOISE_DENSITY, WHEEL_NOISE_DENSITY
from hil_suspension.dbc.values import ConfigError, check_int, check_number
from hil_suspension.runtime.options import option
from hil_suspension.runtime.rt import RtConfig

from .adaptive import ADAPT_BAND, ADAPT_EVERY, AdaptConfig
from .road_models import ROAD_STD, ROAD_TAU, RoadModel
from .laws import is_firmware, make_law

MODES = ("lockstep", "realtime")


def _bad_choice(value: Any, name: str) -> None:
    raise ConfigError(f"{name} must be one of {list(MODES)}, got {value!r}")



@dataclass(frozen=True)
class EcuConfig:
    """What the ECU runs and assumes (``hil ecu --help`` lists the same)."""

    law: str = option("skyhook", flag="--law", kind="str",
                      help="control law name or import path package.module:Name")
    gains: dict[str, float] = option(flag="--gain", kind="pairs", factory=dict, metavar="NAME=VALUE",
                                     help="law parameter, repeatable (e.g. c_sky=2500)")
    mode: str = option("lockstep", flag="--mode", kind="str", choices=MODES, help="lockstep or realtime")
    timeout_cycles: int = option(3, flag="--timeout-cycles", kind="int",
                                 help="missing sensor cycles before passive fallback")
    recover_cycles: int = option(3, flag="--recover-cycles", kind="int", help="good cycles before leaving the fallback")
    stuck_count: int | None = option(None, flag="--stuck-count", kind="int",
                                     help="identical accelerometer readings in a row that flag a stuck sensor "
                                          "(none: from the assumed noise, 7 body / 8 wheel; 0: off)")
    nis_limit: float | None = option(None, flag="--nis-limit",
                                     help="innovation NIS above which a set is implausible (none: off)")
    nis_cycles: int = option(2, flag="--nis-cycles", kind="int", help="cycles in a row above --nis-limit")
    body_density: float = option(BODY_NOISE_DENSITY, flag="--body-noise", unit="g/sqrt(Hz)", metavar="NOISE",
                                 help="assumed body accelerometer noise")
    wheel_density: float = option(WHEEL_NOISE_DENSITY, flag="--wheel-noise", unit="g/sqrt(Hz)", metavar="NOISE",
                                  help="assumed wheel accelerometer noise")
    road_std: float = option(ROAD_STD, flag="--road-std", unit="m", help="assumed road height std")
    road_tau: float = option(ROAD_TAU, flag="--road-tau", unit="s",
                             help="assumed road correlation time (0.025 suits the paper road; ~0.5 ISO roads)")
    road_adapt_every: int = option(0, flag="--road-adapt-every", kind="int", metavar="UPDATES",
                                   help="learn the road's intensity from the innovations (covariance matching) "
                                        f"over windows of this many updates (e.g. {ADAPT_EVERY}), from --road-std "
                                        "as the start; 0: keep the road model fixed (its NIS matches, its body "
                                        "velocity is worse on ISO roads)")
    road_adapt_band: float = option(ADAPT_BAND, flag="--road-adapt-band", metavar="FRACTION",
                                    help="the road model changes only while a channel group's NIS ratio is "
                                         "farther than this from 1")
    capacity: int = option(1_200_000, flag="--capacity", kind="int", help="ECU cycles kept in the records, the last ones "
                                  "(a ring; the report says which; fault detections are logged for the whole run)")
    dbc: str | None = option(None, flag="--dbc", kind="path", metavar="FILE", help="DBC file (default: the packaged suspension.dbc)")
    secoc_key: str | None = option(None, flag="--key", kind="path", metavar="FILE",
                                   help="SecOC key file of the plant-ECU pair (hil keys new FILE); a secured "
                                        "contract needs one, its freshness values are kept beside it")
    result: str | None = option(None, flag="--result", kind="path", metavar="FILE",
                                help="write the ECU's report and records here (.npz)")
    dtc_memory: str | None = option(None, flag="--dtc-memory", kind="path", metavar="PATH",
                                    help="the ECU's fault memory (DTCs, JSON; default ecu.dtc.json beside --result): "
                                         "a later run on the same file is its next operation cycle")
    rt: RtConfig = option(flag=None, kind="config", factory=RtConfig, help="real-time scheduling of the node")

    #: each field's own check, ``check(value, label)``: one error line that begins with ``label``
    #: (:data:`LABELS` here; hil ecu's flag or a scenario's key where those set it)
    CHECKS: ClassVar[dict[str, Callable[[Any, str], Any]]] = {
        "mode": lambda v, n: v in MODES or _bad_choice(v, n),
        "timeout_cycles": lambda v, n: check_int(v, n, low=1),
        "recover_cycles": lambda v, n: check_int(v, n, low=1),
        "stuck_count": lambda v, n: v is None or check_int(v, n, low=0),
        "nis_limit": lambda v, n: v is None or check_number(v, n, positive=True),
        "nis_cycles": lambda v, n: check_int(v, n, low=1),
        "body_density": lambda v, n: check_number(v, n, unit="g/sqrt(Hz)", nonnegative=True),
        "wheel_density": lambda v, n: check_number(v, n, unit="g/sqrt(Hz)", nonnegative=True),
        "road_std": lambda v, n: check_number(v, n, unit="m", positive=True),
        "road_tau": lambda v, n: check_number(v, n, unit="s", positive=True),
        "road_adapt_every": lambda v, n: v == 0 or check_int(v, n, low=64),
        "road_adapt_band": lambda v, n: check_number(v, n, nonnegative=True),
        "capacity": lambda v, n: check_int(v, n, low=1),
    }
    #: the names the checks use when a field is not set by a flag or a key
    LABELS: ClassVar[dict[str, str]] = {"body_density": "ECU body_noise", "wheel_density": "ECU wheel_noise",
                                        "road_std": "ECU road_std", "road_tau": "ECU road_tau",
                                        "road_adapt_every": "ECU road_adapt_every",
                                        "road_adapt_band": "ECU road_adapt_band"}

    def __post_init__(self) -> None:
        for name, check in self.CHECKS.items():
            check(getattr(self, name), self.LABELS.get(name, name))
        for name, value in self.gains.items():
            check_number(value, f"gain {name}")
        object.__setattr__(self, "gains", {k: float(v) for k, v in self.gains.items()})
        if not is_firmware(self.law):
            make_law(self.law, **self.gains)  # an unknown law or gain is an error here, before any run

    def estimator_options(self) -> dict[str, Any]:
        """The :class:`~ecu.estimator.Estimator` keyword arguments of the road model: ``road_model``
        (the displacement :class:`~ecu.road_models.RoadModel` of ``road_std``, ``road_tau``) and ``adapt``
        (``None`` when ``road_adapt_every`` is 0: a fixed model)."""
        adapt = None if self.road_adapt_every == 0 else AdaptConfig(self.road_adapt_every, self.road_adapt_band)
        return {"road_model": RoadModel(self.road_std, self.road_tau, "displacement"), "adapt": adapt}
