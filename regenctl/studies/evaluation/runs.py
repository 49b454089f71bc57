"""Figures of one simulated run, from the seat's true record at the plant's internal rate.

Two ways to get them: from the whole record (:func:`run_metrics`, :func:`iso_metrics`), or on
the fly from blocks of it (:class:`TruthAccumulator`, a sink for
:meth:`hal.sim.seat.SimulatedSeat.stream_truth`), whose memory does not grow with the run:
a 1 kHz record is about 150 kB per simulated second, 2 GB for four hours. The accumulator keeps
the columns it needs for the first ``exact_s`` seconds and, for a run that ends within them,
gives exactly the figures of the whole-record functions (same code). A longer run is
evaluated in one pass: sums, maxima and the ISO 2631-1 Wk weighting as the causal IIR filter
(:func:`regenctl.studies.evaluation.iso2631.weighting_sos`, applied block by block with its state
carried over), MTVV from a 1 s running RMS carried across blocks, VDV from the fourth-power
sum. The mean removed before weighting is the mean of the first ``exact_s`` seconds (the
whole-record method removes the whole record's). The output then says
``iso_weighting: iir-streamed``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from regenctl.studies.evaluation.iso2631 import (
    MTVV_INTEGRATION_S,
    ride_metrics,
    rms,
    weighting_sos,
)

#: Columns of the true record the figures use.
TRUTH_COLUMNS: tuple[str, ...] = (
    "t",
    "zs_acc",
    "zv_acc",
    "h",
    "zs",
    "power",
    "load_current",
    "re_ohm",
)
#: Seconds of simulated time evaluated exactly (whole-record code) before streaming takes over.
EXACT_S = 120.0


def run_metrics(truth: dict[str, np.ndarray]) -> dict[str, float]:
    """Seat motion and harvested-energy figures of a run.

    ``truth`` is :meth:`hal.sim.seat.SimulatedSeat.truth_record` (SI units, internal rate).
    Returns rms_seat_acc (m/s^2), rms_floor_acc, max_abs_seat_acc, max_deflection_m (max |h|),
    max_seat_displacement_m (max |zs|), power_rms_w, power_max_w, energy_j (integral of the
    power at the load), current_rms_a, current_max_a (load current), mean_re_ohm.
    """
    t = truth["t"]
    if t.size < 2:
        raise ValueError("the run recorded fewer than two plant steps")
    dt = float(np.median(np.diff(t)))
    p = truth["power"]
    cur = truth["load_current"]
    return {
        "rms_seat_acc": round(rms(truth["zs_acc"]), 6),
        "rms_floor_acc": round(rms(truth["zv_acc"]), 6),
        "max_abs_seat_acc": round(float(np.max(np.abs(truth["zs_acc"]))), 6),
        "max_deflection_m": round(float(np.max(np.abs(truth["h"]))), 6),
        "max_seat_displacement_m": round(float(np.max(np.abs(truth["zs"]))), 6),
        "power_rms_w": round(rms(p), 6),
        "power_max_w": round(float(np.max(p)), 6),
        "energy_j": round(float(np.sum(p) * dt), 6),
        "current_rms_a": round(rms(cur), 6),
        "current_max_a": round(float(np.max(np.abs(cur))), 6),
        "mean_re_ohm": round(float(np.mean(truth["re_ohm"])), 4),
    }


def iso_metrics(truth: dict[str, np.ndarray]) -> dict[str, float]:
    """ISO 2631-1 figures (Wk, Eq. 25) of the true seat and floor accelerations, whole run."""
    fs = 1.0 / float(np.median(np.diff(truth["t"])))
    m = ride_metrics(truth["zs_acc"], truth["zv_acc"], fs)
    return {
        "fw_rms_seat_acc": round(m["fw_rms"], 6),
        "vdv_seat": round(m["vdv"], 6),
        "mtvv_seat": round(m["mtvv"], 6),
        "crest_factor": round(m["crest"], 4),
        "seat_ratio": round(m["seat"], 6),
        "vdv_ratio": round(m["vdv_ratio"], 6),
        "fw_rms_floor_acc": round(m["floor_fw_rms"], 6),
        "vdv_floor": round(m["floor_vdv"], 6),
    }


#: Why a figure can be undefined (NaN or infinite), for the warning that replaces it.
_UNDEFINED_WHY = {
    "seat_ratio": "the floor's weighted acceleration is zero (no excitation)",
    "vdv_ratio": "the floor's vibration dose is zero (no excitation)",
    "crest_factor": "the seat's weighted acceleration is zero",
}


def _undefined_to_none(out: dict[str, Any]) -> None:
    """Replace non-finite figures by None (JSON null) and say why in ``out["warnings"]``:
    a NaN is never printed as a result without a word."""
    notes = []
    for key, value in out.items():
        if isinstance(value, float) and not math.isfinite(value):
            why = _UNDEFINED_WHY.get(key, "not a finite number")
            notes.append(f"{key} is undefined ({value}): {why}")
            out[key] = None
    if notes:
        out["warnings"] = notes


def simulation_summary(sim: Any) -> dict[str, Any]:
    """The ``regenctl simulate --json`` object: loop, seat, ISO 2631-1 and end-stop figures."""
    loop = sim.loop
    out: dict[str, Any] = {
        "controller": sim.law,
        "cycles": loop.cycles,
        "missed_deadlines": loop.missed_deadlines,
        "duration_s": round(loop.duration_s, 6),
        "real_time_factor": round(loop.real_time_factor, 1),
        "end_stop_hits": sim.end_stop_hits,
        "fail_safe_cycles": loop.fail_safe_cycles,
        "faults": loop.faults,
    }
    stream = getattr(sim, "truth_stream", None)
    if stream is not None:  # a long run evaluated on the fly (TruthAccumulator)
        out.update(stream.run_metrics())
        out.update(stream.iso_metrics())
    else:
        out.update(run_metrics(sim.truth))
        out.update(iso_metrics(sim.truth))
    _undefined_to_none(out)
    out["compute_us"] = loop.timing.get("compute", {})
    if loop.telemetry_rows is not None:
        out["telemetry_rows"] = loop.telemetry_rows
        out["telemetry_rows_lost"] = loop.telemetry_rows_lost
    return out


class _Weighted:
    """One acceleration through the Wk IIR filter, block by block: sum of squares, of fourth
    powers, peak and the 1 s running RMS's maximum (ISO 2631-1 Eq. 1, 3, 4)."""

    def __init__(self, sos: np.ndarray, fs_hz: float, mean: float) -> None:
        import scipy.signal

        self._sosfilt = scipy.signal.sosfilt
        self.sos = sos
        self.fs = fs_hz
        self.mean = mean
        self.zi = np.zeros((sos.shape[0], 2))
        self.n = 0
        self.sum2 = 0.0
        self.sum4 = 0.0
        self.peak = 0.0
        self.mtvv = 0.0
        self.win = max(1, round(MTVV_INTEGRATION_S * fs_hz))
        self._tail = np.zeros(self.win - 1)  # the last win - 1 squared samples (0 at rest)

    def add(self, x: np.ndarray) -> None:
        aw, self.zi = self._sosfilt(self.sos, x - self.mean, zi=self.zi)
        a2 = aw * aw
        self.n += aw.size
        self.sum2 += float(np.sum(a2))
        self.sum4 += float(np.sum(a2 * a2))
        self.peak = max(self.peak, float(np.max(np.abs(aw))))
        ext = np.concatenate([self._tail, a2])
        c = np.concatenate([[0.0], np.cumsum(ext)])
        w = self.win
        window = c[w:] - c[:-w] if ext.size >= w else c[-1:] - c[:1]
        self.mtvv = max(self.mtvv, float(np.sqrt(max(float(np.max(window)), 0.0) / w)))
        self._tail = ext[-(w - 1) :] if w > 1 else ext[:0]

    @property
    def a_w(self) -> float:
        return math.sqrt(self.sum2 / self.n) if self.n else math.nan

    @property
    def vdv(self) -> float:
        return (self.sum4 / self.fs) ** 0.25


