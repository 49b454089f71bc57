"""Writing designed gains into a config file keeps its comments, layout and other keys."""

from __future__ import annotations

import difflib
import os
import shutil
from pathlib import Path

import pytest

from regenctl.runtime.config import load_config, to_plain
from regenctl.studies.design.configfile import ConfigWriteError, write_gains

ROOT = Path(__file__).resolve().parents[4]
SIM_YAML = ROOT / "config" / "sim.yaml"


def _changed_lines(before: str, after: str) -> list[str]:
    return [
        line
        for line in difflib.ndiff(before.splitlines(), after.splitlines())
        if line.startswith(("+ ", "- "))
    ]


def test_sim_yaml_round_trip_changes_only_the_gains_line(tmp_path) -> None:
    path = tmp_path / "sim.yaml"
    shutil.copy(SIM_YAML, path)
    os.chmod(path, 0o640)
    before = path.read_text()
    write_gains(path, (2852.846172, -198.0852296))
    after = path.read_text()
    changed = _changed_lines(before, after)
    assert len(changed) == 2, changed
    old = next(line for line in before.splitlines() if line.lstrip().startswith("gains:"))
    new = next(line for line in after.splitlines() if line.lstrip().startswith("gains:"))
    assert new.startswith("  gains: [2852.85, -198.085]")
    # the trailing comment stays (in its column, or one space after a longer value)
    assert new.index("#") == max(old.index("#"), len("  gains: [2852.85, -198.085] "))
    assert new[new.index("#") :] == old[old.index("#") :]
    cfg_before, cfg_after = load_config(SIM_YAML), load_config(path)
    assert cfg_after.control.gains == (2852.85, -198.085)
    plain_before, plain_after = to_plain(cfg_before), to_plain(cfg_after)
    plain_before["control"].pop("gains")
    plain_after["control"].pop("gains")
    assert plain_after == plain_before
    assert os.stat(path).st_mode & 0o777 == 0o640


def test_a_file_without_a_control_section_gets_one(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("# my seat\nloop:\n  rate_hz: 100   # Hz\n")
    write_gains(path, (1000.0, -300.0))
    text = path.read_text()
    assert text.startswith("# my seat\nloop:\n  rate_hz: 100   # Hz\n")
    assert load_config(path).control.gains == (1000.0, -300.0)
    assert load_config(path).loop.rate_hz == 100.0


def test_a_control_section_without_gains_gets_them_after_the_law(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("control:\n  law: hinf   # the law\n  fail_safe_ohm: 4.0\n")
    write_gains(path, (1000.0, -300.0))
    lines = path.read_text().splitlines()
    assert lines[1] == "  law: hinf   # the law"
    assert lines[2].strip() == "gains: [1000.0, -300.0]"
    cfg = load_config(path)
    assert cfg.control.gains == (1000.0, -300.0)
    assert cfg.control.fail_safe_ohm == 4.0


def test_block_style_gains_are_replaced_in_place_with_their_comments(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("control:\n  gains:\n    - 4600.0   # N/m\n    - -600.0   # N s/m\n")
    write_gains(path, (1234.5, -321.0))
    text = path.read_text()
    assert "    - 1234.5   # N/m\n" in text
    assert "    - -321.0   # N s/m\n" in text
    assert load_config(path).control.gains == (1234.5, -321.0)


def test_an_empty_file_gets_a_control_section(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text("# nothing set yet\n")
    write_gains(path, (10.0, -20.0))
    assert load_config(path).control.gains == (10.0, -20.0)


def test_a_file_that_would_not_load_is_left_alone(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    original = "control:\n  gains: [1.0, 2.0]\n  no_such_key: 3\n"
    path.write_text(original)
    with pytest.raises(ConfigWriteError, match="no_such_key"):
        write_gains(path, (10.0, -20.0))
    assert path.read_text() == original
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]  # no temporary file left


@pytest.mark.parametrize(
    ("text", "match"),
    [("- 1\n- 2\n", "not a mapping"), ("control: 3\n", "control is not a mapping")],
)
def test_a_file_of_the_wrong_shape_is_refused(tmp_path, text: str, match: str) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigWriteError, match=match):
        write_gains(path, (10.0, -20.0))


def test_a_directory_or_a_missing_file_is_refused(tmp_path) -> None:
    with pytest.raises(ConfigWriteError, match="is a directory"):
        write_gains(tmp_path, (10.0, -20.0))
    with pytest.raises(ConfigWriteError, match="no such file"):
        write_gains(tmp_path / "missing.yaml", (10.0, -20.0))
