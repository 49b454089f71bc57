"""Each class of hostile input that broke a command: one clean line ``error: <file>: <key>: ...``.

Config files (numbers too large for a float, deep nesting, non-scalar keys, infinities, a FIFO or
device as the file, YAML 1.1 numbers in a surprising base, paths check-config would pass but
start-up could not use), command-line values (the config's bounds), replay files.
"""

from __future__ import annotations

import os

import pytest

from hal.params import ConfigError, load_yaml
from regenctl.cli import main
from regenctl.runtime.config import check_paths, load_config


def _cli(argv, capsys) -> tuple[int, str]:
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


def _one_error_line(err: str) -> str:
    lines = [x for x in err.splitlines() if not x.startswith("warning: ")]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]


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
    code, err = _cli(["check-config", str(path)], capsys)
    assert code == 2
    line = _one_error_line(err)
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
    code, err = _cli(["check-config", str(path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert line.startswith(f"error: {path}: ") and what in line


def test_deep_block_nesting_does_not_exhaust_the_recursion(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    path.write_text("".join(f"{'  ' * i}k{i}:\n" for i in range(400)))
    code, err = _cli(["check-config", str(path)], capsys)
    assert code == 2 and "nesting deeper" in _one_error_line(err)


@pytest.mark.parametrize("target", ["/dev/zero", "/dev/null", "dir", "fifo"])
def test_a_device_directory_or_fifo_as_config_file_is_refused(tmp_path, capsys, target):
    if target == "dir":
        target = str(tmp_path)
    elif target == "fifo":
        target = str(tmp_path / "f.yaml")
        os.mkfifo(target)
    with pytest.raises(ConfigError, match=r"not a regular file|is a directory"):
        load_yaml(target)
    code, err = _cli(["check-config", target], capsys)
    assert code == 2 and _one_error_line(err).startswith(f"error: {target}: ")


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
    code, err = _cli(["check-config", str(path)], capsys)
    assert code == 2
    assert _one_error_line(err).startswith(f"error: {path}: {section}.path: ")
    code, err = _cli(["run", "--config", str(path), "--duration", "0.05"], capsys)
    assert code == 2
    assert _one_error_line(err).startswith(f"error: {path}: {section}.path: ")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_an_unwritable_telemetry_directory_fails_check_config(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o500)
    path = tmp_path / "c.yaml"
    path.write_text(f"telemetry:\n  path: {ro}/t.csv\n")
    with pytest.raises(ConfigError, match=r"telemetry\.path"):
        check_paths(load_config(path), str(path))


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["simulate", "--controller", "hinf:1e9,0"],
            "error: --controller: 'hinf:1e9,0': "
            "control.gains[0]: 1000000000.0 is above the maximum",
        ),
        (
            ["simulate", "--controller", "skyhook:1e6"],
            "error: --controller: 'skyhook:1e6': "
            "control.skyhook_c_ns_m: 1000000.0 is above the maximum",
        ),
        (["simulate", "--controller", "fixed:51"], "error: --controller: 'fixed:51'"),
        (["simulate", "--duration", "1e9"], "error: --duration: 1e+09 s is above the maximum"),
        (["simulate", "--duration", "nan"], "error: --duration: expected seconds"),
        (["simulate", "--seed", str(2**64)], "error: --seed: expected a whole number >= 0"),
        (["analyze", "x.csv", "--settle", "inf"], "error: --settle: expected seconds"),
        (["evaluate", "--controllers", "hinf,hinf:0,1e7"], "error: --controllers: 'hinf:0,1e7'"),
        (["simulate", "--bogus"], "error: unrecognized arguments: --bogus"),
    ],
)
def test_command_line_values_obey_the_config_bounds_in_one_line(capsys, argv, line):
    code, err = _cli(argv, capsys)
    assert code == 2
    assert _one_error_line(err).startswith(line), err


def test_a_run_cut_short_by_a_dead_stderr_still_counts_as_its_own_status(capsys, monkeypatch):
    """A warning that cannot be written (stderr gone) does not abort the command."""
    import io

    class Dead(io.TextIOBase):
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("sys.stderr", Dead())
    code = main(["check-config", "/nonexistent.yaml"])
    assert code == 2  # the error line was lost, the status was not


# --- replay files ---------------------------------------------------------------------------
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
    code, err = _cli(["simulate", "--scenario", f"replay:{path}", "--duration", "0.05"], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert line.startswith(f"error: replay: {path}: ") and what in line, line


def test_a_device_or_directory_as_replay_file_is_refused(tmp_path, capsys):
    for target in ("/dev/zero", str(tmp_path)):
        code, err = _cli(["simulate", "--scenario", f"replay:{target}"], capsys)
        assert code == 2
        assert "not a regular file" in _one_error_line(err)


def test_a_replay_record_start_up_could_not_read_fails_check_config(tmp_path, capsys):
    path = tmp_path / "c.yaml"
    floor = tmp_path / "floor.csv"
    floor.write_text("t,zv\n0,0\n0.001,x\n")
    path.write_text(
        f"hal:\n  sim:\n    excitation:\n      kind: replay\n      replay:\n        path: {floor}\n"
    )
    code, err = _cli(["check-config", str(path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert line.startswith(f"error: {path}: hal.sim.excitation.replay.path: {floor}: line 3")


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
    code, err = _cli(["check-config", str(path)], capsys)
    assert code == 2
    line = _one_error_line(err)
    assert line.startswith(f"error: {path}: {key}: ") and "not a valid file name" in line
