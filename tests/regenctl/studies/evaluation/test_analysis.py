"""``regenctl analyze``: ISO 2631 figures of a recorded telemetry CSV, healthy segments only."""

from __future__ import annotations

import json
import math
import struct
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from regenctl.runtime.telemetry.schema import COLUMNS
from regenctl.studies.evaluation import analysis
from regenctl.studies.evaluation.iso2631 import weighting_gain

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --- telemetry ------------------------------------------------------------------------------
def _write_telemetry(
    path: Path,
    seconds: float = 30.0,
    drop: int = 0,
    edit: Callable[[dict[str, np.ndarray]], None] | None = None,
) -> dict[str, float]:
    """A 100 Hz record: seat 0.8 m/s^2 at 4 Hz, floor 1.5 m/s^2 at 2 Hz, 3 faulty rows at
    0.1 s, 3 missed periods at 0.5 s; ``drop`` rows removed from 10 s on; ``edit`` may change
    the columns (row i = cycle i) before they are written."""
    fs = 100.0
    n = int(seconds * fs)
    cycle = np.arange(n, dtype=float)
    t = cycle / fs
    seat_f, seat_amp, base_f, base_amp = 4.0, 0.8, 2.0, 1.5
    cols = {c: np.zeros(n) for c in COLUMNS}
    cols["t_s"], cols["cycle"] = t, cycle
    cols["seat_acc_mps2"] = seat_amp * np.sin(2 * np.pi * seat_f * t)
    cols["base_acc_mps2"] = base_amp * np.sin(2 * np.pi * base_f * t)
    cols["re_cmd_ohm"] = np.full(n, 20.0)
    cols["angle_meas_deg"] = np.full(n, 40.0)
    cols["current_a"] = np.full(n, 0.5)
    cols["power_w"] = np.full(n, 5.0)
    cols["voltage_v"] = np.full(n, 10.0)
    cols["fault"][10:13] = 2
    cols["missed"][50] = 3
    if edit is not None:
        edit(cols)
    keep = np.ones(n, dtype=bool)
    if drop:
        keep[1000 : 1000 + drop] = False
    table = np.column_stack([cols[c][keep] for c in COLUMNS])
    np.savetxt(path, table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.9g")
    return {
        "seat_f": seat_f,
        "seat_rms": seat_amp / math.sqrt(2),
        "base_f": base_f,
        "base_rms": base_amp / math.sqrt(2),
    }


def test_analyze_telemetry_of_a_known_sine_gives_w_of_f_times_rms(tmp_path: Path) -> None:
    csv = tmp_path / "run.csv"
    k = _write_telemetry(csv)
    rep = analysis.analyze_telemetry(csv)
    ride = rep["ride"]
    seat_aw = weighting_gain("Wk", k["seat_f"]) * k["seat_rms"]
    base_aw = weighting_gain("Wk", k["base_f"]) * k["base_rms"]
    assert rep["fs_hz"] == pytest.approx(100.0)
    assert ride["rms"] == pytest.approx(k["seat_rms"], rel=1e-3)
    assert ride["fw_rms"] == pytest.approx(seat_aw, rel=0.01)
    assert ride["floor_fw_rms"] == pytest.approx(base_aw, rel=0.01)
    assert ride["seat"] == pytest.approx(seat_aw / base_aw, rel=0.02)
    assert rep["power_w"]["rms"] == pytest.approx(5.0)
    assert rep["energy_j"] == pytest.approx(5.0 * 30.0, rel=1e-3)
    assert rep["re_meas_ohm"]["mean"] == pytest.approx(20.0)
    assert rep["faults"]["unhealthy_sample"] == 3
    assert rep["missed_periods"] == 3
    assert rep["missing_cycles"] == 0
    assert "50 Hz" in rep["note"]
    json.loads(json.dumps(rep))
    assert "FW-RMS" in analysis.telemetry_text(rep)


def test_analyze_telemetry_fills_and_counts_missing_cycles(tmp_path: Path) -> None:
    csv = tmp_path / "gaps.csv"
    k = _write_telemetry(csv, drop=5)
    rep = analysis.analyze_telemetry(csv)
    assert rep["missing_cycles"] == 5
    assert rep["rows"] == 2995
    assert rep["ride"]["duration_s"] == pytest.approx(30.0)
    assert rep["ride"]["rms"] == pytest.approx(k["seat_rms"], rel=0.01)


def _nan_seat(start_s: float, length_s: float) -> Callable[[dict[str, np.ndarray]], None]:
    def edit(cols: dict[str, np.ndarray]) -> None:
        a = round(start_s * 100)
        cols["seat_acc_mps2"][a : a + round(length_s * 100)] = math.nan

    return edit


def test_a_long_nan_gap_is_excluded_not_interpolated(tmp_path: Path) -> None:
    clean, gap = tmp_path / "clean.csv", tmp_path / "gap.csv"
    _write_telemetry(clean, seconds=60.0)
    _write_telemetry(gap, seconds=60.0, edit=_nan_seat(20.0, 10.0))
    ref, rep = analysis.analyze_telemetry(clean), analysis.analyze_telemetry(gap)
    # a straight line over a third of a 4 Hz sine would take ~9 % off a_w; the segments
    # weighted separately lose only their start-up transient
    for key in ("rms", "fw_rms", "floor_fw_rms", "seat", "mtvv"):
        assert rep["ride"][key] == pytest.approx(ref["ride"][key], rel=0.005), key
    # the dose adds up over the evaluated time: 50 s of the same vibration
    assert rep["ride"]["vdv"] == pytest.approx(ref["ride"]["vdv"] * (50 / 60) ** 0.25, rel=0.005)
    assert rep["ride"]["duration_s"] == pytest.approx(50.0)
    seg = rep["segments"]
    assert seg["count"] == 2
    assert seg["excluded_s"] == pytest.approx(10.0)
    assert seg["excluded_spans_s"] == [pytest.approx([20.0, 30.0])]
    assert seg["evaluated_s"] == pytest.approx(50.0)
    assert ref["segments"]["excluded_s"] == 0.0 and ref["segments"]["count"] == 1
    text = analysis.telemetry_text(rep)
    assert "excluded 10.00 s (20.00-30.00 s)" in text
    assert "2 healthy segments" in text
    json.loads(json.dumps(rep))


@pytest.mark.parametrize(
    ("column", "value"),
    [("fault", 3.0), ("health", 1.0), ("health", 4.0)],  # write error; deflection; base acc
)
def test_faulty_rows_and_unhealthy_control_channels_are_excluded(
    tmp_path: Path, column: str, value: float
) -> None:
    def edit(cols: dict[str, np.ndarray]) -> None:
        cols[column][1500:2000] = value

    csv = tmp_path / "bad.csv"
    _write_telemetry(csv, edit=edit)
    rep = analysis.analyze_telemetry(csv)
    assert rep["segments"]["excluded_spans_s"] == [pytest.approx([15.0, 20.0])]
    assert rep["ride"]["duration_s"] == pytest.approx(25.0)


def test_an_unhealthy_channel_the_law_does_not_use_is_counted_not_excluded(
    tmp_path: Path,
) -> None:
    def edit(cols: dict[str, np.ndarray]) -> None:
        cols["health"][1500:2000] = 8  # bit 3: current

    csv = tmp_path / "cur.csv"
    _write_telemetry(csv, edit=edit)
    rep = analysis.analyze_telemetry(csv)
    assert rep["segments"]["excluded_s"] == 0.0
    assert rep["unhealthy_rows"] == 500


def test_gaps_up_to_the_limit_are_bridged_and_longer_ones_split(tmp_path: Path) -> None:
    limit = analysis.TelemetryParams().max_gap_samples
    short, long_ = tmp_path / "short.csv", tmp_path / "long.csv"
    _write_telemetry(short, edit=_nan_seat(12.0, limit / 100))
    _write_telemetry(long_, edit=_nan_seat(12.0, (limit + 1) / 100))
    s, lg = analysis.analyze_telemetry(short), analysis.analyze_telemetry(long_)
    # the 3 faulty rows at 0.1 s are bridged too
    assert s["filled_samples"] == limit + 3
    assert s["segments"]["count"] == 1 and s["segments"]["excluded_s"] == 0.0
    assert lg["filled_samples"] == 3
    assert lg["segments"]["count"] == 2
    assert lg["segments"]["excluded_s"] == pytest.approx((limit + 1) / 100)


def test_long_missing_cycles_are_excluded(tmp_path: Path) -> None:
    csv = tmp_path / "hole.csv"
    _write_telemetry(csv, drop=1000)
    rep = analysis.analyze_telemetry(csv)
    assert rep["missing_cycles"] == 1000
    assert rep["segments"]["excluded_spans_s"] == [pytest.approx([10.0, 20.0])]
    assert rep["ride"]["duration_s"] == pytest.approx(20.0)


def test_short_healthy_segments_are_dropped_and_counted(tmp_path: Path) -> None:
    def edit(cols: dict[str, np.ndarray]) -> None:
        cols["seat_acc_mps2"][1000:1500] = math.nan
        cols["seat_acc_mps2"][1700:2200] = math.nan  # leaves 2 s healthy in between

    csv = tmp_path / "islands.csv"
    _write_telemetry(csv, edit=edit)
    rep = analysis.analyze_telemetry(csv)
    seg = rep["segments"]
    assert seg["dropped_short"] == 1
    assert seg["dropped_short_s"] == pytest.approx(2.0)
    assert seg["count"] == 2
    assert seg["excluded_spans_s"] == [pytest.approx([10.0, 22.0])]
    assert rep["ride"]["duration_s"] == pytest.approx(18.0)


def test_a_record_without_a_long_enough_healthy_segment_is_rejected(tmp_path: Path) -> None:
    def edit(cols: dict[str, np.ndarray]) -> None:
        for i in range(0, cols["t_s"].size, 200):  # 0.1 s gaps, healthy stretches of 1.9 s
            cols["base_acc_mps2"][i : i + 10] = math.inf

    csv = tmp_path / "bad.csv"
    _write_telemetry(csv, edit=edit)
    with pytest.raises(ValueError, match="no healthy segment"):
        analysis.analyze_telemetry(csv)


def test_segment_figures_combine_as_the_metrics_do_over_time() -> None:
    a = {"rms": 1.0, "fw_rms": 0.5, "vdv": 2.0, "mtvv": 0.7, "crest": 2.0, "floor_rms": 2.0,
         "floor_fw_rms": 1.0, "floor_vdv": 4.0, "duration_s": 10.0}  # fmt: skip
    b = {"rms": 2.0, "fw_rms": 1.0, "vdv": 3.0, "mtvv": 1.5, "crest": 3.0, "floor_rms": 2.0,
         "floor_fw_rms": 2.0, "floor_vdv": 5.0, "duration_s": 30.0}  # fmt: skip
    c = analysis.combine_ride_metrics([a, b])
    fw = math.sqrt((10 * 0.25 + 30 * 1.0) / 40)
    floor_fw = math.sqrt((10 * 1.0 + 30 * 4.0) / 40)
    assert c["fw_rms"] == pytest.approx(fw)
    assert c["rms"] == pytest.approx(math.sqrt((10 * 1 + 30 * 4) / 40))
    assert c["floor_fw_rms"] == pytest.approx(floor_fw)
    assert c["vdv"] == pytest.approx((2.0**4 + 3.0**4) ** 0.25)
    assert c["floor_vdv"] == pytest.approx((4.0**4 + 5.0**4) ** 0.25)
    assert c["mtvv"] == 1.5
    assert c["crest"] == pytest.approx(3.0 / fw)  # largest peak 3.0 x 1.0 over combined a_w
    assert c["seat"] == pytest.approx(fw / floor_fw)
    assert c["vdv_ratio"] == pytest.approx(c["vdv"] / c["floor_vdv"])
    assert c["duration_s"] == 40.0
    assert analysis.combine_ride_metrics([a]) == a


def test_non_finite_samples_of_other_channels_are_skipped_quietly(tmp_path: Path) -> None:
    def edit(cols: dict[str, np.ndarray]) -> None:
        cols["current_a"][100:110] = math.inf
        cols["power_w"][100:110] = math.inf
        cols["voltage_v"][200:203] = math.nan
        cols["angle_meas_deg"][300] = -math.inf

    csv = tmp_path / "inf.csv"
    _write_telemetry(csv, edit=edit)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rep = analysis.analyze_telemetry(csv, plots_dir=tmp_path / "p")
        text = analysis.telemetry_text(rep)
    assert rep["power_w"]["rms"] == pytest.approx(5.0)
    assert rep["power_w"]["skipped"] == 10
    assert rep["current_a"]["max"] == pytest.approx(0.5)
    assert rep["current_a"]["skipped"] == 10
    assert rep["voltage_v"]["skipped"] == 3
    assert rep["re_meas_ohm"]["skipped"] == 1
    assert rep["energy_j"] == pytest.approx(5.0 * (3000 - 10) / 100)
    assert rep["energy_skipped_samples"] == 10
    assert "energy 149.50 J (10 non-finite samples skipped)" in text
    assert rep["segments"]["excluded_s"] == 0.0  # the ride channels are fine


def test_wanted_commanded_and_measured_resistance_are_told_apart(tmp_path: Path) -> None:
    def edit(cols: dict[str, np.ndarray]) -> None:
        cols["angle_cmd_deg"][:] = 36.0  # rate-limited towards the wanted 20 Ohm

    csv = tmp_path / "re.csv"
    _write_telemetry(csv, edit=edit)
    rep = analysis.analyze_telemetry(csv, deg_per_ohm=2.0)
    assert rep["re_wanted_ohm"]["mean"] == pytest.approx(20.0)
    assert rep["re_commanded_ohm"]["mean"] == pytest.approx(18.0)
    assert rep["re_meas_ohm"]["mean"] == pytest.approx(20.0)
    text = analysis.telemetry_text(rep)
    assert "wanted 20.00 Ohm" in text
    assert "commanded 18.00 Ohm" in text
    assert "measured 20.00 Ohm" in text


def test_faults_are_printed_as_name_equals_count(tmp_path: Path) -> None:
    csv = tmp_path / "run.csv"
    _write_telemetry(csv)
    text = analysis.telemetry_text(analysis.analyze_telemetry(csv))
    assert "Faults: read_error=0, unhealthy_sample=3, write_error=0, rheostat_tracking=0," in text
    assert "aux_channel=0, controller_error=0;" in text
    assert "{" not in text


def test_a_bad_current_channel_keeps_the_ride_figures_and_is_counted(tmp_path: Path) -> None:
    """Fault 7 (aux_channel: current, voltage or angle bad) does not touch the seat's
    accelerations or its control, so those rows stay in the ride figures."""
    base = tmp_path / "base.csv"
    aux = tmp_path / "aux.csv"
    _write_telemetry(base)

    def dead_current(cols: dict[str, np.ndarray]) -> None:
        cols["fault"][500:900] = 7
        cols["current_a"][500:900] = np.nan

    _write_telemetry(aux, edit=dead_current)
    a, b = analysis.analyze_telemetry(base), analysis.analyze_telemetry(aux)
    assert b["faults"]["aux_channel"] == 400
    assert b["segments"] == a["segments"]
    assert b["ride"]["fw_rms"] == pytest.approx(a["ride"]["fw_rms"], rel=1e-9)
    assert b["current_a"]["skipped"] == 400


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    return struct.unpack(">II", head[16:24])


def test_analyze_telemetry_writes_its_plot_set(tmp_path: Path) -> None:
    csv = tmp_path / "run.csv"
    _write_telemetry(csv)
    rep = analysis.analyze_telemetry(csv, plots_dir=tmp_path / "p")
    assert len(rep["plots"]) == 4
    for f in map(Path, rep["plots"]):
        assert f.stat().st_size > 10_000
        assert _png_size(f) == (1000, 600)


def test_analyze_telemetry_plots_a_record_with_excluded_spans(tmp_path: Path) -> None:
    csv = tmp_path / "gap.csv"
    _write_telemetry(csv, seconds=30.0, edit=_nan_seat(12.0, 6.0))
    rep = analysis.analyze_telemetry(csv, plots_dir=tmp_path / "p")
    assert rep["segments"]["excluded_spans_s"] == [pytest.approx([12.0, 18.0])]
    assert len(rep["plots"]) == 3  # no segment of 20 s for H1
    for f in map(Path, rep["plots"]):
        assert f.stat().st_size > 10_000
        assert _png_size(f) == (1000, 600)
