"""Tables of a comparison: Table 4 arithmetic, controller lists, text layout."""

from __future__ import annotations

import math

import pytest

from regenctl.studies.evaluation import report


# --- arithmetic -----------------------------------------------------------------------------
def test_table4_reproduces_the_papers_reductions_from_its_table3() -> None:
    t3 = report.transpose(report.PAPER_TABLE3)
    t4 = report.table4(t3, "semi-active")
    expected = {
        "rms": {"0 Ohm": -22.16, "50 Ohm": -9.44, "passive": -18.78},
        "fw_rms": {"0 Ohm": -27.55, "50 Ohm": -11.81, "passive": -22.84},
        "vdv": {"0 Ohm": -29.97, "50 Ohm": -40.29, "passive": -26.04},
        "seat": {"0 Ohm": -27.55, "50 Ohm": -11.81, "passive": -22.84},
        "vdv_ratio": {"0 Ohm": -29.97, "50 Ohm": -40.29, "passive": -26.04},
    }
    for row, cols in expected.items():
        assert set(t4[row]) == set(cols)
        # SEAT and VDV ratio are printed to 4 digits in Table 3 (e.g. the VDV ratio vs 50 Ohm
        # gives -40.296%); the paper's Table 4 repeats the FW-RMS and VDV rows for them
        tol = 0.006 if row in ("rms", "fw_rms", "vdv") else 0.02
        for col, pct in cols.items():
            assert t4[row][col] == pytest.approx(pct, abs=tol), (row, col)


def test_percent_change_is_against_the_other_and_nan_when_the_other_is_zero() -> None:
    assert report.percent_change(0.75, 1.0) == pytest.approx(-25.0)
    assert report.percent_change(1.0, 0.75) == pytest.approx(100.0 / 3.0)
    assert math.isnan(report.percent_change(1.0, 0.0))


def test_controller_list_keeps_gain_pairs_together() -> None:
    assert report.parse_controllers("hinf:4600,-600,fixed:0,best-fixed") == [
        "hinf:4600,-600",
        "fixed:0",
        "best-fixed",
    ]
    assert report.parse_controllers("lq:q=300,rho=0.1,plan,hinf:1,2,best-fixed") == [
        "lq:q=300,rho=0.1",
        "plan",
        "hinf:1,2",
        "best-fixed",
    ]
    assert report.parse_controllers(None) == list(report.DEFAULT_CONTROLLERS)


def test_text_table_columns_are_aligned() -> None:
    lines = report.format_table(
        {"RMS": {"a": 1.0, "bbbbbb": 22.5}, "FW-RMS long": {"a": 0.5, "bbbbbb": 3.0}},
        ["a", "bbbbbb"],
        report.fmt_value,
    )
    assert len({len(line) for line in lines}) == 1
    assert lines[1].startswith("RMS ")
