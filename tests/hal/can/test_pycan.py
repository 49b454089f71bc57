"""python-can comes into the daemon without asammdf (hal.can.pycan; that the daemon imports
neither asammdf nor pandas is tests/regenctl/runtime/test_vehicle_imports.py), and asammdf stays
importable beside it."""

from __future__ import annotations

import subprocess
import sys

import pytest


def _run(code: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return out.stdout.strip()


def test_asammdf_still_imports_afterwards_in_the_same_process():
    pytest.importorskip("asammdf")
    code = "import hal.can.bus, asammdf, can\nprint(hal.can.bus.can is can, asammdf.MDF.__name__)"
    assert _run(code) == "True MDF"


def test_an_asammdf_imported_before_is_left_as_it_is():
    pytest.importorskip("asammdf")
    code = "import asammdf, hal.can.bus, can.io.mf4 as m\nprint(m.asammdf is asammdf)"
    assert _run(code) == "True"
