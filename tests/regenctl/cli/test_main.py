"""``regenctl`` itself: the table of commands, one registration style, ``python -m`` too."""

from __future__ import annotations

import subprocess
import sys

import pytest

from regenctl import cli

from .conftest import ROOT, run_main


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_every_command_module_declares_its_arguments_and_its_handler(name) -> None:
    module = cli.command_module(name)
    assert callable(module.add_arguments) and callable(module.run)
    assert name in cli.__doc__  # listed in the module docstring


def test_the_whole_parser_builds_and_each_command_parses_its_help(capsys) -> None:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert list(sub.choices) == list(cli.COMMANDS)
    for name in cli.COMMANDS:
        code, out, _ = run_main([name, "--help"], capsys)
        assert code == 0 and out.startswith(f"usage: regenctl {name}"), name


def test_only_the_chosen_command_is_imported() -> None:
    code = (
        "import sys; from regenctl.cli import main; main(['check-config', '--help']); "
        "print(sorted(m for m in sys.modules if m.startswith('regenctl.cli.')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert out.stdout.splitlines()[-1] == "['regenctl.cli.check_config', 'regenctl.cli.common']"


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        ([], "error: the following arguments are required: COMMAND (see regenctl --help)"),
        (["frob"], "error: COMMAND: invalid choice: 'frob'"),
        (["-x"], "error: the following arguments are required: COMMAND"),
    ],
)
def test_a_missing_or_unknown_command_is_one_line_exit_2(capsys, argv, line) -> None:
    code, _, err = run_main(argv, capsys)
    assert code == 2 and err.startswith(line) and err.count("\n") == 1, err


def test_python_dash_m_runs_the_same_command_line() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "regenctl.cli", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    assert out.stdout.startswith("usage: regenctl [-h] COMMAND")
    assert all(name in out.stdout for name in cli.COMMANDS)
