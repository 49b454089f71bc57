"""`regenctl export RUN --to mf4|mcap`: records analyze reads back with the same figures; bad
inputs are one error line and exit status 2."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np

from regenctl.runtime.telemetry.schema import COLUMNS

from .conftest import one_error_line, run_main


def _csv(path, seconds: float = 30.0):
    """A 100 Hz record: a seat and a floor sine, a NaN current stretch and a fault."""
    n = int(seconds * 100)
    t = np.arange(n) / 100.0
    cols = {c: np.zeros(n) for c in COLUMNS}
    cols["t_s"], cols["cycle"] = t, np.arange(n, dtype=float)
    cols["seat_acc_mps2"] = 0.8 * np.sin(2 * math.pi * 4 * t)
    cols["base_acc_mps2"] = 1.5 * np.sin(2 * math.pi * 2 * t)
    cols["current_a"] = np.where((t > 3) & (t < 4), np.nan, 0.5)
    cols["power_w"] = cols["current_a"] * 10.0
    cols["fault"][300:400] = 7
    cols["health"][300:400] = 8
    table = np.column_stack([cols[c] for c in COLUMNS])
    np.savetxt(path, table, delimiter=",", header=",".join(COLUMNS), comments="", fmt="%.9g")
    return path


def test_export_writes_records_that_analyze_reads_with_the_same_figures(tmp_path, capsys):
    csv = _csv(tmp_path / "run.csv")
    code, out, _ = run_main(["export", str(csv), "--to", "mf4", "--json"], capsys)
    assert code == 0 and json.loads(out)["out"] == str(tmp_path / "run.mf4")
    mcap = tmp_path / "sub" / "r.mcap"
    code, out, _ = run_main(["export", str(csv), "--to", "mcap", "--out", str(mcap)], capsys)
    assert code == 0 and str(mcap) in out
    reports = []
    for path in (csv, tmp_path / "run.mf4", mcap):
        code, out, _ = run_main(["analyze", str(path), "--json"], capsys)
        assert code == 0
        rep = json.loads(out)
        rep.pop("source")
        reports.append(rep)
    assert reports[0] == reports[1] == reports[2]


def test_bad_inputs_are_one_error_line_and_status_2(tmp_path, capsys):
    csv = _csv(tmp_path / "run.csv", seconds=2.0)
    mcap = tmp_path / "run.mcap"
    assert run_main(["export", str(csv), "--to", "mcap"], capsys)[0] == 0
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(mcap.read_bytes()[:-200])
    fake = shutil.copy(csv, tmp_path / "fake.mf4")
    cases = [
        (["analyze", str(cut)], "damaged MCAP file"),
        (["export", str(cut), "--to", "mf4"], "damaged MCAP file"),
        (["analyze", str(fake)], "not an ASAM MDF file (named .mf4"),
        (["export", str(fake), "--to", "mcap"], "not an ASAM MDF file"),
        (["export", str(tmp_path / "none.csv"), "--to", "mf4"], "no such file"),
        (["export", str(csv), "--to", "mf4", "--out", str(tmp_path / "x.csv")], "ends in .mf4"),
        (["export", str(csv), "--to", "mcap", "--can-trace", str(csv)], "not a CAN trace"),
        (["export", str(csv), "--to", "parquet"], "--to: invalid choice"),
    ]
    for argv, what in cases:
        code, _, err = run_main(argv, capsys)
        assert code == 2, (argv, err)
        assert what in one_error_line(err), (argv, err)
