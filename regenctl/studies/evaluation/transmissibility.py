"""Acceleration transmissibility of the seat: seat over floor acceleration, from records.

Two estimators, both on plain numpy arrays (m/s^2, sampled at ``fs_hz``):

* :func:`h1_transmissibility`, for random excitation: the H1 estimate
  ``H(f) = S_xy(f) / S_xx(f)`` with x the floor (input) and y the seat (output), Welch-averaged
  with ``scipy.signal.csd``/``welch``, together with the ordinary coherence
  ``|S_xy|^2 / (S_xx S_yy)``. H1 is unbiased by noise on the seat signal; the coherence says
  where the estimate can be trusted (near 1: linear and noise-free).
* :func:`dwell_transmissibility` / :func:`dwell_sweep`, for sine dwells (the paper's Fig. 18):
  a least-squares fit of a sine at the known dwell frequency (plus an offset) to each signal's
  steady part, i.e. after ``settle_s`` and trimmed to an integer number of periods, so that
  transients are discarded and harmonics of a nonlinear response do not leak into the
  fundamental.

A transmissibility above 1 amplifies the floor vibration; isolation starts where it falls
below 1 (near 1.8 Hz for the paper's seat).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import scipy.signal


@dataclass(frozen=True)
class TransmissibilityEstimate:
    """Seat/floor acceleration transmissibility on a frequency grid.

    Attributes:
        freq_hz: frequencies (Hz).
        magnitude: |a_seat / a_floor| (dimensionless).
        phase_rad: phase of the seat relative to the floor (rad, unwrapped along frequency).
        coherence: ordinary coherence (0..1) for random-excitation estimates, None for dwells.
    """

    freq_hz: np.ndarray
    magnitude: np.ndarray
    phase_rad: np.ndarray
    coherence: np.ndarray | None = None


def _pair(floor_acc: np.ndarray, seat_acc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(floor_acc, dtype=float)
    y = np.asarray(seat_acc, dtype=float)
    if x.ndim != 1 or y.ndim != 1:
        raise ValueError("floor and seat accelerations must be one-dimensional")
    if x.size != y.size:
        raise ValueError(f"floor and seat records differ in length ({x.size} vs {y.size})")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("floor or seat acceleration contains NaN or infinite samples")
    return x, y


def _check_fs(fs_hz: float) -> None:
    if not (math.isfinite(fs_hz) and fs_hz > 0):
        raise ValueError(f"sampling rate must be a positive number of Hz, got {fs_hz!r}")


def h1_transmissibility(
    floor_acc: np.ndarray,
    seat_acc: np.ndarray,
    fs_hz: float,
    *,
    resolution_hz: float = 0.1,
    freq_hz: np.ndarray | None = None,
    overlap: float = 0.5,
    window: str = "hann",
) -> TransmissibilityEstimate:
    """H1 transmissibility S_xy / S_xx and coherence from random excitation.

    Args:
        floor_acc: floor (base, input) acceleration x (m/s^2).
        seat_acc: seat (output) acceleration y (m/s^2), same length and rate.
        fs_hz: sampling rate (Hz).
        resolution_hz: Welch bin spacing (Hz); segment length is ``round(fs / resolution)``
            samples, so the record must be at least ``1 / resolution_hz`` seconds long (ten
            times that or more for a smooth estimate). Resolve a resonance with a spacing well
            below its half-power bandwidth (2 zeta fn).
        freq_hz: optional output grid (Hz, within 0..fs/2); magnitude, unwrapped phase and
            coherence are interpolated linearly from the Welch bins. Interpolation does not add
            resolution. Default: the Welch bins themselves.
        overlap: segment overlap fraction, 0 <= overlap < 1.
        window: window name for ``scipy.signal.get_window``.
    """
    x, y = _pair(floor_acc, seat_acc)
    _check_fs(fs_hz)
    if not resolution_hz > 0:
        raise ValueError(f"resolution must be positive, got {resolution_hz!r} Hz")
    if not 0 <= overlap < 1:
        raise ValueError(f"overlap must be in [0, 1), got {overlap!r}")
    nperseg = round(fs_hz / resolution_hz)
    if nperseg > x.size:
        raise ValueError(
            f"record of {x.size / fs_hz:.3g} s is shorter than one {resolution_hz:g} Hz "
            f"segment ({nperseg / fs_hz:.3g} s); use a coarser resolution"
        )
    kwargs = {
        "fs": fs_hz,
        "window": window,
        "nperseg": nperseg,
        "noverlap": round(overlap * nperseg),
        "detrend": "constant",
    }
    f, sxx = scipy.signal.welch(x, **kwargs)
    _, syy = scipy.signal.welch(y, **kwargs)
    _, sxy = scipy.signal.csd(x, y, **kwargs)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = sxy / sxx
        coh = np.abs(sxy) ** 2 / (sxx * syy)
    mag, phase = np.abs(h), np.unwrap(np.nan_to_num(np.angle(h)))
    if freq_hz is None:
        return TransmissibilityEstimate(f, mag, phase, coh)
    grid = np.asarray(freq_hz, dtype=float)
    if grid.ndim != 1 or np.any(grid < 0) or np.any(grid > fs_hz / 2):
        raise ValueError(f"frequency grid must be a 1-D array within 0..{fs_hz / 2:g} Hz")
    return TransmissibilityEstimate(
        grid, np.interp(grid, f, mag), np.interp(grid, f, phase), np.interp(grid, f, coh)
    )


def sine_component(
    signal: np.ndarray, fs_hz: float, freq_hz: float, settle_s: float = 0.0
) -> complex:
    """Complex amplitude A of the ``freq_hz`` sine in ``signal``: signal ~ |A| cos(w t + arg A).

    Least-squares fit of cos, sin and an offset over the steady part: samples from
    ``settle_s`` on, trimmed to the largest integer number of periods (time t = 0 at the first
    sample of the record, so amplitudes of two signals of the same record compare in phase).
    """
    x = np.asarray(signal, dtype=float)
    _check_fs(fs_hz)
    if not (math.isfinite(freq_hz) and 0 < freq_hz < fs_hz / 2):
        raise ValueError(f"dwell frequency must be in (0, {fs_hz / 2:g}) Hz, got {freq_hz!r}")
    start = math.ceil(settle_s * fs_hz)
    periods = math.floor((x.size - start) / fs_hz * freq_hz)
    if periods < 1:
        raise ValueError(
            f"no full period of {freq_hz:g} Hz left after discarding {settle_s:g} s of a "
            f"{x.size / fs_hz:.3g} s record"
        )
    stop = start + round(periods * fs_hz / freq_hz)
    t = np.arange(start, stop) / fs_hz
    wt = 2 * np.pi * freq_hz * t
    basis = np.column_stack([np.cos(wt), np.sin(wt), np.ones(t.size)])
    (p, q, _), *_ = np.linalg.lstsq(basis, x[start:stop], rcond=None)
    return complex(p, -q)


def dwell_transmissibility(
    floor_acc: np.ndarray, seat_acc: np.ndarray, fs_hz: float, freq_hz: float, settle_s: float
) -> complex:
    """Complex seat/floor ratio at one sine dwell (``freq_hz``), transients before
    ``settle_s`` (s) discarded. abs() is the transmissibility, the angle the seat's phase."""
    x, y = _pair(floor_acc, seat_acc)
    floor_amp = sine_component(x, fs_hz, freq_hz, settle_s)
    if floor_amp == 0:
        raise ValueError(f"floor acceleration has no {freq_hz:g} Hz component")
    return sine_component(y, fs_hz, freq_hz, settle_s) / floor_amp


def dwell_sweep(
    dwells: Iterable[tuple[float, np.ndarray, np.ndarray]], fs_hz: float, settle_s: float
) -> TransmissibilityEstimate:
    """Transmissibility curve from a series of sine dwells.

    Args:
        dwells: (freq_hz, floor_acc, seat_acc) per dwell, in any order (sorted on output).
        fs_hz: sampling rate of every dwell record (Hz).
        settle_s: time discarded at the start of each dwell (s), a few time constants of the
            slowest seat mode (about 3 / (zeta wn)).
    """
    rows = sorted(dwells, key=lambda d: d[0])
    if not rows:
        raise ValueError("no dwells given")
    f = np.array([r[0] for r in rows], dtype=float)
    h = np.array([dwell_transmissibility(r[1], r[2], fs_hz, r[0], settle_s) for r in rows])
    return TransmissibilityEstimate(f, np.abs(h), np.unwrap(np.angle(h)), None)
