"""ISO 2631-1:1997 whole-body vibration evaluation: frequency weightings and ride metrics.

The paper (Ning et al. 2018, Eq. 25 and Table 3) rates ride comfort by the Wk-weighted RMS of the
vertical seat acceleration (FW-RMS, ``a_w``), the fourth-power vibration dose value (VDV), the
SEAT ratio a_w(seat) / a_w(floor) and the VDV ratio. This module computes them from plain numpy
arrays (simulation output or recorded telemetry); it imports nothing else from regenctl.

Frequency weightings (ISO 2631-1 Annex A, parameters as ISO 8041 Table 3), with s = j 2 pi f:

* band limiting, 2nd-order Butterworth high-pass at f1 and low-pass at f2 (Q1 = Q2 = 1/sqrt 2):
  ``Hh = 1 / (1 + sqrt2 w1/s + (w1/s)^2)``, ``Hl = 1 / (1 + sqrt2 s/w2 + (s/w2)^2)``;
* acceleration-velocity transition: ``Ht = (1 + s/w3) / (1 + s/(Q4 w4) + (s/w4)^2)``;
* upward step: ``Hs = (1 + s/(Q5 w5) + (s/w5)^2) / (1 + s/(Q6 w6) + (s/w6)^2) * (w5/w6)^2``;
* ``W = K Hh Hl Ht Hs`` with K = 1 for Wk and Wd.

The ``(w5/w6)^2`` factor makes Hs 0.5 at low frequency and 1 at high frequency, which gives the
tabulated Wk(1 Hz) = 0.482 and Wk(6.3 Hz) = 1.054 (Table A.2).

Time-domain weighting (:func:`weight`) has two methods:

``"fft"`` (default)
    The record (mean removed) is zero-padded by enough time for the weighting's slowest mode to
    decay (about 14 s for Wk), transformed, multiplied by the exact analog W(j 2 pi f) at every bin
    and transformed back. This is the output of the analog weighting filter, starting at rest,
    for the band-limited signal the samples represent: magnitude and phase are exact at every
    frequency below fs/2, at 100 Hz telemetry as at 10 kHz simulation. Above fs/2 nothing is
    weighted because nothing is there: a record sampled at fs carries no content above fs/2, so
    at 100 Hz the Wk band from 50 to 100 Hz (gain 0.25 to 0.09) is simply absent. Cost is one
    FFT pair, O(N log N), and memory is a few copies of the record.
``"iir"``
    A causal digital filter (second-order sections from :func:`weighting_sos`, each section
    mapped by a bilinear transform prewarped at its own corner frequency), applied with
    ``scipy.signal.sosfilt``. Use it for streaming or for very long records; it needs
    fs >= 4 f2 (400 Hz) and its error grows towards high frequency (see :func:`weighting_error`;
    :func:`print_weighting_error_table` prints the figures).

Metrics work on the *weighted* signal ``aw`` (output of :func:`weight`), except the ratio
functions and :func:`ride_metrics`, which take raw accelerations and weight them. Accelerations
are dynamic (gravity removed), in m/s^2; sampling rates in Hz.
"""

from __future__ import annotations

import math
import warnings
from typing import Literal, overload

import numpy as np
import scipy.fft
import scipy.signal

from regenctl.runtime.control.weighting import WEIGHTINGS, get_weighting

WeightingMethod = Literal["fft", "iir"]

#: Crest factor above which ISO 2631-1 (6.2.1) says the basic RMS method may underestimate.
CREST_FACTOR_LIMIT = 9.0

#: Integration time of the running RMS behind MTVV, ISO 2631-1 6.3.1 (s).
MTVV_INTEGRATION_S = 1.0

# Zero-padding length for the FFT method, in time constants of the slowest weighting mode
# (exp(-25) ~ 1e-11 of the impulse response is left to wrap around).
_PAD_TIME_CONSTANTS = 25.0


