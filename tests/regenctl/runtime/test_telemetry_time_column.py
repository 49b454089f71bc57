"""The ``t_s`` column is written exact to the microsecond at any uptime (the loop's clock is
CLOCK_MONOTONIC, seconds since boot): a 100 Hz grid read back from a file written 30 days, a year
or a century into uptime is the grid that was written."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from regenctl.runtime.telemetry.reader import TelemetryFileError, read_telemetry
from regenctl.runtime.telemetry.schema import (
    COLUMN_LIMITS,
    COLUMNS,
    INTEGER_COLUMN_NAMES,
    ROW_FORMAT,
)
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter

DAY_S = 86400.0
#: A float64 keeps the microsecond below 2**33 s (272 years of uptime).
MAX_EXACT_S = 2.0**33


def _row(t_s: float, k: int) -> tuple:
    return tuple(
        t_s if c == "t_s" else k if c == "cycle" else 0 if c in INTEGER_COLUMN_NAMES else 0.5
        for c in COLUMNS
    )


@given(st.integers(min_value=0, max_value=int(MAX_EXACT_S * 1e6) - 1))
def test_a_time_on_the_microsecond_is_written_as_exactly_that_microsecond(us):
    field = (ROW_FORMAT % _row(us / 1e6, 0)).split(",", 1)[0]
    assert round(float(field) * 1e6) == us
    assert field.endswith(f"{us % 1_000_000:06d}")  # six decimals: the microsecond itself


@given(st.floats(min_value=0.0, max_value=MAX_EXACT_S))
def test_any_time_is_written_to_within_half_a_microsecond(t):
    field = (ROW_FORMAT % _row(t, 0)).split(",", 1)[0]
    assert abs(float(field) - t) <= 0.5e-6 + np.spacing(t)


def test_the_limit_of_t_s_is_beyond_any_uptime_and_its_microsecond_kept_to_272_years():
    assert COLUMN_LIMITS["t_s"] >= MAX_EXACT_S > 272 * 365.25 * DAY_S


@pytest.mark.parametrize("uptime_s", [0.0, 30 * DAY_S, 365 * DAY_S, 100 * 365.25 * DAY_S])
def test_a_100_hz_grid_reads_back_as_written_whatever_the_uptime(tmp_path, uptime_s):
    """The daemon's grid: whole periods plus a 0.7 ms phase offset. 9 significant digits (the
    format before) kept 10 ms at 30 days and repeated times after 115 days."""
    t0 = uptime_s + 0.0007
    with TelemetryWriter(TelemetryConfig(), tmp_path / "t.csv") as w:
        for k in range(500):
            w.record(_row(t0 + k * 0.01, k))
    data = read_telemetry(tmp_path / "t.csv")
    assert np.max(np.abs(data["t_s"] - (t0 + np.arange(500) * 0.01))) < 1e-6
    assert np.allclose(np.diff(data["t_s"]), 0.01, rtol=0, atol=1e-6)


def test_a_repeated_time_is_named_to_the_microsecond_30_days_into_uptime(tmp_path):
    t = 30 * DAY_S + 0.0007
    with TelemetryWriter(TelemetryConfig(), tmp_path / "t.csv") as w:
        for k, dt in enumerate((0.0, 0.01, 0.01, 0.02)):  # a row repeats the one before
            w.record(_row(t + dt, k))
    with pytest.raises(TelemetryFileError) as err:
        read_telemetry(tmp_path / "t.csv")
    assert "line 4: t_s does not increase (2592000.010700 then 2592000.010700)" in str(err.value)
