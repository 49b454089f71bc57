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
    assert code == 2  # the error line was lost, the status was not
