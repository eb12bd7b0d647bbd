"""The ECU node's configuration: one typed, checked dataclass, the only home of its defaults.

The estimator's defaults are issue 14's "after" configuration (:data:`AFTER_ECU`, with the plant's
ride height, on by default; :data:`~hil_suspension.sim.estimation.AFTER`): the *velocity* road model
started at ISO 8608 class C, 20 m/s (:data:`~ecu.road_models.VELOCITY_START`), its intensity learnt
online (:mod:`ecu.adaptive`, windows of 1024 updates), model error 1e-7 (m/s^2)^2/Hz, the ride height
used as it comes, the event step of :mod:`ecu.fading` (limit 25) for bumps and held steps, and the
fall-back to the displacement model of 10 mm, 25 ms when no ride height comes within ``height_timeout``
(:mod:`ecu.model_switch`). In ``hil estimate`` it passes 44 of 45 cases against the former defaults' 6;
over CAN in real time (``hil run --mode realtime --duration 60 --rt-priority 50``) it fell back 2 times
while the plant ran, against 18 with the former defaults in the same hour. The former defaults ("today"
in issue 14: the displacement model of 10 mm, 25 ms, fixed, model error 1e-6, no event step) are
``--road-model displacement --road-adapt-every 0 --model-psd 1e-6 --fade 0``.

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
from .model_switch import HEIGHT_TIMEOUT
from .road_models import KINDS, ROAD_STD, ROAD_TAU, VELOCITY_START, RoadModel
from .laws import is_firmware, make_law

MODES = ("lockstep", "realtime")
#: the white model error on the accelerations the ECU assumes by default, (m/s^2)^2/Hz (the "after"
#: the white model error on the accelerations of issue 14's "after" configuration, (m/s^2)^2/Hz (the
#: default, ``model_psd``, is the former 1e-6: ecu.estimator.ACCEL_MODEL_PSD)
MODEL_PSD = 1e-7
#: the channel groups the ECU's adaptation scales: the road's only (the body's model error scaled up to
#: its limit, 1000x, in a 12 s hil run on the paper road, body NIS 2.4-2.9 at any scale, body-velocity
#: error 32-58 %; fixed: 3.5 %)
ADAPT_GROUPS = ("road",)
#: the "after" configuration's event step: the wheel channels' y^2/S above which an update is made again
#: with a tyre-deflection jump (``--fade``; ecu.fading): 25, a 5-sigma innovation (p = 5.7e-7
#: per channel and update for a consistent filter). Measured with the jump at mid-step, ``hil estimate --duration
#: 30``: the paper road's body-velocity error 0.5-1.7 % at 25 against 3.4-8.6 % at 100, the bump's 0.9-2.5 %
#: against 0.9-8.4 %, every other case the same. (Before the mid-step form, with the body's scale adapting too,
#: 25 had made that scale run away on the paper road, 300x, 14.4 %.)
FADE = 25.0
#: issue 14's "after" configuration as EcuConfig values (with the plant's ``height``): ``EcuConfig(**AFTER_ECU)``
AFTER_ECU: dict[str, Any] = {"road_model": "velocity", "road_adapt_every": ADAPT_EVERY, "model_psd": MODEL_PSD,
                             "fade": FADE}


def _bad_choice(value: Any, name: str, choices: tuple[str, ...] = MODES) -> None:
    raise ConfigError(f"{name} must be one of {list(choices)}, got {value!r}")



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
    road_model: str = option("velocity", flag="--road-model", kind="str", choices=KINDS,
                             help="the estimator's road state: velocity (started at ISO C, 20 m/s; needs the "
                                  "ride height, falls back to displacement without it) or displacement "
                                  "(the road height, std and tau below); the fall-back is the displacement model of 10 mm, 25 ms")
    road_std: float = option(ROAD_STD, flag="--road-std", unit="m",
                             help="assumed road height std (the displacement model)")
    road_tau: float = option(ROAD_TAU, flag="--road-tau", unit="s",
                             help="assumed road correlation time of the displacement model "
                                  "(0.025 suits the paper road; ~0.5 ISO roads)")
    road_adapt_every: int = option(ADAPT_EVERY, flag="--road-adapt-every", kind="int", metavar="UPDATES",
                                   help="learn the road's intensity from the innovations (covariance matching) "
                                        "over windows of this many updates; 0: keep the road model fixed")
    road_adapt_band: float = option(ADAPT_BAND, flag="--road-adapt-band", metavar="FRACTION",
                                    help="the road model changes only while a channel group's NIS ratio is "
                                         "farther than this from 1")
    model_psd: float = option(MODEL_PSD, flag="--model-psd", unit="(m/s^2)^2/Hz", metavar="PSD",
                              help="assumed white model error on the body's and wheels' accelerations")
    height_timeout: float = option(HEIGHT_TIMEOUT, flag="--height-timeout", unit="s",
                                   help="with the velocity road model: no ride height for this long and the "
                                        "estimator falls back to the displacement model (0: never)")
    fade: float = option(FADE, flag="--fade", metavar="Q",
                         help="a wheel innovation's y^2/S above this redoes the update with a jump of that "
                              "tyre deflection (a road event; 0: off)")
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
        "road_model": lambda v, n: v in KINDS or _bad_choice(v, n, KINDS),
        "model_psd": lambda v, n: check_number(v, n, nonnegative=True),
        "height_timeout": lambda v, n: check_number(v, n, unit="s", nonnegative=True),
        "fade": lambda v, n: check_number(v, n, nonnegative=True),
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
                                        "road_adapt_band": "ECU road_adapt_band", "road_model": "ECU road_model",
                                        "model_psd": "ECU model_psd", "height_timeout": "ECU height_timeout",
                                        "fade": "ECU fade"}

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
        (:data:`~ecu.road_models.VELOCITY_START`, or the displacement :class:`~ecu.road_models.RoadModel` of
        ``road_std``, ``road_tau``), ``accel_model_psd``, ``adapt`` (``None`` when ``road_adapt_every`` is 0:
        a fixed model), ``height_timeout`` (the velocity model's fall-back; ``None`` when 0) and ``fade`` (the
        event step of :mod:`ecu.fading`; ``None`` when 0)."""
        adapt = None if self.road_adapt_every == 0 else AdaptConfig(self.road_adapt_every, self.road_adapt_band,
                                                                     groups=ADAPT_GROUPS)
        road = VELOCITY_START if self.road_model == "velocity" else RoadModel(self.road_std, self.road_tau)
        return {"road_model": road, "accel_model_psd": self.model_psd, "adapt": adapt,
                "height_timeout": self.height_timeout or None, "fade": self.fade or None}
