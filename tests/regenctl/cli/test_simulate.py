"""`regenctl simulate`: the ISO figures of the summary, hostile replay files."""

from __future__ import annotations

import json

import pytest

from regenctl.cli import main

from .conftest import SIM_YAML, one_error_line, run_main


def test_simulate_json_carries_the_iso_figures(capsys):
    code, out, _ = run_main(
        ["simulate", "--config", SIM_YAML, "--duration", "10", "--json"], capsys
    )
    assert code == 0
    d = json.loads(out)
    for key in ("fw_rms_seat_acc", "vdv_seat", "seat_ratio", "vdv_ratio", "fw_rms_floor_acc"):
        assert d[key] > 0
    assert d["fw_rms_seat_acc"] < d["rms_seat_acc"]


@pytest.mark.parametrize(
    ("body", "what"),
    [
        ("t,zv\n0,0\n5000,0\n", "spans"),
        ("t,zv\n0,0\n1e12,0\n", "out of range"),
        ("t,zv\n0,0\n0.001,0\n0.002,1e9\n", "out of range"),
        ("t,zv\n0,0\n0.001,0\nt,zv\n0.002,0\n", "repeated header"),
        ("t,zv\n0,0\n0.002,0\n0.001,0\n", "not strictly increasing"),
        ("t,zv\n0,0\n0.001,x\n", "not a finite number"),
        ("t,zv\n0,0\n0.001,0\n0.002,0\n5,0\n", "gap"),
        ("t,zv\n0," + "1" * 200_000 + "\n", "not a CSV file"),
        ("t,zv\n0,0\x00\n0.001,0\n", "not a finite number"),
    ],
)
def test_hostile_replay_files_give_one_clean_line(tmp_path, capsys, body, what):
    path = tmp_path / "floor.csv"
    path.write_text(body)
    code, _, err = run_main(
        ["simulate", "--scenario", f"replay:{path}", "--duration", "0.05"], capsys
    )
    assert code == 2
    line = one_error_line(err)
    assert line.startswith(f"error: replay: {path}: ") and what in line, line


def test_a_device_or_directory_as_replay_file_is_refused(tmp_path, capsys):
    for target in ("/dev/zero", str(tmp_path)):
        code, _, err = run_main(["simulate", "--scenario", f"replay:{target}"], capsys)
        assert code == 2
        assert "not a regular file" in one_error_line(err)


def test_an_undefined_figure_is_null_with_a_warning_never_a_bare_nan(capsys):
    import json

    code = main(["simulate", "--scenario", "sine:amplitude_m=0", "--duration", "1", "--json"])
    out = capsys.readouterr().out
    assert code == 0

    def no_nan(name):
        raise AssertionError(f"{name} printed as a result")

    summary = json.loads(out, parse_constant=no_nan)
    assert summary["seat_ratio"] is None
    assert any(w.startswith("seat_ratio is undefined") for w in summary["warnings"])
