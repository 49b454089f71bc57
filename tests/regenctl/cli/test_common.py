"""The shared command-line rules (:mod:`regenctl.cli.common`): values obey the config's bounds,
every error is one line, a dead standard error changes no status."""

from __future__ import annotations

import pytest

from regenctl.cli import main

from .conftest import one_error_line, run_main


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
        (["simulate", "--seed", str(2**64)], f"error: --seed: {2**64} is above the maximum"),
        (["simulate", "--seed", "-1"], "error: --seed: expected a whole number >= 0"),
        (["analyze", "x.csv", "--settle", "inf"], "error: --settle: expected seconds"),
        (["evaluate", "--controllers", "hinf,hinf:0,1e7"], "error: --controllers: 'hinf:0,1e7'"),
        (["simulate", "--bogus"], "error: unrecognized arguments: --bogus"),
    ],
)
def test_command_line_values_obey_the_config_bounds_in_one_line(capsys, argv, line):
    code, _, err = run_main(argv, capsys)
    assert code == 2
    assert one_error_line(err).startswith(line), err


def test_a_run_cut_short_by_a_dead_stderr_still_counts_as_its_own_status(capsys, monkeypatch):
    """A warning that cannot be written (stderr gone) does not abort the command."""
    import io

    class Dead(io.TextIOBase):
        def write(self, s):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("sys.stderr", Dead())
    code = main(["check-config", "/nonexistent.yaml"])
    assert code == 78  # the error line was lost, the status was not


# --- exit statuses ------------------------------------------------------------------------------
def test_each_kind_of_error_has_its_exit_status(capsys) -> None:
    from hal.base import HalError, HalInitError
    from hal.params import ConfigError
    from hal.sim.excitation import ReplayError
    from regenctl.cli import common

    cases = [
        (common.UsageError("--x: bad"), 2, "error: --x: bad"),
        (ConfigError("loop.rate_hz", "too fast", "c.yaml"), 78, "error: c.yaml: loop.rate_hz: "),
        (ConfigError("--telemetry", "'/x': a directory"), 2, "error: --telemetry: "),
        (HalInitError("/dev/ttyUSB0: no such device"), 3, "error: hardware: /dev/ttyUSB0"),
        (HalError("bus off"), 3, "error: hardware: bus off"),
        (ReplayError("replay: f.csv: line 3: x"), 2, "error: replay: f.csv: line 3"),
        (FileNotFoundError(2, "No such file or directory", "out/x"), 2, "error: out/x: No such"),
        (KeyboardInterrupt(), 130, ""),
    ]
    for exc, status, line in cases:
        assert common.exit_status(exc) == status, exc
        err = capsys.readouterr().err
        assert err.startswith(line) and err.count("\n") == (1 if line else 0), err
    with pytest.raises(ZeroDivisionError):  # a bug keeps its traceback
        common.exit_status(ZeroDivisionError("x"))


@pytest.mark.parametrize("command", ["run", "simulate", "evaluate", "bound", "tune", "replay x"])
def test_a_bad_config_file_exits_78_in_every_command(tmp_path, capsys, command) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text("loop:\n  rate_hz: fast\n")
    code, _, err = run_main([*command.split(), "--config", str(path)], capsys)
    assert code == 78
    assert one_error_line(err).startswith(f"error: {path}: loop.rate_hz: ")


def test_a_bad_command_line_path_is_2_where_the_same_path_in_the_config_is_78(
    tmp_path, capsys
) -> None:
    code, _, err = run_main(["run", "--duration", "1", "--telemetry", str(tmp_path)], capsys)
    assert code == 2 and one_error_line(err).startswith("error: --telemetry: ")
    path = tmp_path / "c.yaml"
    path.write_text(f"telemetry:\n  path: {tmp_path}\n")
    code, _, err = run_main(["run", "--duration", "1", "--config", str(path)], capsys)
    assert code == 78 and one_error_line(err).startswith(f"error: {path}: telemetry.path: ")
