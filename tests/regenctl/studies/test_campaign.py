"""The fault campaign on the simulated seat: every kind is detected, fails safe where it threatens
control, recovers when the fault ends, and loses no telemetry row."""

from __future__ import annotations

import pytest

from regenctl.runtime.config import load_config
from regenctl.studies.campaign import KINDS, markdown_table, run_campaign


@pytest.fixture(scope="module")
def rows():
    return run_campaign(load_config("config/sim.yaml"), onset_s=2.0, duration_s=2.0, total_s=6.0)


def test_at_least_twelve_kinds_each_get_a_fault_code(rows):
    assert len(KINDS) >= 12 and len(rows) == len(KINDS)
    for r in rows:
        assert r.code != "none", r
        assert r.cycles_to_detect is not None, r


def test_a_fault_that_threatens_control_fails_safe_in_the_cycle_it_is_detected(rows):
    for r in rows:
        if r.fail_safe_expected:
            assert r.cycles_to_fail_safe is not None, r
            assert r.cycles_to_fail_safe <= r.cycles_to_detect + 1, r
        else:
            assert r.cycles_to_fail_safe is None, r  # reported, control goes on


def test_every_kind_recovers_and_loses_no_row(rows):
    for r in rows:
        assert r.recovered, r
        assert r.rows_lost == 0, r


def test_loop_detected_kinds_carry_their_own_codes(rows):
    by = {r.kind: r for r in rows}
    assert by["seat_acc_stuck_ok"].code == "6 frozen_sensor"
    assert by["rheostat_stuck"].code.startswith("4 rheostat_tracking")
    assert "5 overrun_storm" in by["overrun_storm"].code
    assert by["current_nan"].code == "7 aux_channel"
    assert by["controller_error"].code == "8 controller_error"
    assert markdown_table(rows).count("\n") == len(rows) + 1
