"""`regenctl design`: output, exit status, errors."""

from __future__ import annotations

import dataclasses
import json
import re
import shutil

import pytest

from regenctl.runtime.config import load_config
from regenctl.studies.design import hinf

from .conftest import SIM_YAML, run_main


def test_design_on_the_default_config_is_stabilising_and_confirmed(capsys) -> None:
    code, out, err = run_main(["design", "--config", SIM_YAML], capsys)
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
    code, out, _ = run_main(["design", "--config", SIM_YAML, "--alpha", "10", "--json"], capsys)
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
    code, out, err = run_main(["design", "--config", SIM_YAML, "--gains", "4600,-600"], capsys)
    assert code == 0
    assert "given, not designed" in out
    assert "0.1339" in out
    assert "passive seat with variable damping" in err


def test_a_gain_the_config_cannot_hold_is_not_written(tmp_path, capsys) -> None:
    # pure gamma minimisation gives K ~ 1e9, beyond control.gains' bounds (1e6)
    path = tmp_path / "seat.yaml"
    shutil.copy(SIM_YAML, path)
    before = path.read_text()
    code, _, err = run_main(
        ["design", "--config", str(path), "--max-gain", "inf", "--write", str(path)], capsys
    )
    assert code == 2
    assert "would not load after the edit: control.gains" in err
    assert path.read_text() == before


def test_design_write_puts_the_gains_into_the_file(tmp_path, capsys) -> None:
    path = tmp_path / "seat.yaml"
    shutil.copy(SIM_YAML, path)
    code, out, err = run_main(
        ["design", "--config", str(path), "--write", str(path), "--json"], capsys
    )
    assert code == 0, err
    data = json.loads(out)
    written = tuple(float(f"{k:.6g}") for k in data["design"]["gains"])
    assert load_config(path).control.gains == written
    assert "# K of u = K X (Eq. 18)" in path.read_text()
    code, _, err = run_main(["check-config", str(path)], capsys)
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
    code, out, err = run_main(["design", "--config", str(path), "--write", str(path)], capsys)
    assert code == 1
    assert "DISAGREE" in out
    assert "exceeds the solver's gamma" in err
    assert path.read_text() == before


def test_unreachable_gamma_exits_1_with_the_floor(capsys) -> None:
    code, _, err = run_main(["design", "--config", SIM_YAML, "--gamma", "1.5"], capsys)
    assert code == 1
    assert err.startswith("error: design: gamma 1.5 is not reachable")
    assert "1.7020" in err


def test_pure_gamma_minimisation_warns_of_a_huge_gain(capsys) -> None:
    code, _, err = run_main(["design", "--config", SIM_YAML, "--max-gain", "inf"], capsys)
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
    ],
)
def test_bad_design_arguments_exit_2(argv, capsys) -> None:
    code, _, err = run_main(argv, capsys)
    assert code == 2
    assert "Traceback" not in err


def test_a_missing_config_file_exits_78(capsys) -> None:
    code, _, err = run_main(["design", "--config", "/no/such/file.yaml"], capsys)
    assert code == 78 and err == "error: /no/such/file.yaml: no such file\n"
