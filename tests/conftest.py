"""Fixtures shared across the test tree, and the suite's hooks for pytest-xdist (``make test``
runs ``pytest -n 2``).

Fixtures of one part live beside its tests (tests/e2e/conftest.py: real processes waited on by
handshake; tests/regenctl/runtime/conftest.py: the loop's fakes; tests/hal/*/conftest.py).
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import textwrap
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import pytest

#: A working HAL plugin serving both roles: a seat at rest and a drive that follows at once.
GOOD_PLUGIN = """
from dataclasses import dataclass

from hal.base import RheostatDrive, Sample, SensorSource, Health
from hal.params import param


@dataclass(frozen=True)
class StillParams:
    angle_deg: float = param(20.0, unit="deg", lo=0.0, hi=100.0, doc="initial angle")


class StillSeat(SensorSource, RheostatDrive):
    def __init__(self, params, ctx):
        self.clock = ctx.clock
        self.angle = params.angle_deg

    def read(self):
        return Sample(self.clock.now(), 0.0, 0.0, 0.0, 0.0, 0.0, self.angle)

    def command_angle(self, angle_deg):
        self.angle = angle_deg

    def feedback(self):
        return self.angle, Health.OK


def create(role, params, ctx):
    return ctx.shared.setdefault("still", StillSeat(params, ctx))
"""


@pytest.fixture
def hal_plugin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Callable[..., Path]]:
    """``hal_plugin(name, value, **modules)``: an installed distribution (a ``.dist-info`` on
    ``sys.path``) whose ``regenctl.hal_backends`` entry point ``name = value`` names modules
    given as source text; the registry forgets what it had found, and the modules are
    forgotten afterwards. Returns the directory (for a subprocess's PYTHONPATH)."""
    from hal import registry

    site = tmp_path / "site"
    site.mkdir()
    monkeypatch.syspath_prepend(str(site))
    monkeypatch.setattr(registry, "_EXTRA", {})
    monkeypatch.setattr(registry, "_CHECKED", {})
    monkeypatch.setattr(registry, "_entry_points_loaded", False)
    written: list[str] = []
    points: list[str] = []

    def make(name: str, value: str, **modules: str) -> Path:
        for module, text in modules.items():
            (site / f"{module}.py").write_text(textwrap.dedent(text))
            written.append(module)
        points.append(f"{name} = {value}")
        dist = site / "regenctl_test_plugins-1.0.dist-info"
        dist.mkdir(exist_ok=True)
        (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: regenctl-test-plugins\n")
        (dist / "entry_points.txt").write_text(
            "[regenctl.hal_backends]\n" + "\n".join(points) + "\n"
        )
        importlib.invalidate_caches()
        registry._entry_points_loaded = False
        registry._EXTRA.clear()
        registry._CHECKED.clear()
        return site

    yield make
    for module in written:
        sys.modules.pop(module, None)


# --- pytest-xdist: the fuzz suite's counts from every worker in one table ----------------------
_FUZZ_CONFTEST = Path(__file__).parent / "fuzz" / "conftest.py"
_fuzz_from_workers: ModuleType | None = None


def _fuzz_module() -> ModuleType:
    """The fuzz suite's conftest as a plain module in the xdist controller (which collects no
    tests, so pytest never loaded it there): its TALLY is where the workers' counts add up."""
    global _fuzz_from_workers
    if _fuzz_from_workers is None:
        spec = importlib.util.spec_from_file_location("_regenctl_fuzz_tally", _FUZZ_CONFTEST)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        _fuzz_from_workers = module
    return _fuzz_from_workers


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """An xdist worker finished: take the fuzz counts it handed over."""
    tally = getattr(node, "workeroutput", {}).get("regenctl_fuzz_tally")
    if tally:
        _fuzz_module().merge_tally(tally)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """In the xdist controller, the fuzz table of all workers together (without xdist the fuzz
    conftest prints its own)."""
    if _fuzz_from_workers is not None:
        _fuzz_from_workers.pytest_terminal_summary(terminalreporter, exitstatus, config)
