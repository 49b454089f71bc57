"""Shared helpers of the command-line tests: the checkout's paths, ``regenctl.cli.main`` run
in-process with its output captured, and the one-error-line check."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest

from regenctl.cli import main

ROOT = Path(__file__).resolve().parents[3]
SIM_YAML = str(ROOT / "config" / "sim.yaml")


def run_main(argv: Sequence[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    """``regenctl ARGV`` in-process: (exit status, standard output, standard error)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # pragma: no cover - main returns its status
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def one_error_line(err: str) -> str:
    """The one ``error:`` line of ``err`` (after nothing but ``warning:`` lines)."""
    lines = [x for x in err.splitlines() if not x.startswith("warning: ")]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), err
    return lines[0]
