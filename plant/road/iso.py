"""ISO 8608 random roads: the class PSD (:func:`iso_psd`) and its random-phase FFT synthesis
(:class:`IsoRoad`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from .base import SNAP, Road, RoadError, check_positive, check_seed, integer_shift

__all__ = ["ISO_N0", "ISO_GD_N0", "ISO_PRE_HISTORY_S", "iso_psd", "IsoRoad"]

#: ISO 8608 reference spatial frequency n0 in cycles/m.
ISO_N0 = 0.1
#: ISO 8608 geometric-mean displacement PSD Gd(n0) in m^3 (one-sided) for classes A..H.
ISO_GD_N0 = {c: g * 1e-6 for c, g in zip("ABCDEFGH", (16, 64, 256, 1024, 4096, 16384, 65536, 262144))}

#: Seconds of road history before t = 0 that the ISO realisation always contains, so the front
#: profile does not change with the delays asked for as long as they stay below this.
ISO_PRE_HISTORY_S = 5.0


def iso_psd(f: ArrayLike, road_class: str, speed: float, n_min: float = 0.011,
            n_max: float = 2.83) -> np.ndarray:
    """One-sided temporal displacement PSD of an ISO 8608 road.

    With the spatial PSD :math:`G_d(n) = G_d(n_0)(n/n_0)^{-2}` and :math:`n = f/v`,
    :math:`G(f) = G_d(f/v)/v`:

    .. math:: G(f) = \\frac{G_d(n_0)\\,n_0^2\\,v}{f^2}, \\qquad n_{min} v \\le f \\le n_{max} v,

    and 0 outside that band.

    Parameters
    ----------
    f : array_like
        Temporal frequency in Hz.
    road_class : str
        'A' .. 'H'.
    speed : float
        :math:`v` in m/s.
    n_min, n_max : float
        Spatial band in cycles/m.

    Returns
    -------
    ndarray
        :math:`G(f)` in m^2/Hz.

    Examples
    --------
    >>> round(float(iso_psd(2.0, 'C', 20.0)), 12)   # 256e-6 * 0.01 * 20 / 4
    1.28e-05
    """
    gd0 = _iso_gd0(str(road_class).upper())
    speed = check_positive("iso", "speed", speed)
    f = np.asarray(f, dtype=float)
    in_band = (f >= n_min * speed) & (f <= n_max * speed)
    with np.errstate(divide="ignore"):
        g = gd0 * ISO_N0**2 * speed / np.where(in_band, f, 1.0) ** 2
    return np.where(in_band, g, 0.0)


def _iso_gd0(road_class: str) -> float:
    try:
        return ISO_GD_N0[road_class]
    except KeyError:
        raise RoadError(f"unknown ISO 8608 road class {road_class!r}; choose from "
                        f"{list(ISO_GD_N0)}") from None


@dataclass(frozen=True)
class IsoRoad(Road):
    """ISO 8608 random road by random-phase FFT (harmonic superposition) synthesis.

    The front profile is a sum of cosines on the FFT grid :math:`f_k = k\\,\\Delta f`,
    :math:`\\Delta f = 1/(N\\,dt)`, with deterministic amplitudes and uniform random phases,

    .. math:: z_r(t) = \\sum_k A_k \\cos(2\\pi f_k t + \\varphi_k), \\qquad
              \\frac{A_k^2}{2} = \\int_{f_k - \\Delta f/2}^{f_k + \\Delta f/2} G(f)\\,df
              \\approx G(f_k)\\,\\Delta f,

    i.e. :math:`A_k = \\sqrt{2 G \\Delta f}`, the power of each bin being the exact integral of the
    target PSD :func:`iso_psd` over the bin (clipped to the band). Its one-sided PSD therefore
    equals :math:`G(f)` in expectation over the phases and its mean-square over one period equals
    :meth:`variance` (up to the part of the band below :math:`\\Delta f/2` or above the Nyquist
    frequency, which a grid of that length and step cannot carry).

    It is computed as ``irfft(X, N)`` with :math:`X_k = (N/2) A_k e^{j\\varphi_k}`. The grid holds
    ``max(max(delays), 5 s)`` of history before t = 0, so the front profile is the same for a
    quarter car and a half car. A delay of a whole number of steps is an index shift; any other
    delay *d* is applied exactly in the spectrum, :math:`X_k e^{-j 2\\pi f_k d}`.

    Parameters
    ----------
    road_class : str
        ISO 8608 class 'A' .. 'H'.
    speed : float
        Forward speed in m/s.
    seed : int
        Seed of the phases.
    n_min, n_max : float
        Spatial frequency band in cycles/m (default 0.011 .. 2.83, wavelengths 91 m .. 0.35 m).
    """

    name: ClassVar[str] = "iso"
    road_class: str = "C"
    speed: float = 20.0
    seed: int = 0
    n_min: float = 0.011
    n_max: float = 2.83

    def __post_init__(self) -> None:
        cls = str(self.road_class).strip().upper()
        _iso_gd0(cls)
        object.__setattr__(self, "road_class", cls)
        check_positive(self.name, "speed", self.speed)
        check_positive(self.name, "n_min", self.n_min)
        check_positive(self.name, "n_max", self.n_max)
        if self.n_max <= self.n_min:
            raise RoadError(f"road '{self.name}': n_max must be > n_min, got n_min={self.n_min!r}, "
                            f"n_max={self.n_max!r}")
        check_seed(self.name, self.seed)

    @property
    def label(self) -> str:
        return f"ISO 8608 class {self.road_class} at {self.speed:g} m/s"

    @property
    def gd_n0(self) -> float:
        """:math:`G_d(n_0)` in m^3."""
        return ISO_GD_N0[self.road_class]

    def psd(self, f: ArrayLike) -> np.ndarray:
        """Target one-sided temporal PSD :math:`G(f)` in m^2/Hz (see :func:`iso_psd`)."""
        return iso_psd(f, self.road_class, self.speed, self.n_min, self.n_max)

    def variance(self) -> float:
        """Theoretical displacement variance over the band in m^2.

        .. math:: \\sigma^2 = \\int_{n_{min}}^{n_{max}} G_d(n)\\,dn
                  = G_d(n_0)\\,n_0^2\\left(\\frac{1}{n_{min}} - \\frac{1}{n_{max}}\\right)
        """
        return self.gd_n0 * ISO_N0**2 * (1.0 / self.n_min - 1.0 / self.n_max)

    def _spectrum(self, dt: float, n: int) -> np.ndarray:
        """rfft coefficients :math:`X_k = (N/2) A_k e^{j\\varphi_k}` of an N-point realisation."""
        df = 1.0 / (n * dt)
        f = np.arange(n // 2 + 1) * df
        c = self.gd_n0 * ISO_N0**2 * self.speed  # G(f) = c / f^2
        lo = np.maximum(f - df / 2, self.n_min * self.speed)
        hi = np.minimum(f + df / 2, self.n_max * self.speed)
        power = np.zeros_like(f)  # A_k^2 / 2 = integral of G over the bin
        ok = hi > lo
        power[ok] = c * (1.0 / lo[ok] - 1.0 / hi[ok])
        power[0] = 0.0  # DC carries no random-phase cosine
        if n % 2 == 0:
            power[-1] = 0.0  # nor does the real Nyquist bin
        amplitude = np.sqrt(2.0 * power)
        phase = np.random.default_rng(int(self.seed)).uniform(0.0, 2.0 * np.pi, f.size)
        return 0.5 * n * amplitude * np.exp(1j * phase)

    def _profiles(self, dt: float, n_steps: int, delays: np.ndarray) -> np.ndarray:
        pre = max(int(np.ceil(delays.max() / dt * (1 - SNAP))), int(np.ceil(ISO_PRE_HISTORY_S / dt)))
        from scipy import fft as _fft  # lazy: scipy.fft is a fifth of a node's start-up

        n = _fft.next_fast_len(n_steps + 1 + pre, real=True)
        spectrum = self._spectrum(dt, n)
        k = np.arange(n_steps + 1)
        out = np.empty((delays.size, n_steps + 1))
        front = None
        for i, d in enumerate(delays):
            m = integer_shift(d, dt)
            if m is not None:
                if front is None:
                    front = _fft.irfft(spectrum, n)
                out[i] = front[(k - m) % n]  # z(t) is N dt periodic: negative times wrap
            else:
                f = np.arange(spectrum.size) / (n * dt)
                out[i] = _fft.irfft(spectrum * np.exp(-2j * np.pi * f * d), n)[k]
        return out
