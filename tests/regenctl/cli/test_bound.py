"""`regenctl bound`: the figures of the bound on the built-in seat, and bad values in one line."""

from __future__ import annotations

import json

import pytest

from regenctl.studies.evaluation.compare import STANDARD_RANDOM_SCENARIO

from .conftest import run_main


def test_bound_command_prints_the_figures(capsys, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)  # no config/sim.yaml here: the built-in defaults
    argv = ["bound", "--scenario", STANDARD_RANDOM_SCENARIO, "--plant", "simplified"]
    argv += ["--duration", "1", "--no-friction", "--rate-limit", "1000", "--maxiter", "5"]
    code, text, err = run_main(argv, capsys)
    assert code == 0, err
    assert "using the built-in defaults" in err
    assert "best fixed:" in text and "bound:" in text and "start mid-range" in text
    code, out, _ = run_main([*argv, "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    assert d["plant"] == "simplified" and d["friction_n"] == 0.0
    assert d["rate_limit_ohm_s"] == pytest.approx(500.0)
    assert d["bound_aw"] <= d["best_fixed_aw"]
    assert {s["name"] for s in d["starts"]} == {"best-fixed", "mid-range"}


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--duration", "0"], "error: --duration: expected seconds (a number > 0)"),
        (["--duration", "0.001"], "error: --duration: 0.001 s is shorter than one control period"),
        (["--duration", "1e6"], "error: --duration: 1e+06 s is above the maximum 100000 s"),
        (["--rate-limit", "0.5"], "error: --rate-limit: expected a number >= 1"),
        (["--maxiter", "1.5"], "error: --maxiter: expected a whole number >= 1"),
        (["--scenario", "quake"], "error: --scenario: "),
    ],
)
def test_bad_bound_values_are_one_line(capsys, argv, line) -> None:
    code, _, err = run_main(["bound", *argv], capsys)
    assert code == 2 and err.startswith(line) and err.count("\n") == 1, err
