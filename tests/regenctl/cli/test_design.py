"""`regenctl design` and `regenctl identify` on the command line: output, exit status, errors."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from regenctl.cli import main
from regenctl.runtime.config import load_config
from regenctl.studies.design import hinf

ROOT = Path(__file__).resolve().parents[3]
SIM_YAML = str(ROOT / "config" / "sim.yaml")


def _run(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


# --- design -----------------------------------------------------------------------------------
def test_design_on_the_default_config_is_stabilising_and_confirmed(capsys) -> None:
    code, out, err = _run(["design", "--config", SIM_YAML], capsys)
    assert code == 0, err
    m = re.search(r"K = \[([-\d.e+]+), ([-\d.e+]+)\]", out)
    assert m
    assert ": stable" in out.split("the config's control.gains")[0]
    assert "independent check        consistent" in out
    # the config's own gains are the paper's, reported linearly unstable with the reason
    assert "K = [4600, -600]" in out
    assert "UNSTABLE" in out
    assert (
        "warning: the linear closed loop with K = [4600, -600] is unstable: pole(s) +0.1339" in err
    )
    assert "only dissipates" in err


def test_design_json_carries_the_design_and_the_independent_norm(capsys) -> None:
    code, out, _ = _run(["design", "--config", SIM_YAML, "--alpha", "10", "--json"], capsys)
    assert code == 0
    data = json.loads(out)
    d = data["design"]
    assert d["stable"] and d["agrees"]
    assert d["hinf_norm"] <= d["gamma"] * (1 + hinf.GAMMA_RTOL)
    assert d["gain_norm"] <= 5000.0 * (1 + 1e-6)
    assert data["config_gains"]["stable"] is False
    assert data["config_gains"]["hinf_norm"] is None


def test_given_gains_are_analysed_without_solving(capsys, monkeypatch) -> None:
    def no_solver(*_a, **_k):
        raise AssertionError("no LMI should be solved for --gains")

    monkeypatch.setattr(hinf, "synthesize", no_solver)
    code, out, err = _run(["design", "--config", SIM_YAML, "--gains", "4600,-600"], capsys)
    assert code == 0
    assert "given, not designed" in out
    assert "0.1339" in out
    assert "passive seat with variable damping" in err


def test_a_gain_the_config_cannot_hold_is_not_written(tmp_path, capsys) -> None:
    # pure gamma minimisation gives K ~ 1e9, beyond control.gains' bounds (1e6)
    path = tmp_path / "seat.yaml"
    shutil.copy(SIM_YAML, path)
    before = path.read_text()
    code, _, err = _run(
        ["design", "--config", str(path), "--max-gain", "inf", "--write", str(path)], capsys
    )
    assert code == 2
    assert "would not load after the edit: control.gains" in err
    assert path.read_text() == before


def test_design_write_puts_the_gains_into_the_file(tmp_path, capsys) -> None:
    path = tmp_path / "seat.yaml"
    shutil.copy(SIM_YAML, path)
    code, out, err = _run(["design", "--config", str(path), "--write", str(path), "--json"], capsys)
    assert code == 0, err
    data = json.loads(out)
    written = tuple(float(f"{k:.6g}") for k in data["design"]["gains"])
    assert load_config(path).control.gains == written
    assert "# K of u = K X (Eq. 18)" in path.read_text()
    code, _, err = _run(["check-config", str(path)], capsys)
    assert code == 0, err


def test_a_design_that_fails_the_independent_check_exits_1_and_writes_nothing(
    tmp_path, capsys, monkeypatch
) -> None:
    real = hinf.synthesize

    def tampered(*a, **k):
        d = real(*a, **k)
        return dataclasses.replace(d, gamma=0.5 * d.check.hinf_norm)

    monkeypatch.setattr(hinf, "synthesize", tampered)
    path = tmp_path / "seat.yaml"
    shutil.copy(SIM_YAML, path)
    before = path.read_text()
    code, out, err = _run(["design", "--config", str(path), "--write", str(path)], capsys)
    assert code == 1
    assert "DISAGREE" in out
    assert "exceeds the solver's gamma" in err
    assert path.read_text() == before


def test_unreachable_gamma_exits_1_with_the_floor(capsys) -> None:
    code, _, err = _run(["design", "--config", SIM_YAML, "--gamma", "1.5"], capsys)
    assert code == 1
    assert err.startswith("error: design: gamma 1.5 is not reachable")
    assert "1.7020" in err


def test_pure_gamma_minimisation_warns_of_a_huge_gain(capsys) -> None:
    code, _, err = _run(["design", "--config", SIM_YAML, "--max-gain", "inf"], capsys)
    assert code == 0
    assert "is huge" in err


@pytest.mark.parametrize(
    "argv",
    [
        ["design", "--alpha", "-1"],
        ["design", "--alpha", "x"],
        ["design", "--gains", "1,2,3"],
        ["design", "--max-gain", "0"],
        ["design", "--gains", "1,2", "--write", "x.yaml"],
        ["design", "--config", "/no/such/file.yaml"],
    ],
)
def test_bad_design_arguments_exit_2(argv, capsys) -> None:
    code, _, err = _run(argv, capsys)
    assert code == 2
    assert "Traceback" not in err


def test_the_daemon_does_not_import_the_design_tools() -> None:
    # `regenctl run`'s import path: the CLI (with the design parsers) and the daemon modules
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "regenctl.cli", "run", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    imported = {line.split("|")[-1].strip() for line in proc.stderr.splitlines() if "|" in line}
    for banned in ("cvxpy", "clarabel", "ruamel.yaml", "matplotlib"):
        assert not any(m == banned or m.startswith(banned + ".") for m in imported), banned
    code = (
        "import sys, regenctl.cli, regenctl.runtime.app, regenctl.runtime.loop; "
        "regenctl.cli._parser(); "
        "print(','.join(m for m in ('cvxpy', 'clarabel', 'ruamel.yaml') if m in sys.modules))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert proc.stdout.strip() == ""


# --- identify ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def record_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("cli_records")
    assert main(["identify", "--config", SIM_YAML, "--generate", str(directory)]) == 0
    return directory


def test_identify_generated_records_round_trip(record_dir, capsys, tmp_path) -> None:
    plots = tmp_path / "plots"
    code, out, err = _run(
        ["identify", "--config", SIM_YAML, str(record_dir), "--json", "--plots", str(plots)],
        capsys,
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["integrated"]["converged"]
    assert data["integrated"]["ke_vspr"] == pytest.approx(0.45, rel=0.02)
    assert data["table2"]["bc"] == pytest.approx(5.0, rel=0.05)
    true_rate = load_config(SIM_YAML).hal.sim.rheostat.rate_limit_deg_s
    assert data["rheostat"][0]["rate_limit_deg_s"] == pytest.approx(true_rate, rel=0.1)
    names = sorted(p.name for p in plots.iterdir())
    assert names == [
        "fig07_resistance.png",
        "fig08_frequency.png",
        "fig09_amplitude.png",
        "fig12_stiffness.png",
        "fig13_damping.png",
        "rheostat_step.png",
    ]


def _force_csv(rows: list[str]) -> str:
    return "time_s,deflection_m,force_n,resistance_ohm\n" + "\n".join(rows) + "\n"


def _good_rows(n: int = 200) -> list[str]:
    return [f"{k * 0.001:.3f},{0.02 * (k % 50) / 50:.5f},{-950 + k % 7:.1f},5" for k in range(n)]


BAD_FILES = {
    "text_in_a_cell": (_force_csv([*_good_rows(150), "0.150,0.01,abc,5"]), "'abc' is not a number"),
    "too_few_rows": (_force_csv(_good_rows(12)), "12 data rows"),
    "nan": (_force_csv([*_good_rows(150), "0.150,nan,-950,5"]), "is not finite"),
    "empty": ("", "empty"),
    "header_only": ("time_s,deflection_m,force_n,resistance_ohm\n", "0 data rows"),
    "wrong_header": ("a,b,c\n1,2,3\n", "is neither a force test"),
    "short_row": (_force_csv([*_good_rows(150), "0.150,0.01"]), "2 cells, expected 4"),
    "time_back": (_force_csv([*_good_rows(150), "0.100,0.01,-950,5"]), "does not increase"),
    "re_changes": (
        _force_csv([*_good_rows(150), *[f"{0.15 + k * 0.001:.3f},0.01,-950,9" for k in range(60)]]),
        "changes within the test",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_malformed_records_give_one_line_errors(case: str, tmp_path, capsys) -> None:
    text, message = BAD_FILES[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text)
    code, _, err = _run(["identify", str(path)], capsys)
    assert code == 2
    assert err.count("\n") == 1, err
    assert err.startswith(f"error: {path}")
    assert message in err


def test_binary_file_and_directories_give_one_line_errors(tmp_path, capsys) -> None:
    binary = tmp_path / "binary.csv"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    nested = tmp_path / "nested"
    (nested / "inner.csv").mkdir(parents=True)
    for target, message in (
        (binary, "not UTF-8"),
        (empty_dir, "a directory without *.csv files"),
        (nested, "a directory without *.csv files"),
        (tmp_path / "missing.csv", "no such file"),
    ):
        code, _, err = _run(["identify", str(target)], capsys)
        assert code == 2, target
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert message in err


def test_a_record_too_short_for_two_cycles_is_a_one_line_error(tmp_path, capsys) -> None:
    # 0.3 s of a 0.5 Hz sine: not even one cycle
    path = tmp_path / "slow.csv"
    rows = [
        f"{k * 0.001:.3f},{0.02 * math.sin(math.pi * k * 0.001):.6f},-950,5" for k in range(300)
    ]
    path.write_text(_force_csv(rows))
    code, _, err = _run(["identify", str(path)], capsys)
    assert code == 2
    assert "whole cycles" in err and err.count("\n") == 1


def test_identify_needs_records_or_generate(capsys) -> None:
    code, _, err = _run(["identify"], capsys)
    assert code == 2
    assert "--generate" in err