class TruthAccumulator:
    """Sink for :meth:`hal.sim.seat.SimulatedSeat.stream_truth`: the run's figures in bounded
    memory (see the module docstring).

    Args:
        dt_s: the plant's internal step, s (the record's sampling interval).
        exact_s: seconds kept for the exact whole-record figures (default :data:`EXACT_S`).
    """

    def __init__(self, dt_s: float, exact_s: float | None = None) -> None:
        from hal.sim.plant import OUT_COLUMNS

        if exact_s is None:
            exact_s = EXACT_S

        self.dt_s = float(dt_s)
        self.fs_hz = 1.0 / self.dt_s
        self._cols = [OUT_COLUMNS.index(c) for c in TRUTH_COLUMNS]
        self._exact_rows = max(2, round(exact_s * self.fs_hz))
        self._kept: list[np.ndarray] = []
        self._kept_rows = 0
        self.rows = 0
        self.streaming = False
        self._seat: _Weighted | None = None
        self._floor: _Weighted | None = None

    def __call__(self, block: np.ndarray) -> None:
        """Take the next block of the record (rows x ``OUT_COLUMNS``)."""
        part = np.ascontiguousarray(block[:, self._cols])
        self.rows += part.shape[0]
        if not self.streaming:
            self._kept.append(part)
            self._kept_rows += part.shape[0]
            if self._kept_rows <= self._exact_rows:
                return
            self._start_streaming()
            return
        self._add(part)

    # -- streaming ---------------------------------------------------------------------------
    def _start_streaming(self) -> None:
        data = np.concatenate(self._kept)
        self._kept = []
        self.streaming = True
        j = {c: i for i, c in enumerate(TRUTH_COLUMNS)}
        sos = weighting_sos("Wk", self.fs_hz)  # needs fs >= 400 Hz (the plant's 1 kHz is)
        prefix = data[: self._exact_rows]
        self._seat = _Weighted(sos, self.fs_hz, float(np.mean(prefix[:, j["zs_acc"]])))
        self._floor = _Weighted(sos, self.fs_hz, float(np.mean(prefix[:, j["zv_acc"]])))
        self._n = 0
        self._sq = dict.fromkeys(("zs_acc", "zv_acc", "power", "load_current"), 0.0)
        self._absmax = dict.fromkeys(("zs_acc", "h", "zs", "load_current"), 0.0)
        self._pmax = -math.inf
        self._psum = 0.0
        self._resum = 0.0
        self._add(data)

    def _add(self, part: np.ndarray) -> None:
        j = {c: i for i, c in enumerate(TRUTH_COLUMNS)}
        if not np.all(np.isfinite(part[:, 1:])):
            raise ValueError("the true record contains NaN or infinite values")
        self._n += part.shape[0]
        for c in self._sq:
            x = part[:, j[c]]
            self._sq[c] += float(np.dot(x, x))
        for c in self._absmax:
            self._absmax[c] = max(self._absmax[c], float(np.max(np.abs(part[:, j[c]]))))
        p = part[:, j["power"]]
        self._pmax = max(self._pmax, float(np.max(p)))
        self._psum += float(np.sum(p))
        self._resum += float(np.sum(part[:, j["re_ohm"]]))
        assert self._seat is not None and self._floor is not None
        self._seat.add(part[:, j["zs_acc"]])
        self._floor.add(part[:, j["zv_acc"]])

    # -- results -----------------------------------------------------------------------------
    def truth(self) -> dict[str, np.ndarray]:
        """The kept record as columns (``TRUTH_COLUMNS``); only while not streaming."""
        if self.streaming:
            raise RuntimeError("the run was longer than exact_s: the record was not kept")
        data = np.concatenate(self._kept) if self._kept else np.zeros((0, len(TRUTH_COLUMNS)))
        return {c: data[:, i] for i, c in enumerate(TRUTH_COLUMNS)}

    def run_metrics(self) -> dict[str, float]:
        """:func:`run_metrics` of the whole run."""
        if not self.streaming:
            return run_metrics(self.truth())
        if self._n < 2:
            raise ValueError("the run recorded fewer than two plant steps")
        n, sq, mx = self._n, self._sq, self._absmax
        return {
            "rms_seat_acc": round(math.sqrt(sq["zs_acc"] / n), 6),
            "rms_floor_acc": round(math.sqrt(sq["zv_acc"] / n), 6),
            "max_abs_seat_acc": round(mx["zs_acc"], 6),
            "max_deflection_m": round(mx["h"], 6),
            "max_seat_displacement_m": round(mx["zs"], 6),
            "power_rms_w": round(math.sqrt(sq["power"] / n), 6),
            "power_max_w": round(self._pmax, 6),
            "energy_j": round(self._psum * self.dt_s, 6),
            "current_rms_a": round(math.sqrt(sq["load_current"] / n), 6),
            "current_max_a": round(mx["load_current"], 6),
            "mean_re_ohm": round(self._resum / n, 4),
        }

    def iso_metrics(self) -> dict[str, Any]:
        """:func:`iso_metrics` of the whole run (plus ``iso_weighting`` when streamed)."""
        if not self.streaming:
            return iso_metrics(self.truth())
        seat, floor = self._seat, self._floor
        assert seat is not None and floor is not None
        fw, ffw = seat.a_w, floor.a_w
        crest = seat.peak / fw if fw > 0 else math.inf
        return {
            "fw_rms_seat_acc": round(fw, 6),
            "vdv_seat": round(seat.vdv, 6),
            "mtvv_seat": round(seat.mtvv, 6),
            "crest_factor": round(crest, 4),
            "seat_ratio": round(fw / ffw, 6) if ffw > 0 else math.nan,
            "vdv_ratio": round(seat.vdv / floor.vdv, 6) if floor.vdv > 0 else math.nan,
            "fw_rms_floor_acc": round(ffw, 6),
            "vdv_floor": round(floor.vdv, 6),
            "iso_weighting": "iir-streamed",
        }


