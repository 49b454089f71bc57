"""A record made 30 days into the vehicle computer's uptime (the loop's clock is CLOCK_MONOTONIC:
``t_s`` is about 2.6e6 s) keeps the 100 Hz grid to the microsecond and analyzes as the same run
made just after boot: the same figures, the cycle numbers and the time grid consistent, from the
CSV, MDF4 and MCAP alike.

With 9 significant digits (the format before) ``t_s`` had 10 ms steps there: the 0.7 ms phase
offset of the grid was lost and a grid point near the middle of a step could repeat a time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hal.base import VirtualClock
from regenctl.runtime import app
from regenctl.runtime.config import parse_config
from regenctl.runtime.loop import ControlLoop
from regenctl.runtime.telemetry.reader import read_telemetry
from regenctl.runtime.telemetry.schema import COLUMNS, INTEGER_COLUMN_NAMES
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter
from regenctl.studies.evaluation.analysis import analyze_telemetry

pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")

DAYS_30 = 30 * 86400.0
#: A run with an aux_channel fault (NaN current) and half a second of NaN deflection (unhealthy
#: samples): an excluded span in the analysis; the skipped periods are bridged gaps.
CONFIG = {
    "hal": {
        "sim": {
            "seed": 3,
            "faults": {
                "current": {"mode": "nan", "start_s": 4.0, "duration_s": 2.0},
                "deflection": {"mode": "nan", "start_s": 12.0, "duration_s": 0.5},
            },
        }
    }
}
#: Wake-ups that oversleep (index: seconds late): skipped periods, gaps in the cycle numbers.
STALLS = {700: 0.035, 1500: 0.012}
#: The daemon's phase offset of the grid (loop.phase_offset_s), s.
PHASE_S = 0.0007
#: Columns measured with perf_counter (they differ from run to run).
TIMED = ("read_us", "compute_us", "write_us")


class StallingClock(VirtualClock):
    def __init__(self, start_s: float) -> None:
        super().__init__(start_s)
        self.wakes = 0

    def sleep_until(self, deadline_s: float) -> float:
        t = super().sleep_until(deadline_s)
        extra = STALLS.get(self.wakes, 0.0)
        self.wakes += 1
        self.advance(extra)
        return t + extra


def _run(start_s: float, path: Path) -> int:
    """20 s of the simulated seat on a loop clock starting at ``start_s``, on the daemon's grid
    (phase offset included); returns the cycles run."""
    cfg = parse_config(CONFIG)
    clock = StallingClock(start_s)
    sensors, drive = app.build_hal(cfg, clock)
    controller = app.build_controller(cfg, app.build_law(cfg))
    telemetry = TelemetryWriter(TelemetryConfig(path=str(path)))
    loop = ControlLoop(
        sensors,
        drive,
        controller,
        clock,
        cfg.period_s,
        telemetry=telemetry,
        phase_offset_s=cfg.loop.phase_offset_s,
        stats_interval_s=0.0,
    )
    res = app.execute(loop, telemetry, 20.0)
    assert res.telemetry_rows == res.cycles and res.missed_deadlines == 4
    return res.cycles


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[Path, int]]:
    d = tmp_path_factory.mktemp("uptime")
    out = {}
    for name, start in (("boot", 0.0), ("30 days", DAYS_30)):
        path = d / f"{name.replace(' ', '_')}.csv"
        out[name] = (path, _run(start, path))
    return out


def test_t_s_holds_the_grid_to_the_microsecond_30_days_into_uptime(runs):
    path, cycles = runs["30 days"]
    data = read_telemetry(path)
    t, k = data["t_s"], data["cycle"]
    assert t.size == cycles and DAYS_30 < t[0] <= DAYS_30 + 0.01
    # the first grid point: whole periods plus the phase offset (0.7 ms), to the microsecond
    whole = (t[0] - PHASE_S) / 0.01
    assert abs(whole - round(whole)) * 0.01 < 1e-6
    # every row at its grid point t0 + cycle * period, to the microsecond
    assert np.max(np.abs(t - (t[0] + (k - k[0]) * 0.01))) < 1e-6
    assert set(np.round(np.diff(t), 6)) == {0.01, 0.04, 0.02}  # the two stalls' skips
    assert set(np.diff(k).astype(int)) == {1, 4, 2}


def test_the_run_30_days_into_uptime_is_the_run_after_boot_shifted_in_time(runs):
    """The same grid, cycles, faults, branches and measurements; the estimates and the commands
    agree to 1e-6 of each column's range (the estimator's time steps, from the samples' time
    stamps, round differently at 2.6e6 s)."""
    boot, late = read_telemetry(runs["boot"][0]), read_telemetry(runs["30 days"][0])
    shift = late["t_s"] - boot["t_s"]
    assert np.max(np.abs(shift - DAYS_30)) < 1e-6
    for c in COLUMNS:
        if c in INTEGER_COLUMN_NAMES:
            assert np.array_equal(boot[c], late[c]), c
        elif c not in ("t_s", *TIMED):
            x, y = boot[c], late[c]
            assert np.array_equal(np.isnan(x), np.isnan(y)), c
            ok = ~np.isnan(x)
            assert np.max(np.abs(x[ok] - y[ok])) <= 1e-6 * np.max(np.abs(x[ok])) + 1e-12, c
    for c in ("seat_acc_mps2", "base_acc_mps2", "angle_meas_deg", "health", "fault", "missed"):
        assert np.array_equal(boot[c], late[c], equal_nan=True), c  # the seat's own, exactly


def _close(a, b, path: str = "") -> None:
    """Two analysis reports equal: numbers to 1e-6 relative (fs comes from t_s steps that are
    exact to about 1e-9 s at this uptime, 1e-17 s after boot)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for key in a:
            _close(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{i}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-9, nan_ok=True), path
    else:
        assert a == b, path


def _report(path: Path, shift_s: float = 0.0) -> dict:
    r = analyze_telemetry(path, settle_s=1.0)
    r["segments"]["excluded_spans_s"] = [
        [a - shift_s, b - shift_s] for a, b in r["segments"]["excluded_spans_s"]
    ]
    r.pop("plots", None)
    del r["source"], r["compute_us"]  # the source's name; perf_counter timing
    return r


def test_the_record_30_days_into_uptime_analyzes_as_the_one_after_boot(runs):
    boot = _report(runs["boot"][0])
    late = _report(runs["30 days"][0], DAYS_30)
    assert late["fs_hz"] == pytest.approx(100.0, rel=1e-6)
    assert late["missing_cycles"] == 4 and late["missed_periods"] == 4
    assert late["segments"]["excluded_spans_s"], "the dropout is excluded"
    assert late["faults"]["aux_channel"] == 200 and late["faults"]["unhealthy_sample"] == 50
    _close(late, boot)


def test_mdf4_and_mcap_records_30_days_into_uptime_keep_t_s_and_analyze_alike(runs, tmp_path):
    pytest.importorskip("asammdf")
    pytest.importorskip("mcap")
    from regenctl.studies.export import export_record, read_record

    path = runs["30 days"][0]
    csv = read_telemetry(path)
    want = _report(path)
    for fmt in ("mf4", "mcap"):
        out = export_record(path, fmt, tmp_path / f"run.{fmt}")
        assert np.array_equal(read_record(out)["t_s"], csv["t_s"]), fmt
        _close(_report(out), want, fmt)
