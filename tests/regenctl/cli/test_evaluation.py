"""`regenctl evaluate`, `regenctl analyze` and the ISO figures of `simulate --json`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from regenctl.cli import main

ROOT = Path(__file__).resolve().parents[3]
SIM_YAML = str(ROOT / "config" / "sim.yaml")


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_evaluate_prints_table3_and_table4_for_every_controller(capsys):
    code, out, _ = _run(
        [
            "evaluate",
            "--config",
            SIM_YAML,
            "--scenario",
            "sine",
            "--controllers",
            "hinf,fixed:0,fixed:50",
            "--duration",
            "8",
            "--plant",
            "simplified",
            "--json",
        ],
        capsys,
    )
    assert code == 0
    d = json.loads(out)
    assert d["controllers"] == ["hinf", "fixed:0", "fixed:50"]
    for row in ("rms", "fw_rms", "vdv", "seat", "vdv_ratio"):
        assert set(d["table3"][row]) == {"hinf", "fixed:0", "fixed:50"}
        assert set(d["table4"][row]) == {"fixed:0", "fixed:50"}
    fw = d["table3"]["fw_rms"]
    assert d["table4"]["fw_rms"]["fixed:0"] == pytest.approx(
        100 * (fw["hinf"] - fw["fixed:0"]) / fw["fixed:0"], rel=1e-3
    )


def test_evaluate_text_and_plots(tmp_path, capsys):
    code, out, _ = _run(
        [
            "evaluate",
            "--config",
            SIM_YAML,
            "--scenario",
            "bump",
            "--controllers",
            "hinf,fixed:50",
            "--plant",
            "simplified",
            "--plots",
            str(tmp_path),
        ],
        capsys,
    )
    assert code == 0
    assert "Table 3" in out and "Table 4" in out
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) >= 4
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_analyze_reads_back_a_recorded_run(tmp_path, capsys):
    tele = tmp_path / "run.csv"
    code, out, _ = _run(
        ["simulate", "--config", SIM_YAML, "--duration", "20", "--json", "--telemetry", str(tele)],
        capsys,
    )
    assert code == 0
    sim = json.loads(out)
    code, out, _ = _run(["analyze", str(tele), "--json"], capsys)
    assert code == 0
    rep = json.loads(out)
    assert rep["rows"] == sim["cycles"] == 2000
    assert rep["fs_hz"] == pytest.approx(100.0)
    # 100 Hz measured signals against the 1 kHz truth: same seat comfort figure within 10 %
    assert rep["ride"]["fw_rms"] == pytest.approx(sim["fw_rms_seat_acc"], rel=0.10)


def test_simulate_json_carries_the_iso_figures(capsys):
    code, out, _ = _run(["simulate", "--config", SIM_YAML, "--duration", "10", "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    for key in ("fw_rms_seat_acc", "vdv_seat", "seat_ratio", "vdv_ratio", "fw_rms_floor_acc"):
        assert d[key] > 0
    assert d["fw_rms_seat_acc"] < d["rms_seat_acc"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--controllers", "hinf,pid"], "--controllers:"),
        (["evaluate", "--controllers", "hinf,fixed:70"], "--controllers:"),
        (["evaluate", "--dwells", "1,abc"], "--dwells:"),
        (["evaluate", "--dwells", "0,2"], "--dwells:"),
        (["evaluate", "--scenario", "quake"], "--scenario:"),
        (["analyze", "/nonexistent/telemetry.csv"], "no such file"),
    ],
)
def test_bad_evaluation_arguments_exit_2(argv, message, capsys):
    code, _, err = _run(argv, capsys)
    assert code == 2
    assert message in err


def test_analyze_rejects_a_file_that_is_not_telemetry(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("a,b\n1,2\n")
    code, _, err = _run(["analyze", str(bad)], capsys)
    assert code == 2
    assert "error:" in err
