"""ISO 2631-1 frequency weighting Wk (vertical whole-body vibration, seated).

The weighting is the product of four analog filters defined in ISO 2631-1:1997, Annex A,
with the angular frequencies :math:`\\omega_i = 2\\pi f_i`:

band limiting high-pass (2nd-order Butterworth, :math:`f_1 = 0.4` Hz)

.. math:: H_h(s) = \\frac{1}{1 + \\sqrt{2}\\,\\omega_1/s + (\\omega_1/s)^2}
          = \\frac{s^2}{s^2 + \\sqrt{2}\\,\\omega_1 s + \\omega_1^2}

band limiting low-pass (2nd-order Butterworth, :math:`f_2 = 100` Hz)

.. math:: H_l(s) = \\frac{1}{1 + \\sqrt{2}\\,s/\\omega_2 + (s/\\omega_2)^2}

acceleration-velocity transition (:math:`f_3 = f_4 = 12.5` Hz, :math:`Q_4 = 0.63`)

.. math:: H_t(s) = \\frac{1 + s/\\omega_3}{1 + s/(Q_4\\omega_4) + (s/\\omega_4)^2}

upward step (:math:`f_5 = 2.37` Hz, :math:`Q_5 = 0.91`, :math:`f_6 = 3.35` Hz, :math:`Q_6 = 0.91`)

.. math:: H_s(s) = \\frac{1 + s/(Q_5\\omega_5) + (s/\\omega_5)^2}
                        {1 + s/(Q_6\\omega_6) + (s/\\omega_6)^2}
                   \\left(\\frac{\\omega_5}{\\omega_6}\\right)^2

and :math:`W_k(s) = H_h H_l H_t H_s`. Its magnitude reproduces the Wk column of
ISO 2631-1 Table 3 to within 0.3 % from 0.1 Hz to 100 Hz (checked in the tests).

The digital filter is the bilinear transform of each second-order section, prewarped at that
section's own characteristic frequency (clipped to ``fs / 4``). At ``fs = 1000`` Hz it matches the
analog magnitude to within 1.4 % up to 80 Hz (plain bilinear without prewarping: 3.4 %); in
general it is within 2 % for ``f <= min(fs / 11, 100 Hz)`` when ``fs >= 200`` Hz. Above that band no
digital filter sampled at ``fs`` can follow the 100 Hz analog band limit.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike
from hil_suspension.dbc.errors import HilError

__all__ = [
    "WeightingError",
    "F1", "F2", "F3", "F4", "Q4", "F5", "Q5", "F6", "Q6",
    "wk_analog",
    "wk_magnitude",
    "wk_sos",
    "wk_filter",
    "wk_rms",
]

F1 = 0.4     # Hz, high-pass band limit
F2 = 100.0   # Hz, low-pass band limit
F3 = 12.5    # Hz, acceleration-velocity transition zero
F4 = 12.5    # Hz, acceleration-velocity transition poles
Q4 = 0.63
F5 = 2.37    # Hz, upward step zeros
Q5 = 0.91
F6 = 3.35    # Hz, upward step poles
Q6 = 0.91

_TAU = 2.0 * np.pi


class WeightingError(HilError, ValueError):
    """Bad argument to a weighting function."""


def _sections() -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Analog second-order sections ``(b, a, f_char)``, polynomials in s, highest power first.

    ``f_char`` (Hz) is the frequency at which the bilinear transform of the section is prewarped.
    """
    w1, w2, w3, w4, w5, w6 = (_TAU * f for f in (F1, F2, F3, F4, F5, F6))
    sqrt2 = np.sqrt(2.0)
    return [
        # H_h = s^2 / (s^2 + sqrt2 w1 s + w1^2)
        (np.array([1.0, 0.0, 0.0]), np.array([1.0, sqrt2 * w1, w1**2]), F1),
        # H_l = w2^2 / (s^2 + sqrt2 w2 s + w2^2)
        (np.array([0.0, 0.0, w2**2]), np.array([1.0, sqrt2 * w2, w2**2]), F2),
        # H_t = (w4^2/w3 s + w4^2) / (s^2 + w4/Q4 s + w4^2)
        (np.array([0.0, w4**2 / w3, w4**2]), np.array([1.0, w4 / Q4, w4**2]), F4),
        # H_s = (s^2 + w5/Q5 s + w5^2) / (s^2 + w6/Q6 s + w6^2)   [the (w5/w6)^2 factor cancels]
        (np.array([1.0, w5 / Q5, w5**2]), np.array([1.0, w6 / Q6, w6**2]), float(np.sqrt(F5 * F6))),
    ]


def wk_analog() -> tuple[np.ndarray, np.ndarray]:
    """Analog Wk transfer function as polynomials of s.

    Returns
    -------
    b, a : ndarray
        Numerator and denominator coefficients, highest power of s first (the
        :func:`scipy.signal.freqs` convention), with :math:`W_k(s) = b(s) / a(s)`
        of order 8 / 8.

    Examples
    --------
    >>> from scipy.signal import freqs
    >>> b, a = wk_analog()
    >>> _, h = freqs(b, a, [2 * np.pi * 4.0])
    >>> round(float(abs(h[0])), 3)
    0.967
    """
    b = np.array([1.0])
    a = np.array([1.0])
    for bs, as_, _ in _sections():
        b = np.polymul(b, bs)
        a = np.polymul(a, as_)
    return np.trim_zeros(b, "f"), a


