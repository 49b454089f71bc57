"""Floor excitations: contiguity, analytic values, ISO 8608 spectra, cabin, replay, parsing."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import csd, welch

from hal.sim.excitation import (
    CHUNK_SAMPLES,
    ISO8608_GD_N0,
    BumpParams,
    ExcitationParams,
    RandomRoadExcitation,
    RandomRoadParams,
    ReplayError,
    ReplayParams,
    SineParams,
    SweepParams,
    make_excitation,
    parse_scenario,
)

DT = 1e-3
#: ISO 8608 Table: geometric-mean Gd(n0 = 0.1 cycles/m) per class, m^3 (written out, not derived).
ISO_GD = {
    "A": 16e-6,
    "B": 64e-6,
    "C": 256e-6,
    "D": 1024e-6,
    "E": 4096e-6,
    "F": 16384e-6,
    "G": 65536e-6,
    "H": 262144e-6,
}


def _write_csv(path: Path, header: list[str], rows: list[list[object]] | np.ndarray) -> Path:
    lines = [",".join(header)] + [",".join(str(x) for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def disp_csv(tmp_path: Path) -> Path:
    """A displacement record sampled at 200 Hz: 8 mm at 1.3 Hz plus 3 mm at 4.1 Hz, 20 s."""
    t = np.arange(0.0, 20.0 + 1e-9, 0.005)
    z = 0.008 * np.sin(2 * np.pi * 1.3 * t) + 0.003 * np.sin(2 * np.pi * 4.1 * t + 0.5)
    return _write_csv(tmp_path / "disp.csv", ["t", "zv", "other"], np.c_[t, z, 0 * t])


def _params(kind: str, path: Path | None = None) -> ExcitationParams:
    p = ExcitationParams(kind=kind, sweep=SweepParams(duration_s=6.0), bump=BumpParams(start_s=0.5))
    if kind == "replay":
        assert path is not None
        p = dataclasses.replace(p, replay=ReplayParams(path=str(path)))
    return p


ALL_KINDS = ("sine", "sweep", "bump", "random", "replay")


# --- contiguity, reset, seeds ---------------------------------------------------------------
@pytest.mark.parametrize("kind", ALL_KINDS)
def test_small_blocks_equal_one_big_block_for_every_kind(kind: str, disp_csv: Path) -> None:
    n_total = 2 * CHUNK_SAMPLES + 2500  # crosses chunk boundaries and the sweep/bump end
    whole = make_excitation(_params(kind, path=disp_csv), DT, 7).next_block(n_total)
    exc = make_excitation(_params(kind, path=disp_csv), DT, 7)
    sizes = [10] * 500 + [1, 7, 0, CHUNK_SAMPLES + 3, 13]
    parts = [exc.next_block(n) for n in sizes]
    parts.append(exc.next_block(n_total - sum(sizes)))
    for j in range(3):
        joined = np.concatenate([p[j] for p in parts])
        assert joined.dtype == np.float64
        np.testing.assert_array_equal(joined, whole[j])
    assert exc.time_s == pytest.approx(n_total * DT)


@pytest.mark.parametrize("kind", ALL_KINDS)
def test_reset_repeats_the_same_samples(kind: str, disp_csv: Path) -> None:
    exc = make_excitation(_params(kind, path=disp_csv), DT, 3)
    first = [exc.next_block(10) for _ in range(600)]
    first = [np.concatenate([b[j] for b in first]) for j in range(3)]
    exc.reset()
    assert exc.time_s == 0.0
    again = exc.next_block(6000)
    for j in range(3):
        np.testing.assert_array_equal(first[j], again[j])


def test_same_seed_same_road_and_different_seed_different_road() -> None:
    p = ExcitationParams(kind="random")
    a = make_excitation(p, DT, 11).next_block(5000)[2]
    b = make_excitation(p, DT, 11).next_block(5000)[2]
    c = make_excitation(p, DT, 12).next_block(5000)[2]
    np.testing.assert_array_equal(a, b)
    assert np.corrcoef(a[1000:], c[1000:])[0, 1] < 0.5


def test_blocks_are_read_only_views_of_length_n() -> None:
    exc = make_excitation(ExcitationParams(kind="sine"), DT, 0)
    z, v, a = exc.next_block(10)
    assert z.shape == v.shape == a.shape == (10,)
    with pytest.raises(ValueError):
        z[0] = 1.0
    assert exc.next_block(0)[0].shape == (0,)
    with pytest.raises(ValueError):
        exc.next_block(-1)


# --- analytic kinds -------------------------------------------------------------------------
def _fd_check(
    z: np.ndarray, v: np.ndarray, a: np.ndarray, dt: float, skip=None, rel: float = 1e-4
) -> None:
    """Central differences of z and v match v and a (relative to their ranges)."""
    dz = (z[2:] - z[:-2]) / (2 * dt)
    dv = (v[2:] - v[:-2]) / (2 * dt)
    keep = np.ones(len(dz), bool) if skip is None else ~skip[1:-1]
    assert np.max(np.abs(dz - v[1:-1])[keep]) < rel * np.ptp(v) + 1e-12
    assert np.max(np.abs(dv - a[1:-1])[keep]) < rel * np.ptp(a) + 1e-12


def test_sine_matches_formula_after_fade_and_starts_at_rest() -> None:
    p = SineParams(freq_hz=1.5, amplitude_m=0.01, fade_in_periods=2.0)
    exc = make_excitation(ExcitationParams(kind="sine", sine=p), DT, 0)
    z, v, a = exc.next_block(10_000)
    t = np.arange(10_000) * DT
    w = 2 * np.pi * 1.5
    after = t >= 2.0 / 1.5
    np.testing.assert_allclose(z[after], 0.01 * np.sin(w * t[after]), atol=1e-12)
    np.testing.assert_allclose(v[after], 0.01 * w * np.cos(w * t[after]), atol=1e-12)
    np.testing.assert_allclose(a[after], -0.01 * w * w * np.sin(w * t[after]), atol=1e-10)
    assert (z[0], v[0], a[0]) == (0.0, 0.0, 0.0)
    assert np.max(np.abs(np.diff(a))) < 1e-3 * np.ptp(a) * 10  # no acceleration step
    _fd_check(z, v, a, DT)


def test_sine_without_fade_starts_at_full_amplitude() -> None:
    p = SineParams(freq_hz=2.0, amplitude_m=0.02, fade_in_periods=0.0)
    _, v, _ = make_excitation(ExcitationParams(kind="sine", sine=p), DT, 0).next_block(5)
    assert v[0] == pytest.approx(0.02 * 2 * np.pi * 2.0)


def test_sweep_matches_chirp_formula_and_derivatives() -> None:
    exc = make_excitation(ExcitationParams(kind="sweep"), DT, 0)
    assert exc.duration_s == 40.0
    z, v, a = exc.next_block(40_001)
    t = np.arange(40_001) * DT
    phi = 2 * np.pi * (t + 2.0 * t**2 / 80.0)
    d1 = 2 * np.pi * (1.0 + 2.0 * t / 40.0)
    np.testing.assert_allclose(z, 0.03 * np.sin(phi), atol=1e-12)
    np.testing.assert_allclose(v, 0.03 * d1 * np.cos(phi), atol=1e-11)
    np.testing.assert_allclose(
        a, 0.03 * (2 * np.pi * 2.0 / 40.0 * np.cos(phi) - d1**2 * np.sin(phi)), atol=1e-9
    )
    _fd_check(z, v, a, DT)


def test_sweep_instantaneous_frequency_goes_from_1_to_3_hz_in_40_s() -> None:
    z, _, _ = make_excitation(ExcitationParams(kind="sweep"), DT, 0).next_block(40_000)
    t = np.arange(40_000) * DT
    up = np.flatnonzero((z[:-1] < 0) & (z[1:] >= 0))
    tc = t[up] - z[up] / (z[up + 1] - z[up]) * DT  # interpolated upward zero crossings
    f_meas = 1.0 / np.diff(tc)
    t_mid = 0.5 * (tc[1:] + tc[:-1])
    np.testing.assert_allclose(f_meas, 1.0 + 2.0 * t_mid / 40.0, rtol=2e-3)
    assert t_mid[0] < 2.0 and f_meas[0] < 1.1
    assert t_mid[-1] > 39.0 and f_meas[-1] > 2.95


def test_sweep_holds_still_at_its_end_value_past_its_duration() -> None:
    p = ExcitationParams(kind="sweep", sweep=SweepParams(duration_s=2.0, f0_hz=1.0, f1_hz=1.25))
    z, v, a = make_excitation(p, DT, 0).next_block(5000)
    end = 0.03 * math.sin(2 * math.pi * (2.0 + 0.25 * 2.0 / 2))
    np.testing.assert_allclose(z[2001:], end, atol=1e-12)
    assert not v[2001:].any() and not a[2001:].any()


def test_sweep_fade_tapers_both_ends_to_rest() -> None:
    p = ExcitationParams(kind="sweep", sweep=SweepParams(duration_s=10.0, fade_s=1.0))
    z, v, a = make_excitation(p, DT, 0).next_block(10_001)
    assert abs(v[0]) < 1e-12 and abs(v[-1]) < 1e-12 and abs(z[-1]) < 1e-12
    t = np.arange(10_001) * DT
    fade_ends = (np.abs(t - 1.0) < 2.5 * DT) | (np.abs(t - 9.0) < 2.5 * DT)  # w'' steps there
    _fd_check(z, v, a, DT, skip=fade_ends)


def test_bump_matches_raised_cosine_at_the_given_speed() -> None:
    p = BumpParams(height_m=0.025, length_m=1.0, speed_kmh=10.0, start_s=1.0, tail_s=2.0)
    exc = make_excitation(ExcitationParams(kind="bump", bump=p), DT, 0)
    tau = 1.0 / (10.0 / 3.6)
    assert exc.duration_s == pytest.approx(1.0 + tau + 2.0)
    z, v, a = exc.next_block(5000)
    t = np.arange(5000) * DT
    on = (t >= 1.0) & (t <= 1.0 + tau)
    x = 2 * np.pi * (t - 1.0) / tau
    np.testing.assert_allclose(z[on], 0.0125 * (1 - np.cos(x[on])), atol=1e-12)
    np.testing.assert_allclose(v[on], 0.0125 * 2 * np.pi / tau * np.sin(x[on]), atol=1e-12)
    np.testing.assert_allclose(a[on], 0.0125 * (2 * np.pi / tau) ** 2 * np.cos(x[on]), atol=1e-10)
    assert not z[~on].any() and not v[~on].any() and not a[~on].any()
    assert z.max() == pytest.approx(0.025, rel=1e-5)
    edges = np.zeros(5000, bool)
    for k in np.flatnonzero(np.diff(on.astype(int))):
        edges[max(k - 1, 0) : k + 3] = True
    _fd_check(z, v, a, DT, skip=edges)


# --- random road ----------------------------------------------------------------------------
def _band_error_db(iso_class: str, speed_kmh: float, seed: int) -> np.ndarray:
    """Welch PSD of the road, averaged per ~octave over 0.05-2 cycles/m, against ISO 8608, dB."""
    dt = 2e-3
    p = ExcitationParams(
        kind="random",
        random=RandomRoadParams(iso_class=iso_class, speed_kmh=speed_kmh, cabin="none"),
    )
    z, _, _ = make_excitation(p, dt, seed).next_block(int(600.0 / dt))
    z = z[int(20.0 / dt) :]  # the low cut's start-up transient
    v = speed_kmh / 3.6
    f, g = welch(z, fs=1 / dt, nperseg=int(32.0 / dt))
    n, gd = f / v, g * v  # temporal -> spatial PSD
    edges = np.geomspace(0.05, 2.0, 6)
    out = []
    for lo, hi in itertools.pairwise(edges):
        m = (n >= lo) & (n < hi)
        iso = ISO_GD[iso_class] * (n[m] / 0.1) ** -2
        out.append(10 * np.log10(gd[m].mean() / iso.mean()))
    return np.array(out)


@pytest.mark.parametrize(("iso_class", "speed_kmh"), [("B", 36.0), ("D", 72.0), ("D", 36.0)])
def test_road_psd_matches_its_iso_8608_class_within_1_db_per_octave(
    iso_class: str, speed_kmh: float
) -> None:
    err = _band_error_db(iso_class, speed_kmh, seed=5)
    assert np.all(np.abs(err) < 1.0), err


def test_road_psd_of_a_neighbour_class_is_6_db_away() -> None:
    err = _band_error_db("C", 36.0, seed=5) + 10 * np.log10(ISO_GD["C"] / ISO_GD["B"])
    assert np.all(np.abs(err - 6.02) < 1.0), err


def test_iso_8608_class_table_is_the_standard_one() -> None:
    assert ISO8608_GD_N0.keys() == ISO_GD.keys()
    for c, g in ISO_GD.items():
        assert ISO8608_GD_N0[c] == pytest.approx(g, rel=1e-12)


def _quarter_car(f: np.ndarray, fb: float, zeta: float, fw: float, mu: float) -> np.ndarray:
    """zv / r of the 2-DOF quarter car, derived by hand (see RandomRoadExcitation)."""
    s = 2j * np.pi * f
    wb, wt = 2 * np.pi * fb, 2 * np.pi * fw
    pp = 2 * zeta * wb * s + wb**2
    return mu * wt**2 * pp / (mu * (s**2 + wt**2) * (s**2 + pp) + s**2 * pp)


def test_cabin_filter_transfer_matches_its_design_at_a_few_frequencies() -> None:
    dt = 2e-3
    rp = RandomRoadParams(
        iso_class="C",
        speed_kmh=50.0,
        body_freq_hz=1.8,
        body_damping=0.3,
        wheel_freq_hz=11.0,
        mass_ratio=0.12,
    )
    road = make_excitation(
        ExcitationParams(kind="random", random=dataclasses.replace(rp, cabin="none")), dt, 9
    ).next_block(100_000)[0]
    exc = make_excitation(ExcitationParams(kind="random", random=rp), dt, 9)
    floor = exc.next_block(100_000)[0]
    f, pxy = csd(road, floor, fs=1 / dt, nperseg=8192)
    _, pxx = welch(road, fs=1 / dt, nperseg=8192)
    h_est = pxy / pxx
    probes = np.array([0.5, 1.0, 1.8, 3.0, 6.0, 11.0])
    want = _quarter_car(probes, 1.8, 0.3, 11.0, 0.12)
    got = np.array([h_est[np.argmin(np.abs(f - fp))] for fp in probes])
    want_on_bins = _quarter_car(
        f[[np.argmin(np.abs(f - fp)) for fp in probes]], 1.8, 0.3, 11.0, 0.12
    )
    np.testing.assert_allclose(np.abs(got), np.abs(want_on_bins), rtol=0.03)
    np.testing.assert_allclose(np.angle(got / want_on_bins), 0.0, atol=0.03)
    assert isinstance(exc, RandomRoadExcitation)
    np.testing.assert_allclose(exc.cabin_transfer(probes), want, rtol=1e-9)
    assert np.abs(want).max() > 1.5  # the body resonance is there


def test_random_floor_derivatives_are_consistent_with_its_displacement() -> None:
    exc = make_excitation(ExcitationParams(kind="random"), DT, 1)
    z, v, a = exc.next_block(20_000)
    dz = (z[2:] - z[:-2]) / (2 * DT)
    dv = (v[2:] - v[:-2]) / (2 * DT)
    assert np.std(dz - v[1:-1]) < 1e-3 * np.std(v)
    assert np.std(dv - a[1:-1]) < 0.05 * np.std(a)
    assert (z[0], v[0], a[0]) == (0.0, 0.0, 0.0)


def test_random_floor_rms_matches_the_designed_psd_and_scale_is_a_gain() -> None:
    rp = RandomRoadParams()
    exc = make_excitation(ExcitationParams(kind="random", random=rp), DT, 4)
    a = exc.next_block(300_000)[2][5000:]
    assert isinstance(exc, RandomRoadExcitation)
    f = np.linspace(0.001, 499.0, 200_000)
    designed = math.sqrt(np.sum(exc.floor_psd(f, 2)) * (f[1] - f[0]))
    assert np.std(a) == pytest.approx(designed, rel=0.05)
    scaled = make_excitation(
        ExcitationParams(kind="random", random=dataclasses.replace(rp, scale=2.0)), DT, 4
    ).next_block(300_000)[2][5000:]
    np.testing.assert_allclose(scaled, 2.0 * a, rtol=1e-12, atol=1e-12)


# --- replay ---------------------------------------------------------------------------------
def test_replay_of_displacement_round_trips_with_smooth_derivatives(disp_csv: Path) -> None:
    exc = make_excitation(_params("replay", path=disp_csv), DT, 0)
    assert exc.duration_s == pytest.approx(20.0)
    z, v, a = exc.next_block(20_001)
    t = np.arange(20_001) * DT
    w1, w2 = 2 * np.pi * 1.3, 2 * np.pi * 4.1
    zt = 0.008 * np.sin(w1 * t) + 0.003 * np.sin(w2 * t + 0.5)
    vt = 0.008 * w1 * np.cos(w1 * t) + 0.003 * w2 * np.cos(w2 * t + 0.5)
    at = -0.008 * w1**2 * np.sin(w1 * t) - 0.003 * w2**2 * np.sin(w2 * t + 0.5)
    mid = (t > 0.5) & (t < 19.5)  # the zero-phase filter's end effects
    assert np.max(np.abs(z - zt)[mid]) < 1e-3 * np.ptp(zt)
    assert np.max(np.abs(v - vt)[mid]) < 1e-2 * np.ptp(vt)
    assert np.max(np.abs(a - at)[mid]) < 2e-2 * np.ptp(at)
    _fd_check(z, v, a, DT, rel=1e-3)  # central differences err by ~a'' dt^2 / 6 here


def test_replay_of_acceleration_integrates_without_drift(tmp_path: Path) -> None:
    t = np.arange(0.0, 60.0 + 1e-9, 0.004)
    w1, w2 = 2 * np.pi * 1.1, 2 * np.pi * 3.7
    acc = 1.0 * np.sin(w1 * t) + 0.5 * np.cos(w2 * t) + 0.05  # with a sensor offset
    path = _write_csv(tmp_path / "acc.csv", ["time", "acc"], np.c_[t, acc])
    rp = ReplayParams(path=str(path), time_column="time")
    exc = make_excitation(ExcitationParams(kind="replay", replay=rp), DT, 0)
    z, v, a = exc.next_block(60_001)
    tg = np.arange(60_001) * DT
    mid = (tg > 10.0) & (tg < 50.0)
    at = np.sin(w1 * tg) + 0.5 * np.cos(w2 * tg)
    vt = -np.cos(w1 * tg) / w1 + 0.5 * np.sin(w2 * tg) / w2
    zt = -np.sin(w1 * tg) / w1**2 - 0.5 * np.cos(w2 * tg) / w2**2
    assert np.max(np.abs(a - at)[mid]) < 0.02
    assert np.max(np.abs(v - vt)[mid]) < 0.02 * np.ptp(vt)
    assert np.max(np.abs(z - zt)[mid]) < 0.03 * np.ptp(zt)
    assert np.max(np.abs(z)) < 2 * np.max(np.abs(zt))  # no quadratic drift from the offset
    _fd_check(z, v, a, DT)


def test_replay_holds_the_last_displacement_after_the_record(disp_csv: Path) -> None:
    exc = make_excitation(_params("replay", path=disp_csv), DT, 0)
    z, v, a = exc.next_block(25_000)
    assert np.all(z[20_001:] == z[20_000])
    assert not v[20_001:].any() and not a[20_001:].any()


def test_replay_resamples_a_non_uniform_time_base(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.002, 0.006, 3000))
    t -= t[0]
    path = _write_csv(tmp_path / "u.csv", ["t", "zv"], np.c_[t, 0.01 * np.sin(2 * t)])
    z, _, _ = make_excitation(_params("replay", path=path), DT, 0).next_block(5000)
    tg = np.arange(5000) * DT
    np.testing.assert_allclose(z[500:-500], 0.01 * np.sin(2 * tg[500:-500]), atol=2e-5)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("t,zv\n0,0\n0.1,0\n0.1,0.2\n", "not strictly increasing at line 4"),
        ("t,zv\n0,0\n0.1,nan\n0.2,0\n", "line 3: column 'zv'"),
        ("t,zv\n0,0\n0.1,abc\n0.2,0\n", "'abc' is not a finite number"),
        ("t,zv\n0,0\n0.1\n0.2,0\n", "line 3"),
        ("time,zv\n0,0\n0.1,0\n", "no column 't'.*header: time, zv"),
        ("t,x\n0,0\n0.1,0\n", "no column 'acc'"),
        ("", "empty file"),
        ("t,zv\n0,0\n", "at least 2 data rows"),
    ],
)
def test_replay_rejects_bad_files_with_clear_errors(tmp_path: Path, content: str, match: str):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(ReplayError, match=match):
        make_excitation(_params("replay", path=path), DT, 0)


def test_replay_of_a_missing_file_names_it(tmp_path: Path) -> None:
    with pytest.raises(ReplayError, match=r"nope\.csv: no such file"):
        make_excitation(_params("replay", path=tmp_path / "nope.csv"), DT, 0)
    with pytest.raises(ValueError, match="no file given"):
        make_excitation(ExcitationParams(kind="replay"), DT, 0)


# --- factory and parsing --------------------------------------------------------------------
def test_make_excitation_rejects_out_of_bounds_parameters() -> None:
    with pytest.raises(ValueError, match=r"sine.freq_hz: -1.0 is below the minimum 0.01 Hz"):
        make_excitation(ExcitationParams(sine=SineParams(freq_hz=-1.0)), DT, 0)
    with pytest.raises(ValueError, match="dt_s"):
        make_excitation(ExcitationParams(), 0.0, 0)


def test_parse_scenario_accepts_every_form() -> None:
    assert parse_scenario("sweep").kind == "sweep"
    p = parse_scenario("sine:freq_hz=2,amplitude_m=0.01")
    assert (p.kind, p.sine.freq_hz, p.sine.amplitude_m) == ("sine", 2.0, 0.01)
    p = parse_scenario("random:iso_class=D,speed_kmh=60")
    assert (p.kind, p.random.iso_class, p.random.speed_kmh) == ("random", "D", 60.0)
    p = parse_scenario("replay:data/floor.csv")
    assert (p.kind, p.replay.path) == ("replay", "data/floor.csv")
    p = parse_scenario("replay:f.csv,quantity=acceleration,drift_cut_hz=0.2")
    assert (p.replay.path, p.replay.quantity, p.replay.drift_cut_hz) == (
        "f.csv",
        "acceleration",
        0.2,
    )
    base = parse_scenario("bump:height_m=0.05")
    p = parse_scenario("bump:speed_kmh=20", base)
    assert (p.bump.height_m, p.bump.speed_kmh) == (0.05, 20.0)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("sinus", "unknown kind 'sinus'.*expected <kind>"),
        ("sine:freq=2", "unknown key 'freq' for sine; valid keys: freq_hz, amplitude_m"),
        ("sine:freq_hz=fast", "freq_hz='fast'.*valid keys for sine"),
        ("sine:freq_hz", "'freq_hz' is not key=value.*keys for sine: freq_hz"),
        ("random:iso_class=Z", "iso_class: expected one of A, B"),
        ("bump:speed_kmh=-3", r"bump.speed_kmh: -3.0 is below the minimum 0.1 km/h"),
        ("sweep:f1_hz=nan", "sweep.f1_hz: expected a number, got NaN"),
    ],
)
def test_parse_scenario_rejects_bad_forms_with_the_expected_form(text: str, match: str):
    with pytest.raises(ValueError, match=match):
        parse_scenario(text)


def test_replay_of_a_file_that_is_not_text_is_a_replay_error(tmp_path: Path) -> None:
    path = tmp_path / "latin1.csv"
    path.write_bytes(b"t,zv\n0,0\n1,\xe9\n")
    with pytest.raises(ReplayError, match=r"latin1\.csv: not UTF-8 text"):
        make_excitation(_params("replay", path=path), DT, 0)
