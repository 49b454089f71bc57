"""`regenctl tune`: a search on a Dask scheduler writes its best law; bad values are one line."""

from __future__ import annotations

import os
import shutil

import pytest

from regenctl.cli import main
from regenctl.runtime.config import load_config

from .conftest import ROOT, run_main


def test_cli_tunes_on_a_dask_scheduler_and_writes_the_best(tmp_path, capsys) -> None:
    from distributed import LocalCluster

    path = tmp_path / "sim.yaml"
    shutil.copy(os.path.join(ROOT, "config", "sim.yaml"), path)
    args = ["tune", "--config", str(path), "--law", "fixed", "--scenario", "sine:freq_hz=1.5"]
    args += ["--plant", "simplified", "--duration", "1", "--settle", "0.2", "--initial", "2"]
    args += ["--rounds", "0", "--max-deflection", "1", "--max-hits", "1000"]
    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster:
        assert main([*args, "--scheduler", cluster.scheduler_address, "--write", str(path)]) == 0
    out = capsys.readouterr()
    assert "best: fixed:" in out.out and "simulations" in out.err  # progress on stderr
    best = float(out.out.split("best: fixed:")[1].split(":")[0])
    cfg = load_config(path)
    assert cfg.control.law == "fixed" and cfg.control.fixed_ohm == best
    assert main([*args, "--param", "nope=1:2"]) == 2


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--duration", "0"], "error: --duration: expected seconds (a number > 0)"),
        (["--duration", "0.001"], "error: --duration: 0.001 s is shorter than one control period"),
        (["--workers", "0"], "error: --workers: expected a whole number >= 1"),
        (["--initial", "x"], "error: --initial: expected a whole number >= 1"),
        (["--max-deflection", "nan"], "error: --max-deflection: expected a number > 0"),
        (["--plot", "x.png"], "error: --plot draws the trade-off: give --tradeoff with it"),
    ],
)
def test_bad_tune_values_are_one_line_before_any_simulation(capsys, argv, line) -> None:
    code, _, err = run_main(["tune", *argv], capsys)
    assert code == 2 and err.startswith(line) and err.count("\n") == 1, err
