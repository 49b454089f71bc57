"""Long simulated runs keep memory flat: the true record is streamed, not kept."""

import tracemalloc

import numpy as np
import pytest

from hal.sim.plant import OUT_COLUMNS
from regenctl.runtime import app
from regenctl.runtime.config import Config
from regenctl.studies.evaluation import runs
from regenctl.studies.evaluation.runs import TruthAccumulator, iso_metrics, run_metrics


def _peak_traced_mb(duration_s: float, stream: bool) -> float:
    cfg = Config()

    def sink() -> TruthAccumulator | None:
        return TruthAccumulator(cfg.hal.sim.dt_s) if stream else None

    app.simulate(cfg, duration_s=1.0, stream_truth=sink())  # compile and warm up first
    tracemalloc.start()
    try:
        sim = app.simulate(cfg, duration_s=duration_s, stream_truth=sink())
        runs.simulation_summary(sim)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return peak / 1e6


def test_memory_of_a_streamed_simulation_does_not_grow_with_its_length(monkeypatch):
    monkeypatch.setattr(runs, "EXACT_S", 2.0)  # stream after 2 s (the default is 10 min)
    short = _peak_traced_mb(10.0, stream=True)
    long = _peak_traced_mb(60.0, stream=True)
    # the whole record would grow by 50 s x 1000 rows/s x 19 columns x 8 bytes = 7.6 MB
    assert long - short < 2.5, (short, long)


def test_the_kept_record_does_grow_so_the_measure_can_see_it(monkeypatch):
    short = _peak_traced_mb(10.0, stream=False)
    long = _peak_traced_mb(60.0, stream=False)
    assert long - short > 5.0, (short, long)