class _Welch:
    """Welch averages of |X|^2, |Y|^2 and conj(X) Y, segment by segment as the record streams
    (Hann window, constant detrend, ``overlap`` of the segments), as ``scipy.signal.welch`` /
    ``csd`` average them; H1 and coherence are ratios, so their scaling cancels."""

    def __init__(self, fs_hz: float, resolution_hz: float, overlap: float = 0.5) -> None:
        import scipy.signal

        self.fs = fs_hz
        self.nperseg = round(fs_hz / resolution_hz)
        self.hop = self.nperseg - round(overlap * self.nperseg)
        self.win = scipy.signal.get_window("hann", self.nperseg)
        nf = self.nperseg // 2 + 1
        self.sxx = np.zeros(nf)
        self.syy = np.zeros(nf)
        self.sxy = np.zeros(nf, dtype=complex)
        self.segments = 0
        self._bx = np.zeros(0)
        self._by = np.zeros(0)

    def add(self, x: np.ndarray, y: np.ndarray) -> None:
        bx = np.concatenate([self._bx, x])
        by = np.concatenate([self._by, y])
        n, start = self.nperseg, 0
        while start + n <= bx.size:
            sx, sy = bx[start : start + n], by[start : start + n]
            fx = np.fft.rfft((sx - sx.mean()) * self.win)
            fy = np.fft.rfft((sy - sy.mean()) * self.win)
            self.sxx += (fx * fx.conj()).real
            self.syy += (fy * fy.conj()).real
            self.sxy += fx.conj() * fy
            self.segments += 1
            start += self.hop
        self._bx, self._by = bx[start:], by[start:]

    def estimate(self) -> Any:
        from regenctl.studies.evaluation.transmissibility import TransmissibilityEstimate

        f = np.fft.rfftfreq(self.nperseg, 1.0 / self.fs)
        with np.errstate(divide="ignore", invalid="ignore"):
            h = self.sxy / self.sxx
            coh = np.abs(self.sxy) ** 2 / (self.sxx * self.syy)
        return TransmissibilityEstimate(f, np.abs(h), np.unwrap(np.nan_to_num(np.angle(h))), coh)


