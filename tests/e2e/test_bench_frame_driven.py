"""The bench with a frame-driven cycle (``hal.can.frame_driven: true``): ``regenctl plant`` and
``regenctl run`` as two processes for 5 s, the daemon's cycle woken by the CAN descriptor when
the period's sensor frames are in.

Checked: the accounting holds (cycles + missed deadlines = periods, rows = cycles); most cycles
started before their grid point (negative lateness: woken by their frames, not by the clock);
the plant followed the commands, each matched to the cycle that sent it by the cycle's wake-up
time (grid point + lateness), not its grid point. No speed is asserted (benchmarks/
bench_hil_latency.py --frame-driven measures it).
"""

from __future__ import annotations

import bisect
import json
import signal
import subprocess
import time
from pathlib import Path

import pytest

from .test_bench import FIFO_PRIORITY, ROOT, _configs, _csv, _plant, _regenctl

DURATION_S = 5.0

pytestmark = pytest.mark.timeout(120)


def test_a_frame_driven_bench_keeps_its_rate_and_starts_cycles_on_their_frames(tmp_path):
    bench_cfg, _sim = _configs(tmp_path)
    text = bench_cfg.read_text()
    assert "    dbc: config/seat.dbc\n" in text
    bench_cfg.write_text(
        text.replace(
            "    dbc: config/seat.dbc\n", "    dbc: config/seat.dbc\n    frame_driven: true\n"
        )
    )
    link = tmp_path / "rheostat"
    record = tmp_path / "plant.csv"
    tel = tmp_path / "telemetry.csv"
    plant_log = open(tmp_path / "plant.log", "w")  # noqa: SIM115
    plant = subprocess.Popen(
        _plant(
            "--config",
            str(bench_cfg),
            "--record",
            str(record),
            "--realtime-priority",
            str(FIFO_PRIORITY),
        ),
        cwd=ROOT,
        stdout=plant_log,
        stderr=subprocess.STDOUT,
    )
    try:
        end = time.monotonic() + 30
        while not link.is_symlink() and plant.poll() is None and time.monotonic() < end:
            time.sleep(0.05)
        assert link.is_symlink(), (tmp_path / "plant.log").read_text()[-2000:]
        run = subprocess.run(
            _regenctl(
                "run",
                "--config",
                str(bench_cfg),
                "--duration",
                str(DURATION_S),
                "--telemetry",
                str(tel),
                "--json",
            ),
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        plant.send_signal(signal.SIGINT)
        try:
            plant.wait(timeout=15)
        except subprocess.TimeoutExpired:
            plant.kill()
            plant.wait()
        plant_log.close()
    assert run.returncode == 0, run.stderr[-3000:]
    summary = json.loads(run.stdout)
    assert summary["cycles"] + summary["missed_deadlines"] == summary["periods"]
    assert summary["telemetry_rows"] == summary["cycles"]
    t = _csv(tel)
    early = sum(1 for late in t["lateness_us"] if late < 0.0)
    assert early >= 0.5 * len(t["lateness_us"]), early  # woken by the frames, mostly
    # each SET_ANGLE the plant got carries the angle of the cycle that sent it: the last
    # cycle that woke before the request arrived
    woke = [d + late * 1e-6 for d, late in zip(t["t_s"], t["lateness_us"], strict=True)]
    req = _csv(Path(str(record).replace(".csv", ".serial.csv")))
    agree = 0
    for rx, angle in zip(req["rx_mono_s"], req["angle_deg"], strict=True):
        k = bisect.bisect_right(woke, rx) - 1
        if k >= 0 and abs(t["angle_cmd_deg"][k] - angle) <= 0.006:  # the wire: 0.01 deg
            agree += 1
    assert agree >= 0.9 * len(req["rx_mono_s"]) > 0.5 * summary["cycles"], (agree, len(woke))
