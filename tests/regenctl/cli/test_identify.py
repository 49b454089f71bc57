"""`regenctl identify`: generated records round-trip, malformed records are one-line errors."""

from __future__ import annotations

import json
import math

import pytest

from regenctl.cli import main
from regenctl.runtime.config import load_config

from .conftest import SIM_YAML, run_main


@pytest.fixture(scope="module")
def record_dir(tmp_path_factory):
    directory = tmp_path_factory.mktemp("cli_records")
    assert main(["identify", "--config", SIM_YAML, "--generate", str(directory)]) == 0
    return directory


def test_identify_generated_records_round_trip(record_dir, capsys, tmp_path) -> None:
    plots = tmp_path / "plots"
    code, out, err = run_main(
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
        "friction_loops.png",
        "friction_small_strokes.png",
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
    code, _, err = run_main(["identify", str(path)], capsys)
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
        code, _, err = run_main(["identify", str(target)], capsys)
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
    code, _, err = run_main(["identify", str(path)], capsys)
    assert code == 2
    assert "whole cycles" in err and err.count("\n") == 1


def test_identify_needs_records_or_generate(capsys) -> None:
    code, _, err = run_main(["identify"], capsys)
    assert code == 2
    assert "--generate" in err