#: Columns :class:`WindowAccumulator` keeps (what the comparison's metrics and traces read).
WINDOW_COLUMNS: tuple[str, ...] = (*TRUTH_COLUMNS, "susp_force")
#: Seconds of decimated traces a streamed window keeps for the plots (its first part).
TRACE_MAX_S = 600.0


class WindowAccumulator:
    """Sink for :meth:`hal.sim.seat.SimulatedSeat.stream_truth` that evaluates one window of the
    run, the rows of the steps ending in (settle_s, settle_s + duration_s] (what
    ``regenctl evaluate`` scores), in bounded memory.

    A window of at most ``exact_s`` seconds is kept whole (:meth:`window`, the whole-record
    figures, exactly as before). A longer one is evaluated on the fly: :meth:`ride_metrics`
    (ISO 2631-1 with the streamed Wk IIR, as :class:`TruthAccumulator`), :meth:`run_metrics`,
    decimated traces of its first :data:`TRACE_MAX_S` seconds (:meth:`traces`) and, when
    ``h1_resolution_hz`` is given, a Welch H1 estimate over the whole window (:meth:`h1`).

    Args:
        dt_s: plant step, s.
        settle_s, duration_s: the window, s.
        trace_stride: keep every this-many-th row for the traces.
        h1_resolution_hz: Welch bin spacing of the streamed H1 estimate (None: no estimate).
        exact_s: longest window kept whole, s (default :data:`EXACT_S`).
    """

    def __init__(
        self,
        dt_s: float,
        settle_s: float,
        duration_s: float,
        trace_stride: int = 1,
        h1_resolution_hz: float | None = None,
        exact_s: float | None = None,
    ) -> None:
        from hal.sim.plant import OUT_COLUMNS

        self.dt_s = float(dt_s)
        self.fs_hz = 1.0 / self.dt_s
        self.start = math.ceil(
            settle_s / self.dt_s + 0.5 - 1e-9
        )  # first row with t >= settle + dt/2
        self.stop = self.start + round(duration_s / self.dt_s)
        self.exact = (self.stop - self.start) <= round(
            (EXACT_S if exact_s is None else exact_s) * self.fs_hz
        )
        self._cols = [OUT_COLUMNS.index(c) for c in WINDOW_COLUMNS]
        self._j = {c: i for i, c in enumerate(WINDOW_COLUMNS)}
        self.stride = max(1, int(trace_stride))
        self._trace_rows = round(TRACE_MAX_S * self.fs_hz)
        self._kept: list[np.ndarray] = []
        self._traces: list[np.ndarray] = []
        self._seen = 0  # rows received
        self.rows = 0  # rows inside the window received
        self._stats: TruthAccumulator | None = None
        self._welch = _Welch(self.fs_hz, h1_resolution_hz) if h1_resolution_hz else None

    def __call__(self, block: np.ndarray) -> None:
        a, b = self._seen, self._seen + block.shape[0]
        self._seen = b
        lo, hi = max(a, self.start), min(b, self.stop)
        if hi <= lo:
            return
        part = np.ascontiguousarray(block[lo - a : hi - a][:, self._cols])
        first = self.rows
        self.rows += part.shape[0]
        if self.exact:
            self._kept.append(part)
            return
        if self._stats is None:
            # exact_s=0: the figures stream from the window's first row (its mean: the first
            # block's, for the weighting)
            self._stats = TruthAccumulator(self.dt_s, exact_s=(part.shape[0] - 1) * self.dt_s)
            self._stats._cols = list(range(len(TRUTH_COLUMNS)))  # rows are already selected
        self._stats(part[:, : len(TRUTH_COLUMNS)])
        take = np.arange(first, first + part.shape[0])
        sel = (take % self.stride == 0) & (take < self._trace_rows)
        if sel.any():
            self._traces.append(part[sel])
        if self._welch is not None:
            self._welch.add(part[:, self._j["zv_acc"]], part[:, self._j["zs_acc"]])

    def window(self) -> dict[str, np.ndarray] | None:
        """The window's rows as columns (``WINDOW_COLUMNS``) when kept whole, else None."""
        if not self.exact:
            return None
        data = np.concatenate(self._kept) if self._kept else np.zeros((0, len(WINDOW_COLUMNS)))
        return {c: data[:, i] for i, c in enumerate(WINDOW_COLUMNS)}

    def _streamed(self) -> TruthAccumulator:
        if self._stats is None or not self._stats.streaming:
            raise ValueError("the evaluated window recorded too few plant steps")
        return self._stats

    def ride_metrics(self) -> dict[str, float | bool]:
        """:func:`regenctl.studies.evaluation.iso2631.ride_metrics` keys of a streamed window."""
        s = self._streamed()
        seat, floor = s._seat, s._floor
        assert seat is not None and floor is not None
        fw, ffw = seat.a_w, floor.a_w
        crest = seat.peak / fw if fw > 0 else math.inf
        n = s._n
        return {
            "rms": math.sqrt(s._sq["zs_acc"] / n),
            "fw_rms": fw,
            "vdv": seat.vdv,
            "mtvv": seat.mtvv,
            "crest": crest,
            "crest_over_limit": bool(crest > 9.0),
            "seat": fw / ffw if ffw > 0 else math.nan,
            "vdv_ratio": seat.vdv / floor.vdv if floor.vdv > 0 else math.nan,
            "floor_rms": math.sqrt(s._sq["zv_acc"] / n),
            "floor_fw_rms": ffw,
            "floor_vdv": floor.vdv,
            "duration_s": n * self.dt_s,
        }

    def run_metrics(self) -> dict[str, float]:
        """:func:`run_metrics` of a streamed window."""
        return self._streamed().run_metrics()

    def traces(self) -> dict[str, np.ndarray]:
        """Decimated rows (every ``trace_stride``-th) of the window's first TRACE_MAX_S s."""
        data = np.concatenate(self._traces) if self._traces else np.zeros((0, len(WINDOW_COLUMNS)))
        return {c: data[:, i] for i, c in enumerate(WINDOW_COLUMNS)}

    def h1(self) -> Any:
        """The streamed Welch H1 estimate (None without ``h1_resolution_hz`` or segments)."""
        if self._welch is None or self._welch.segments == 0:
            return None
        return self._welch.estimate()
