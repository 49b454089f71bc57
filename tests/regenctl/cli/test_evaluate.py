"""`regenctl evaluate`: Tables 3 and 4, plots, bad arguments."""

from __future__ import annotations

import json

import pytest

from .conftest import SIM_YAML, run_main


def test_evaluate_prints_table3_and_table4_for_every_controller(capsys):
    code, out, _ = run_main(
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
    code, out, _ = run_main(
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


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--controllers", "hinf,pid"], "--controllers:"),
        (["evaluate", "--controllers", "hinf,fixed:70"], "--controllers:"),
        (["evaluate", "--dwells", "1,abc"], "--dwells:"),
        (["evaluate", "--dwells", "0,2"], "--dwells:"),
        (["evaluate", "--scenario", "quake"], "--scenario:"),
        (["evaluate", "--duration", "0.001"], "--duration: 0.001 s is shorter than one control"),
        (["analyze", "/nonexistent/telemetry.csv"], "no such file"),
    ],
)
def test_bad_evaluation_arguments_exit_2(argv, message, capsys):
    code, _, err = run_main(argv, capsys)
    assert code == 2
    assert message in err
