"""A daemon configured for CAN and serial never imports numba or the simulated plant, so the
vehicle's unit can set MemoryDenyWriteExecute=yes (numba's JIT needs W+X memory), nor the desk's
libraries (asammdf and pandas, which python-can would pull in when the records extra is
installed: 2.5 s of start-up; matplotlib), nor scipy (the paper's law needs none: its
estimator's Riccati equation is solved with numpy)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

# Build the whole vehicle daemon from config/regenctl.yaml (bus and port swapped for ones that
# exist here: python-can virtual, a pyserial loop://), open it, run a few cycles, and list what
# got imported.
_SCRIPT = """
import dataclasses, sys
from hal.base import WallClock
from regenctl.runtime import app
from regenctl.runtime.config import load_config
cfg = load_config("config/regenctl.yaml")
can = dataclasses.replace(cfg.hal.section("can"), interface="virtual", channel="imports",
                          bitrate=0, dbc="config/seat.dbc")
ser = dataclasses.replace(cfg.hal.section("serial"), url="loop://", open_probe_timeout_s=0.0)
hal = cfg.hal.with_section("can", can).with_section("serial", ser)
cfg = dataclasses.replace(cfg, hal=hal, telemetry=dataclasses.replace(cfg.telemetry, enabled=False))
clock = WallClock()
sensors, drive = app.build_hal(cfg, clock)
ctl = app.build_controller(cfg, app.build_law(cfg))
loop = app.build_loop(cfg, sensors, drive, ctl, clock, None, None, realtime=True)
res = app.execute(loop, None, 0.05)
desk = ("numba", "asammdf", "pandas", "matplotlib", "scipy")
bad = sorted(m for m in sys.modules if sys.modules[m] is not None and (m in desk or m.startswith(
             ("numba.", "llvmlite", "hal.sim", "asammdf.", "pandas.", "matplotlib.", "scipy."))))
print("cycles", res.cycles)
print("imported", " ".join(bad) or "-")
"""


def test_a_can_and_serial_daemon_imports_neither_numba_nor_the_plant_nor_desk_libraries() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    lines = dict(line.split(" ", 1) for line in out.stdout.splitlines())
    assert int(lines["cycles"]) >= 1
    assert lines["imported"] == "-"


def test_the_sim_daemon_does_load_the_plant() -> None:
    """The same check sees numba when it is there (so the test above can fail)."""
    code = _SCRIPT.replace('"config/regenctl.yaml"', '"config/sim.yaml"')
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "numba" in out.stdout.split("imported", 1)[1]
