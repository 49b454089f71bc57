"""`regenctl analyze`: the figures of a recorded run, and files that are not telemetry."""

from __future__ import annotations

import json

import pytest

from .conftest import SIM_YAML, run_main


def test_analyze_reads_back_a_recorded_run(tmp_path, capsys):
    tele = tmp_path / "run.csv"
    code, out, _ = run_main(
        ["simulate", "--config", SIM_YAML, "--duration", "20", "--json", "--telemetry", str(tele)],
        capsys,
    )
    assert code == 0
    sim = json.loads(out)
    code, out, _ = run_main(["analyze", str(tele), "--json"], capsys)
    assert code == 0
    rep = json.loads(out)
    assert rep["rows"] == sim["cycles"] == 2000
    assert rep["fs_hz"] == pytest.approx(100.0)
    # 100 Hz measured signals against the 1 kHz truth: same seat comfort figure within 10 %
    assert rep["ride"]["fw_rms"] == pytest.approx(sim["fw_rms_seat_acc"], rel=0.10)


def test_analyze_rejects_a_file_that_is_not_telemetry(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    code, _, err = run_main(["analyze", str(bad)], capsys)
    assert code == 2
    assert "error:" in err
