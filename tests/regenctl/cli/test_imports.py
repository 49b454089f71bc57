"""Each command imports only what it runs (read from ``sys.modules`` after the command, not
timed: benchmarks/bench_startup.py has the times)."""

from __future__ import annotations

import subprocess
import sys

from .conftest import ROOT

#: What no light command needs: numerics, the JIT, the daemon's logger, the drivers, plots.
HEAVY = ("numpy", "scipy", "numba", "llvmlite", "structlog", "cantools", "can", "serial")


def _imported_by(argv: list[str]) -> set[str]:
    """The modules loaded once ``regenctl ARGV`` has run in a fresh interpreter."""
    code = (
        "import sys\nfrom regenctl.cli import main\n"
        f"main({argv!r})\n"
        "print('MODULES', ' '.join(sorted(sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    line = next(x for x in out.stdout.splitlines() if x.startswith("MODULES "))
    return set(line.split()[1:])


def _loaded(modules: set[str], *roots: str) -> list[str]:
    return sorted(r for r in roots if any(m == r or m.startswith(r + ".") for m in modules))


def test_help_imports_no_command_and_nothing_heavy() -> None:
    modules = _imported_by(["--help"])
    assert _loaded(modules, *HEAVY, "yaml", "hal", "importlib.metadata") == []
    assert [m for m in modules if m.startswith("regenctl.cli.")] == ["regenctl.cli.common"]


def test_status_imports_nothing_heavy(tmp_path) -> None:
    modules = _imported_by(["status", "--socket", str(tmp_path / "none.sock")])
    assert _loaded(modules, *HEAVY, "regenctl.studies", "hal.sim") == []


def test_check_config_of_a_vehicle_config_loads_no_driver_no_plant_no_plugin_scan() -> None:
    modules = _imported_by(["check-config", "config/regenctl.yaml"])
    assert "regenctl.runtime.config" in modules  # the check did run
    banned = (*HEAVY[1:], "hal.sim", "hal.can.backend", "importlib.metadata", "regenctl.studies")
    assert _loaded(modules, *banned) == []


def test_check_config_does_not_import_numpy() -> None:
    assert _loaded(_imported_by(["check-config", "config/regenctl.yaml"]), "numpy") == []


def test_the_daemon_does_not_import_the_design_tools() -> None:
    # `regenctl run`'s import path: the whole parser (every command's options) and the daemon
    code = (
        "import sys, regenctl.cli, regenctl.runtime.app, regenctl.runtime.loop\n"
        "regenctl.cli.build_parser()\n"
        "print('MODULES', ' '.join(sorted(sys.modules)))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    modules = set(out.stdout.split("MODULES ", 1)[1].split())
    assert _loaded(modules, "cvxpy", "clarabel", "ruamel.yaml", "matplotlib") == []


def test_the_check_sees_a_heavy_import_when_there_is_one() -> None:
    """So the tests above can fail: simulate does load numpy and the plant."""
    modules = _imported_by(["simulate", "--config", "config/sim.yaml", "--duration", "0.05"])
    assert _loaded(modules, "numpy", "hal.sim") == ["hal.sim", "numpy"]
