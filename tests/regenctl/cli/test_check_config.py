"""`regenctl check-config`: each class of hostile config file is one clean line
``error: <file>: <key>: ...`` (numbers too large for a float, deep nesting, non-scalar keys,
infinities, a FIFO or device as the file, YAML 1.1 numbers in a surprising base, paths
check-config would pass but start-up could not use), the same line ``run`` gives, and exit
status 78 (EX_CONFIG: the service unit does not restart on it)."""

from __future__ import annotations

import os

import pytest

from hal.params import ConfigError, load_yaml
from regenctl.runtime.config import check_paths, load_config

from .conftest import one_error_line, run_main


@pytest.mark.parametrize(
    ("text", "key", "what"),
    [
        ("loop:\n  rate_hz: 0100\n", "loop.rate_hz", "leading zero as octal"),
        ("loop:\n  rate_hz: 1:40\n", "loop.rate_hz", "base-60"),
        ("loop:\n  rate_hz: 0x1F\n", "loop.rate_hz", "not a decimal number"),
        ("loop:\n  rate_hz: 0b11\n", "loop.rate_hz", "not a decimal number"),
        ("telemetry:\n  keep: 1_000\n", "telemetry.keep", "drops the underscores"),
        ("control:\n  gains: [1e400, 0]\n", "control.gains[0]", "finite number"),
        ("control:\n  gains: [4600, -1e400]\n", "control.gains[1]", "finite number"),
        ("telemetry:\n  rotate_mb: .inf\n", "telemetry.rotate_mb", "finite number"),
        ("telemetry:\n  keep: " + "9" * 30 + "\n", "telemetry.keep", "too large"),
        ("loop:\n  spin_s: .nan\n", "loop.spin_s", "NaN"),
    ],
)
def test_numbers_a_person_would_not_mean_are_refused_naming_the_key(
    tmp_path, capsys, text, key, what
):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    code, _, err = run_main(["check-config", str(path)], capsys)
    assert code == 78
    line = one_error_line(err)
    assert line.startswith(f"error: {path}: {key}: "), line
    assert what in line


def test_an_infinite_value_is_accepted_only_where_the_default_is_infinite(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("hal:\n  sim:\n    faults:\n      current:\n        duration_s: .inf\n")
    assert load_config(path).hal.sim.faults.current.duration_s == float("inf")


@pytest.mark.parametrize(
    ("content", "what"),
    [
        ("a: " + "[" * 5000 + "]" * 5000 + "\n", "nesting deeper"),
        ("? [a, b]\n: 1\n", "mapping key must be plain text"),
        ("? {a: 1}\n: 1\n", "mapping key must be plain text"),
        ("on: 1\n", "mapping key must be text"),
        ("1: 1\n", "mapping key must be text"),
        ("loop:\n  rate_hz: 100\n  rate_hz: 50\n", "appears twice"),
    ],
)
def test_structural_hostility_is_one_clean_line(tmp_path, capsys, content, what):
    path = tmp_path / "c.yaml"
    path.write_text(content)
    code, _, err = run_main(["check-config", str(path)], capsys)
    assert code == 78
    line = one_error_line(err)
    assert line.startswith(f"error: {path}: ") and what in line


def test_deep_block_nesting_does_not_exhaust_the_recursion(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text("".join(f"{'  ' * i}k{i}:\n" for i in range(400)))
    code, _, err = run_main(["check-config", str(path)], capsys)
    assert code == 78 and "nesting deeper" in one_error_line(err)


@pytest.mark.parametrize("target", ["/dev/zero", "/dev/null", "dir", "fifo"])
def test_a_device_directory_or_fifo_as_config_file_is_refused(tmp_path, capsys, target):
    if target == "dir":
        target = str(tmp_path)
    elif target == "fifo":
        target = str(tmp_path / "f.yaml")
        os.mkfifo(target)
    with pytest.raises(ConfigError, match=r"not a regular file|is a directory"):
        load_yaml(target)
    code, _, err = run_main(["check-config", target], capsys)
    assert code == 78 and one_error_line(err).startswith(f"error: {target}: ")


@pytest.mark.parametrize(
    ("section", "make"),
    [
        ("telemetry", lambda d: f"telemetry:\n  path: {d}\n"),  # a directory
        ("telemetry", lambda d: "telemetry:\n  path: /etc/passwd/t.csv\n"),  # parent is a file
        ("logging", lambda d: f"logging:\n  path: {d}\n"),
        ("logging", lambda d: "logging:\n  path: /dev/zero\n"),
        ("telemetry", lambda d: "telemetry:\n  path: /dev/ttyS0\n"),
    ],
)
def test_paths_start_up_cannot_use_fail_check_config_as_they_would_fail_run(
    tmp_path, capsys, section, make
):
    path = tmp_path / "c.yaml"
    path.write_text(make(tmp_path))
    code, _, err = run_main(["check-config", str(path)], capsys)
    assert code == 78
    assert one_error_line(err).startswith(f"error: {path}: {section}.path: ")
    code, _, err = run_main(["run", "--config", str(path), "--duration", "0.05"], capsys)
    assert code == 78
    assert one_error_line(err).startswith(f"error: {path}: {section}.path: ")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_an_unwritable_telemetry_directory_fails_check_config(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    path = tmp_path / "c.yaml"
    path.write_text(f"telemetry:\n  path: {ro}/t.csv\n")
    with pytest.raises(ConfigError, match=r"telemetry\.path"):
        check_paths(load_config(path), str(path))


def test_a_replay_record_start_up_could_not_read_fails_check_config(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    floor = tmp_path / "floor.csv"
    floor.write_text("t,zv\n0,0\n0.001,x\n")
    path.write_text(
        f"hal:\n  sim:\n    excitation:\n      kind: replay\n      replay:\n        path: {floor}\n"
    )
    code, _, err = run_main(["check-config", str(path)], capsys)
    assert code == 78
    line = one_error_line(err)
    assert line.startswith(f"error: {path}: hal.sim.excitation.replay.path: {floor}: line 3")


@pytest.mark.parametrize(
    "key", ["telemetry.path", "logging.path", "hal.sim.excitation.replay.path"]
)
@pytest.mark.parametrize("name", ['"\\ud800\\udc00"', '"a\\0b"'])
def test_a_path_no_file_can_have_is_one_clean_line(tmp_path, capsys, key, name):
    """A lone surrogate or a NUL in a YAML path (the fuzz campaign found the first crashing)."""
    parts = key.split(".")
    text = "".join(f"{'  ' * i}{p}:\n" for i, p in enumerate(parts[:-1]))
    text += f"{'  ' * (len(parts) - 1)}{parts[-1]}: {name}\n"
    if key.startswith("hal."):
        text = text.replace("excitation:\n", "excitation:\n      kind: replay\n")
    path = tmp_path / "c.yaml"
    path.write_text(text)
    code, _, err = run_main(["check-config", str(path)], capsys)
    assert code == 78
    line = one_error_line(err)
    assert line.startswith(f"error: {path}: {key}: ") and "not a valid file name" in line
