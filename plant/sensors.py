"""Sensor models: accelerometers (white noise from the noise density, constant bias) and the ride
height (white noise of the datasheet's RMS), seeded.

A MEMS accelerometer sampled at ``fs`` with noise density ``nd`` (g/sqrt(Hz)) and
an anti-alias bandwidth of ``fs/2`` has per-sample noise ``sigma = nd g sqrt(fs/2)``.
Range (saturation) and quantisation are the wire's: the reading is encoded with
the DBC scaling, which rounds to the signal's resolution and saturates at its
limits (counted by the codec), as the sensor's own ADC would.

The ride-height sensors (:class:`HeightSensors`) read the suspension deflection with white noise of
:data:`~hil_suspension.dbc.datasheet.HEIGHT_NOISE_STD` per sample; the wire rounds it to the DBC's
resolution. Their generator is seeded apart from the accelerometers' (``seed`` + :data:`HEIGHT_SEED_OFFSET`),
so turning the ride height on leaves the accelerometer readings as they were.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil_suspension.dbc.datasheet import BODY_NOISE_DENSITY, HEIGHT_NOISE_STD, WHEEL_NOISE_DENSITY

from .params import GRAVITY, ParameterError

#: order of the four accelerometers in every array of this module
ACCEL_NAMES = ("body_front", "body_rear", "wheel_front", "wheel_rear")
#: the ride-height sensors' generator is seeded with the configuration's seed plus this
HEIGHT_SEED_OFFSET = 0x5EED


@dataclass(frozen=True, slots=True)
class AccelSpec:
    """One accelerometer: noise density (g/sqrt(Hz)) and bias (m/s^2)."""

    noise_density: float
    bias: float = 0.0

    def __post_init__(self) -> None:
        if not self.noise_density >= 0:
            raise ParameterError(f"noise density must be >= 0 g/sqrt(Hz), got {self.noise_density!r}")


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """The plant's four accelerometers (defaults: typical automotive MEMS parts)."""

    body_density: float = BODY_NOISE_DENSITY
    wheel_density: float = WHEEL_NOISE_DENSITY
    body_bias: float = 0.0  # m/s^2, applied to both body sensors with opposite signs front/rear
    wheel_bias: float = 0.0
    seed: int = 1
    height_std: float = HEIGHT_NOISE_STD  # ride-height noise, m RMS per sample

    def __post_init__(self) -> None:
        if not self.height_std >= 0:
            raise ParameterError(f"ride-height noise must be >= 0 m, got {self.height_std!r}")

    def specs(self) -> tuple[AccelSpec, ...]:
        return (
            AccelSpec(self.body_density, self.body_bias),
            AccelSpec(self.body_density, -self.body_bias),
            AccelSpec(self.wheel_density, self.wheel_bias),
            AccelSpec(self.wheel_density, -self.wheel_bias),
        )


class Accelerometers:
    """Noisy readings of the four accelerations, one call per sample (pure, seeded)."""

    def __init__(self, config: SensorConfig, dt: float) -> None:
        specs = config.specs()
        self.sigma = np.array([s.noise_density * GRAVITY * np.sqrt(0.5 / dt) for s in specs])
        self.bias = np.array([s.bias for s in specs])
        self._rng = np.random.default_rng(config.seed)

    def read(self, true_accel: np.ndarray) -> np.ndarray:
        """``true + bias + N(0, sigma^2)`` for ``[body_f, body_r, wheel_f, wheel_r]``."""
        return true_accel + self.bias + self.sigma * self._rng.standard_normal(4)


class HeightSensors:
    """Noisy readings of the front and rear suspension deflection (m), one call per frame (pure, seeded)."""

    def __init__(self, config: SensorConfig) -> None:
        self.sigma = float(config.height_std)
        self._rng = np.random.default_rng(config.seed + HEIGHT_SEED_OFFSET)

    def read(self, true_defl: np.ndarray) -> np.ndarray:
        """``true + N(0, sigma^2)`` for ``[front, rear]``."""
        return np.asarray(true_defl, dtype=float) + self.sigma * self._rng.standard_normal(2)
