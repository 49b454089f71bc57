"""Each command imports only what it runs (read from ``sys.modules``, not timed)."""

from __future__ import annotations

import subprocess
import sys

from .conftest import ROOT


def _imported(code: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-c", f"{code}\nimport sys\nprint(' '.join(sorted(sys.modules)))"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    return set(out.stdout.split("\n")[-2].split())


def _loaded(modules: set[str], *roots: str) -> list[str]:
    return sorted(r for r in roots if any(m == r or m.startswith(r + ".") for m in modules))


def test_the_daemon_does_not_import_the_design_tools() -> None:
    # `regenctl run`'s import path: the whole parser (every command's options) and the daemon
    modules = _imported(
        "import regenctl.cli, regenctl.runtime.app, regenctl.runtime.loop\n"
        "regenctl.cli.build_parser()"
    )
    assert _loaded(modules, "cvxpy", "clarabel", "ruamel.yaml", "matplotlib") == []