class CrestFactorWarning(UserWarning):
    """The weighted signal's crest factor exceeds 9: RMS alone may underrate the shocks."""


def weighting_response(name: str, freq_hz: float | np.ndarray) -> complex | np.ndarray:
    """Complex analog response W(j 2 pi f) of weighting ``name`` at ``freq_hz`` (Hz, >= 0).

    W(0) = 0 (the band-limiting high-pass removes the mean).
    """
    w = get_weighting(name)
    f = np.asarray(freq_hz, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = 2j * np.pi * f
        w1, w2 = 2 * np.pi * w.f1, 2 * np.pi * w.f2
        w3, w4 = 2 * np.pi * w.f3, 2 * np.pi * w.f4
        hh = s**2 / (s**2 + s * w1 / w.q1 + w1**2)
        hl = w2**2 / (s**2 + s * w2 / w.q2 + w2**2)
        ht = (1 + s / w3) / (1 + s / (w.q4 * w4) + (s / w4) ** 2)
        h = w.k * hh * hl * ht
        if w.f5 is not None and w.f6 is not None:
            w5, w6 = 2 * np.pi * w.f5, 2 * np.pi * w.f6
            hs = (1 + s / (w.q5 * w5) + (s / w5) ** 2) / (1 + s / (w.q6 * w6) + (s / w6) ** 2)
            h = h * hs * (w5 / w6) ** 2
    if h.ndim == 0:
        return complex(h)
    return h


@overload
def weighting_gain(name: str, freq_hz: float) -> float: ...
@overload
def weighting_gain(name: str, freq_hz: np.ndarray) -> np.ndarray: ...
def weighting_gain(name: str, freq_hz: float | np.ndarray) -> float | np.ndarray:
    """Analog magnitude |W(j 2 pi f)| of weighting ``name`` ("Wk", "Wd") at ``freq_hz`` (Hz)."""
    h = weighting_response(name, freq_hz)
    if isinstance(h, complex):
        return abs(h)
    return np.abs(h)


def _prewarped_bilinear(b: list[float], a: list[float], f0_hz: float, fs_hz: float) -> np.ndarray:
    """One analog biquad (coefficients in descending powers of s) as a digital SOS row,
    bilinear transform prewarped so the response is exact at ``f0_hz``."""
    w0 = 2 * math.pi * f0_hz
    k = w0 / math.tan(w0 / (2 * fs_hz))  # replaces 2 fs in s = 2 fs (z - 1) / (z + 1)
    bz, az = scipy.signal.bilinear(b, a, fs=k / 2)
    bz = np.concatenate([np.zeros(3 - len(bz)), bz])
    az = np.concatenate([np.zeros(3 - len(az)), az])
    return np.concatenate([bz, az]) / az[0]


def weighting_sos(name: str, fs_hz: float) -> np.ndarray:
    """Digital second-order sections of weighting ``name`` at sampling rate ``fs_hz`` (Hz).

    Each Annex A section (high-pass, low-pass, a-v transition, upward step) is mapped with a
    bilinear transform prewarped at its own corner frequency, which keeps every section exact
    at its corner and avoids the ill-conditioned full-order polynomial. Requires fs >= 4 f2
    (400 Hz): below that the 100 Hz band limit cannot be placed under Nyquist; use the FFT
    method. Accuracy: see :func:`weighting_error`.
    """
    w = get_weighting(name)
    _check_fs(fs_hz)
    if fs_hz < 4 * w.f2:
        raise ValueError(
            f"IIR weighting {w.name} needs fs >= {4 * w.f2:g} Hz (got {fs_hz:g} Hz); "
            "use method='fft' for low-rate records"
        )
    w1, w2 = 2 * math.pi * w.f1, 2 * math.pi * w.f2
    w3, w4 = 2 * math.pi * w.f3, 2 * math.pi * w.f4
    rows = [
        _prewarped_bilinear([1.0, 0.0, 0.0], [1.0, w1 / w.q1, w1**2], w.f1, fs_hz),
        _prewarped_bilinear([w2**2], [1.0, w2 / w.q2, w2**2], w.f2, fs_hz),
        _prewarped_bilinear([w4**2 / w3, w4**2], [1.0, w4 / w.q4, w4**2], w.f4, fs_hz),
    ]
    if w.f5 is not None and w.f6 is not None:
        w5, w6 = 2 * math.pi * w.f5, 2 * math.pi * w.f6
        rows.append(
            _prewarped_bilinear(
                [1.0, w5 / w.q5, w5**2], [1.0, w6 / w.q6, w6**2], math.sqrt(w.f5 * w.f6), fs_hz
            )
        )
    sos = np.vstack(rows)
    sos[0, :3] *= w.k
    return sos


def _check_fs(fs_hz: float) -> None:
    if not (math.isfinite(fs_hz) and fs_hz > 0):
        raise ValueError(f"sampling rate must be a positive number of Hz, got {fs_hz!r}")


def _as_signal(signal: np.ndarray, what: str = "signal") -> np.ndarray:
    x = np.asarray(signal, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{what} must be one-dimensional, got shape {x.shape}")
    if x.size < 2:
        raise ValueError(f"{what} needs at least 2 samples, got {x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{what} contains NaN or infinite samples")
    return x


def weight(
    signal: np.ndarray, fs_hz: float, name: str = "Wk", method: WeightingMethod = "fft"
) -> np.ndarray:
    """Frequency-weighted acceleration a_w(t) (m/s^2) of ``signal`` (m/s^2) sampled at ``fs_hz``.

    The record's mean is removed first (W(0) = 0, so it carries no weighted content; removing
    it spares a filter at rest the start-up step). ``method="fft"`` (default) is exact in
    magnitude and phase below fs/2 at any rate; ``method="iir"`` is the causal SOS filter of
    :func:`weighting_sos` (fs >= 400 Hz). Content above fs/2 is absent from a sampled record, so
    neither method can weight it. With the FFT method, components close to fs/2 (above about
    0.45 fs) also show an edge effect in the last seconds of the record (0.3 % at 49 Hz of
    100 Hz telemetry), from the response being cut off at fs/2. Returns an array of the
    signal's length.
    """
    x = _as_signal(signal)
    _check_fs(fs_hz)
    x = x - x.mean()
    if method == "iir":
        return scipy.signal.sosfilt(weighting_sos(name, fs_hz), x)
    if method != "fft":
        raise ValueError(f"unknown weighting method {method!r}; expected 'fft' or 'iir'")
    w = get_weighting(name)
    n_pad = math.ceil(_PAD_TIME_CONSTANTS / w.slowest_decay_rate() * fs_hz)
    n_fft = scipy.fft.next_fast_len(x.size + n_pad, real=True)
    spectrum = scipy.fft.rfft(x, n_fft)
    spectrum *= weighting_response(w.name, scipy.fft.rfftfreq(n_fft, 1.0 / fs_hz))
    return scipy.fft.irfft(spectrum, n_fft)[: x.size]


def weighting_error(
    name: str,
    fs_hz: float,
    freq_hz: np.ndarray,
    method: WeightingMethod = "fft",
    duration_s: float = 60.0,
) -> np.ndarray:
    """Relative gain error of :func:`weight` against the analog |W(f)|, measured with sines.

    For each frequency, a unit sine of ``duration_s`` plus the settling time at either end is
    weighted; the gain is taken from a least-squares sine fit over the middle ``duration_s``
    seconds (the steady part, away from the start-up transient and from the record's end,
    where components near fs/2 see the edge). Returns (measured - analog) / analog per
    frequency.
    """
    freqs = np.atleast_1d(np.asarray(freq_hz, dtype=float))
    w = get_weighting(name)
    settle_s = 25.0 / w.slowest_decay_rate()
    n = round((2 * settle_s + duration_s) * fs_hz)
    t = np.arange(n) / fs_hz
    steady = (t >= settle_s) & (t < settle_s + duration_s)
    errors = np.empty(freqs.size)
    for i, f in enumerate(freqs):
        y = weight(np.sin(2 * np.pi * f * t), fs_hz, name, method)
        basis = np.column_stack(
            [
                np.sin(2 * np.pi * f * t[steady]),
                np.cos(2 * np.pi * f * t[steady]),
                np.ones(steady.sum()),
            ]
        )
        coef, *_ = np.linalg.lstsq(basis, y[steady], rcond=None)
        errors[i] = math.hypot(coef[0], coef[1]) / weighting_gain(name, float(f)) - 1.0
    return errors


# --- metrics ----------------------------------------------------------------------------------
def rms(signal: np.ndarray) -> float:
    """Root mean square of ``signal`` as recorded (unweighted RMS when given an acceleration)."""
    x = _as_signal(signal)
    return float(np.sqrt(np.mean(x * x)))


def a_w(acc: np.ndarray, fs_hz: float, name: str = "Wk", method: WeightingMethod = "fft") -> float:
    """Frequency-weighted RMS acceleration a_w (m/s^2), ISO 2631-1 Eq. 1 (paper: FW-RMS)."""
    return rms(weight(acc, fs_hz, name, method))


def running_rms(
    aw: np.ndarray, fs_hz: float, integration_s: float = MTVV_INTEGRATION_S
) -> np.ndarray:
    """Running RMS of the weighted signal, linear integration, ISO 2631-1 Eq. 2 (m/s^2).

    ``out[i] = sqrt(sum(aw[i-n+1 .. i]^2) / n)`` with ``n = round(integration_s * fs_hz)``
    samples. The first n-1 values use the samples available so far, still divided by n (an
    integrator starting at rest), so they never exceed the steady value.
    """
    x = _as_signal(aw, "weighted signal")
    _check_fs(fs_hz)
    n = max(1, round(integration_s * fs_hz))
    cumulative = np.concatenate([[0.0], np.cumsum(x * x)])
    window = cumulative[1:] - cumulative[np.maximum(np.arange(1, x.size + 1) - n, 0)]
    return np.sqrt(np.maximum(window, 0.0) / n)


def mtvv(aw: np.ndarray, fs_hz: float, integration_s: float = MTVV_INTEGRATION_S) -> float:
    """Maximum transient vibration value (m/s^2): maximum of the 1 s running RMS, ISO Eq. 3."""
    return float(np.max(running_rms(aw, fs_hz, integration_s)))


def vdv(aw: np.ndarray, fs_hz: float) -> float:
    """Fourth-power vibration dose value (m/s^1.75) over the whole record, ISO Eq. 4.

    ``(integral aw(t)^4 dt)^(1/4)`` by the rectangle rule (no division by the duration).
    """
    x = _as_signal(aw, "weighted signal")
    _check_fs(fs_hz)
    return float((np.sum(x**4) / fs_hz) ** 0.25)


def crest_factor(aw: np.ndarray, warn: bool = True) -> float:
    """Crest factor of the weighted signal: max |aw| / rms(aw) (dimensionless).

    A pure sine gives sqrt 2. Above :data:`CREST_FACTOR_LIMIT` (9) the basic RMS evaluation may
    underrate the vibration (ISO 2631-1 6.2.1): a :class:`CrestFactorWarning` is issued when
    ``warn`` is true. Returns inf for an all-zero signal.
    """
    x = _as_signal(aw, "weighted signal")
    r = rms(x)
    value = float(np.max(np.abs(x)) / r) if r > 0 else math.inf
    if warn and value > CREST_FACTOR_LIMIT:
        warnings.warn(
            f"crest factor {value:.2f} exceeds {CREST_FACTOR_LIMIT:g}: report MTVV and VDV too",
            CrestFactorWarning,
            stacklevel=2,
        )
    return value


def seat_ratio(
    seat_acc: np.ndarray,
    floor_acc: np.ndarray,
    fs_hz: float,
    name: str = "Wk",
    method: WeightingMethod = "fft",
) -> float:
    """SEAT = a_w(seat) / a_w(floor) (dimensionless), paper Eq. 25 / Table 3."""
    return a_w(seat_acc, fs_hz, name, method) / a_w(floor_acc, fs_hz, name, method)


def vdv_ratio(
    seat_acc: np.ndarray,
    floor_acc: np.ndarray,
    fs_hz: float,
    name: str = "Wk",
    method: WeightingMethod = "fft",
) -> float:
    """VDV(seat) / VDV(floor) of the weighted accelerations (dimensionless), paper Table 3."""
    return vdv(weight(seat_acc, fs_hz, name, method), fs_hz) / vdv(
        weight(floor_acc, fs_hz, name, method), fs_hz
    )


def ride_metrics(
    seat_acc: np.ndarray,
    floor_acc: np.ndarray,
    fs_hz: float,
    name: str = "Wk",
    method: WeightingMethod = "fft",
) -> dict[str, float | bool]:
    """Every Table 3 figure for one run, from raw seat and floor accelerations (m/s^2).

    Keys: ``rms`` (unweighted seat RMS, m/s^2), ``fw_rms`` (seat a_w, m/s^2), ``vdv`` (seat,
    m/s^1.75), ``mtvv`` (seat, m/s^2), ``crest`` (seat, -), ``crest_over_limit`` (bool, crest
    above 9), ``seat`` (SEAT ratio), ``vdv_ratio``, ``floor_rms``, ``floor_fw_rms``,
    ``floor_vdv``, ``duration_s``. The two records must have the same length and rate.
    """
    seat = _as_signal(seat_acc, "seat acceleration")
    floor = _as_signal(floor_acc, "floor acceleration")
    if seat.size != floor.size:
        raise ValueError(f"seat and floor records differ in length ({seat.size} vs {floor.size})")
    seat_w = weight(seat, fs_hz, name, method)
    floor_w = weight(floor, fs_hz, name, method)
    fw_rms, floor_fw_rms = rms(seat_w), rms(floor_w)
    seat_vdv, floor_vdv = vdv(seat_w, fs_hz), vdv(floor_w, fs_hz)
    crest = crest_factor(seat_w, warn=False)
    return {
        "rms": rms(seat),
        "fw_rms": fw_rms,
        "vdv": seat_vdv,
        "mtvv": mtvv(seat_w, fs_hz),
        "crest": crest,
        "crest_over_limit": bool(crest > CREST_FACTOR_LIMIT),
        "seat": fw_rms / floor_fw_rms if floor_fw_rms > 0 else math.nan,
        "vdv_ratio": seat_vdv / floor_vdv if floor_vdv > 0 else math.nan,
        "floor_rms": rms(floor),
        "floor_fw_rms": floor_fw_rms,
        "floor_vdv": floor_vdv,
        "duration_s": seat.size / fs_hz,
    }


def print_weighting_error_table() -> None:
    """Print the weighting error (%) of both methods at 100 Hz, 1 kHz and 5 kHz sampling."""
    freqs = np.array([0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 40.0, 45.0, 49.0, 63.0, 80.0])
    for name in WEIGHTINGS:
        for method, rates in (("fft", (100.0, 1000.0, 5000.0)), ("iir", (1000.0, 5000.0))):
            for fs in rates:
                usable = freqs[freqs < fs / 2]
                err = weighting_error(name, fs, usable, method)  # type: ignore[arg-type]
                cells = " ".join(f"{f:g}:{100 * e:+.4f}%" for f, e in zip(usable, err, strict=True))
                print(
                    f"{name} {method} fs={fs:g} Hz  max|err|={100 * np.max(np.abs(err)):.4f}%"
                    f"  {cells}"
                )