def _record(n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    out = rng.normal(size=(n, len(OUT_COLUMNS)))
    out[:, OUT_COLUMNS.index("t")] = np.arange(n) * 1e-3
    out[:, OUT_COLUMNS.index("re_ohm")] = 10 + rng.random(n)
    return out


def _feed(acc: TruthAccumulator, rec: np.ndarray, block: int) -> None:
    for i in range(0, rec.shape[0], block):
        acc(rec[i : i + block])


def test_a_run_within_the_exact_span_gives_the_whole_record_figures():
    rec = _record(5000)
    acc = TruthAccumulator(1e-3, exact_s=10.0)
    _feed(acc, rec, 777)
    truth = {c: rec[:, j] for j, c in enumerate(OUT_COLUMNS)}
    assert not acc.streaming
    assert acc.run_metrics() == run_metrics(truth)
    assert acc.iso_metrics() == iso_metrics(truth)


def test_streamed_figures_agree_with_the_whole_record_ones():
    rec = _record(60000)  # 60 s at 1 kHz, streamed after 1 s
    acc = TruthAccumulator(1e-3, exact_s=1.0)
    _feed(acc, rec, 4096)
    truth = {c: rec[:, j] for j, c in enumerate(OUT_COLUMNS)}
    assert acc.streaming
    exact_run, exact_iso = run_metrics(truth), iso_metrics(truth)
    got_run, got_iso = acc.run_metrics(), acc.iso_metrics()
    assert got_iso.pop("iso_weighting") == "iir-streamed"
    for k, v in exact_run.items():
        assert got_run[k] == pytest.approx(v, rel=1e-6, abs=1e-6), k
    for k, v in exact_iso.items():
        # IIR against FFT weighting of white noise up to 500 Hz: within a few percent
        assert got_iso[k] == pytest.approx(v, rel=0.05), k


def test_the_seat_hands_every_row_over_once_in_order():
    from hal.base import VirtualClock
    from hal.sim.excitation import make_excitation
    from hal.sim.params import SimSeatParams
    from hal.sim.seat import SimulatedSeat

    params = SimSeatParams()
    clock = VirtualClock()
    whole = SimulatedSeat(params, make_excitation(params.excitation, params.dt_s, 0), clock, True)
    whole.open()
    clock2 = VirtualClock()
    seat = SimulatedSeat(params, make_excitation(params.excitation, params.dt_s, 0), clock2, True)
    blocks = []
    seat.stream_truth(lambda b: blocks.append(b.copy()), block_rows=1000)
    seat.open()
    for c in (clock, clock2):
        for _ in range(700):
            c.advance(0.01)
            (whole if c is clock else seat).read()
    whole.close()
    seat.close()
    got = np.concatenate(blocks)
    ref = np.column_stack(list(whole.truth_record().values()))
    assert got.shape == ref.shape == (7001, len(OUT_COLUMNS))
    assert np.array_equal(got, ref)
    assert max(b.shape[0] for b in blocks) <= 1000
    assert seat._out.shape[0] <= 4096  # the ring, not the record


def _window_ref(rec: np.ndarray, settle_s: float, duration_s: float, dt: float) -> dict:
    t = rec[:, OUT_COLUMNS.index("t")]
    start = int(np.searchsorted(t, settle_s + 0.5 * dt))
    stop = start + round(duration_s / dt)
    return {c: rec[start:stop, j] for j, c in enumerate(OUT_COLUMNS)}


def test_a_streamed_evaluation_window_agrees_with_the_kept_one():
    from regenctl.studies.evaluation.iso2631 import ride_metrics
    from regenctl.studies.evaluation.runs import WindowAccumulator
    from regenctl.studies.evaluation.transmissibility import h1_transmissibility

    rng = np.random.default_rng(3)
    n, dt = 80000, 1e-3
    rec = _record(n)
    floor = rng.normal(size=n)
    rec[:, OUT_COLUMNS.index("zv_acc")] = floor
    rec[:, OUT_COLUMNS.index("zs_acc")] = np.convolve(floor, [0.5, 0.3, 0.2])[:n]
    settle, duration = 5.0, 70.0
    ref = _window_ref(rec, settle, duration, dt)
    kept = WindowAccumulator(dt, settle, duration, trace_stride=10, h1_resolution_hz=1.0)
    streamed = WindowAccumulator(
        dt, settle, duration, trace_stride=10, h1_resolution_hz=1.0, exact_s=1.0
    )
    _feed(kept, rec, 8192)
    _feed(streamed, rec, 8192)
    w = kept.window()
    assert np.array_equal(w["zs_acc"], ref["zs_acc"]) and np.array_equal(w["t"], ref["t"])
    assert streamed.window() is None and streamed.rows == len(ref["t"])
    exact = ride_metrics(ref["zs_acc"], ref["zv_acc"], 1 / dt)
    got = streamed.ride_metrics()
    assert set(got) == set(exact)
    for k in ("rms", "floor_rms", "duration_s"):
        assert got[k] == pytest.approx(exact[k], rel=1e-9), k
    for k in ("fw_rms", "vdv", "seat", "vdv_ratio", "floor_fw_rms", "mtvv"):
        assert got[k] == pytest.approx(exact[k], rel=0.05), k  # IIR vs FFT on white noise
    ref_run = run_metrics(ref)
    assert streamed.run_metrics() == pytest.approx(ref_run, rel=1e-6, abs=1e-6)
    est = h1_transmissibility(ref["zv_acc"], ref["zs_acc"], 1 / dt, resolution_hz=1.0)
    h1 = streamed.h1()
    assert np.allclose(h1.freq_hz, est.freq_hz)
    assert np.allclose(h1.magnitude, est.magnitude, rtol=1e-9)
    assert np.allclose(h1.coherence, est.coherence, rtol=1e-9)
    tr = streamed.traces()
    assert np.array_equal(tr["t"], ref["t"][::10])


def test_evaluate_runs_a_long_window_streamed_with_the_kept_windows_figures(monkeypatch):
    from regenctl.studies.evaluation import compare

    cfg = Config()
    exc = cfg.hal.sim.excitation
    kept = compare.simulate_run(cfg, exc, "hinf", "hinf", 12.0, 1.0, h1=True)
    monkeypatch.setattr(runs, "EXACT_S", 2.0)  # a 12 s window now streams
    streamed = compare.simulate_run(cfg, exc, "hinf", "hinf", 12.0, 1.0, h1=True)
    for k, v in kept.metrics.items():
        if k == "wall_s" or isinstance(v, bool):
            continue
        assert streamed.metrics[k] == pytest.approx(v, rel=0.02, abs=1e-6), k
    assert np.array_equal(streamed.traces.t, kept.traces.t)
    assert np.allclose(streamed.h1.magnitude, kept.h1.magnitude, rtol=1e-6)