def wk_magnitude(f: ArrayLike) -> np.ndarray:
    """Analog magnitude :math:`|W_k(j 2\\pi f)|`.

    Evaluated as the product of the four sections (better conditioned than the order-8
    polynomials).

    Parameters
    ----------
    f : array_like
        Frequencies in Hz (>= 0).

    Returns
    -------
    ndarray
        Magnitude, same shape as `f`; 0 at f = 0.

    Examples
    --------
    >>> [round(float(m), 3) for m in wk_magnitude([1.0, 6.3, 63.0])]
    [0.482, 1.054, 0.186]
    """
    f = np.asarray(f, dtype=float)
    s = 1j * _TAU * f
    h = np.ones_like(s)
    for bs, as_, _ in _sections():
        h = h * np.polyval(bs, s) / np.polyval(as_, s)
    return np.abs(h)


def _check_fs(fs: float) -> float:
    fs = float(fs)
    if not np.isfinite(fs) or fs <= 0.0:
        raise WeightingError(f"sample rate must be a positive number of Hz, got {fs!r}")
    return fs


def wk_sos(fs: float) -> np.ndarray:
    """Digital Wk filter for sample rate ``fs`` as second-order sections (designed once per rate,
    see :func:`_wk_sos_cached` for the design)."""
    return _wk_sos_cached(_check_fs(fs)).copy()


@functools.lru_cache(maxsize=16)
def _wk_sos_cached(fs: float) -> np.ndarray:
    """Digital Wk filter as second-order sections for sample rate `fs`.

    Each analog section is mapped with the prewarped bilinear transform

    .. math:: s = K \\frac{z - 1}{z + 1}, \\qquad
              K = \\frac{\\omega_p}{\\tan(\\omega_p / (2 f_s))},

    where :math:`\\omega_p = 2\\pi f_p` and :math:`f_p` is the section's characteristic frequency
    (0.4, 100, 12.5 and :math:`\\sqrt{f_5 f_6}` Hz), clipped to :math:`f_s / 4`; the digital
    response then equals the analog one exactly at :math:`f_p`.

    Parameters
    ----------
    fs : float
        Sample rate in Hz.

    Returns
    -------
    ndarray, shape (4, 6)
        Sections ``[b0, b1, b2, 1, a1, a2]`` for :func:`scipy.signal.sosfilt`.

    Notes
    -----
    Within 2 % of :func:`wk_magnitude` for ``f <= min(fs / 11, 100 Hz)`` (``fs >= 200`` Hz); 1.4 % up to
    80 Hz at ``fs = 1000`` Hz.
    """
    fs = _check_fs(fs)
    rows = []
    for bs, as_, f_char in _sections():
        wp = _TAU * min(f_char, 0.25 * fs)
        k = wp / np.tan(wp / (2.0 * fs))
        # scipy's bilinear uses s = 2 fs' (z - 1)/(z + 1), so fs' = K / 2
        from scipy.signal import bilinear  # lazy: scipy.signal is a third of a node's start-up

        bz, az = bilinear(bs, as_, fs=k / 2.0)
        rows.append(np.concatenate([bz, az]) / az[0])
    return np.array(rows)


def wk_filter(signal: ArrayLike, fs: float, axis: int = -1) -> np.ndarray:
    """Apply the digital Wk weighting causally (zero initial state, :func:`scipy.signal.sosfilt`).

    Parameters
    ----------
    signal : array_like
        Acceleration samples (any unit; the output has the same unit).
    fs : float
        Sample rate in Hz.
    axis : int
        Time axis.

    Returns
    -------
    ndarray
        Weighted acceleration :math:`a_w`, same shape as `signal`.
    """
    x = np.asarray(signal, dtype=float)
    from scipy.signal import sosfilt  # lazy, as in wk_sos

    return sosfilt(wk_sos(fs), x, axis=axis)


def wk_rms(signal: ArrayLike, fs: float, settle: float = 2.0) -> float:
    """Wk-weighted RMS acceleration.

    .. math:: a_{w,\\mathrm{rms}} = \\sqrt{\\frac{1}{N - N_0}\\sum_{k=N_0}^{N-1} a_w[k]^2},
              \\qquad N_0 = \\mathrm{round}(\\mathrm{settle} \\cdot f_s)

    Parameters
    ----------
    signal : array_like, 1-D
        Acceleration samples, e.g. in m/s^2.
    fs : float
        Sample rate in Hz.
    settle : float
        Seconds discarded at the start to let the filter transient decay (the 0.4 Hz
        high-pass has a time constant of about 0.56 s). Use 0 to keep every sample.

    Returns
    -------
    float
        Weighted RMS in the unit of `signal`.

    Examples
    --------
    >>> fs = 1000.0
    >>> t = np.arange(0, 20, 1 / fs)
    >>> round(wk_rms(np.sqrt(2) * np.sin(2 * np.pi * 4 * t), fs), 2)
    0.97
    """
    fs = _check_fs(fs)
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1:
        raise WeightingError(f"wk_rms expects a 1-D signal, got shape {x.shape}")
    settle = float(settle)
    if not np.isfinite(settle) or settle < 0.0:
        raise WeightingError(f"settle must be >= 0 s, got {settle!r}")
    n0 = int(round(settle * fs))
    if n0 >= x.size:
        raise WeightingError(
            f"signal of {x.size} samples ({x.size / fs:g} s) is not longer than settle = {settle:g} s"
        )
    aw = wk_filter(x, fs)[n0:]
    return float(np.sqrt(np.mean(aw**2)))
