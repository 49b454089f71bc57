"""The bench with a frame-driven cycle (``hal.can.frame_driven: true``): ``regenctl plant`` and
``regenctl run`` as two processes, the daemon's cycle woken by the CAN descriptor when the
period's sensor frames are in. Started and ended by handshake (as tests/e2e/test_bench.py): the
daemon starts once the plant publishes, and gets SIGTERM once its status shows 500 cycles.

Checked: the accounting holds (cycles + missed deadlines = periods, rows = cycles); the CAN
source's own counters (status ``hal.sensors.frame_wakes`` / ``grid_wakes``) add up to the cycles
and most cycles were started by their frames, before their grid point (negative lateness in the
telemetry, as many as the counters say); the plant followed the commands, each matched to the
cycle that sent it by the cycle's wake-up time (grid point + lateness), not its grid point. No
speed is asserted (benchmarks/bench_hil_latency.py --frame-driven measures it).
"""

from __future__ import annotations

import bisect
from pathlib import Path

from .conftest import run_bench
from .test_bench import _configs, _csv

CYCLES = 500  # 5 s at 100 Hz


def test_a_frame_driven_bench_keeps_its_rate_and_starts_cycles_on_their_frames(tmp_path):
    bench_cfg, _sim = _configs(tmp_path)
    text = bench_cfg.read_text()
    assert "    dbc: config/seat.dbc\n" in text
    bench_cfg.write_text(
        text.replace(
            "    dbc: config/seat.dbc\n", "    dbc: config/seat.dbc\n    frame_driven: true\n"
        )
    )
    record = tmp_path / "plant.csv"
    run, status = run_bench(
        tmp_path, bench_cfg, CYCLES, telemetry=tmp_path / "telemetry.csv", record=record
    )
    summary = run.summary
    assert summary["cycles"] + summary["missed_deadlines"] == summary["periods"]
    assert summary["telemetry_rows"] == summary["cycles"]

    # the source's own counters, when the status was taken: one wake-up a cycle, mostly frames
    can = status["hal"]["sensors"]
    wakes = can["frame_wakes"] + can["grid_wakes"]
    assert status["cycles"] <= wakes <= status["cycles"] + 1, (status["cycles"], can)
    assert can["frame_wakes"] >= 0.5 * wakes, can

    t = _csv(run.telemetry)
    early = sum(1 for late in t["lateness_us"] if late < 0.0)
    assert early >= 0.5 * len(t["lateness_us"]), early  # woken by the frames, mostly
    # each SET_ANGLE the plant got carries the angle of the cycle that sent it: the last
    # cycle that woke before the request arrived, or one of the two before (as in
    # test_bench.py: on a loaded machine a command, or its retry, can arrive a period or two
    # after its cycle began)
    woke = [d + late * 1e-6 for d, late in zip(t["t_s"], t["lateness_us"], strict=True)]
    angles = t["angle_cmd_deg"]
    req = _csv(Path(str(record).replace(".csv", ".serial.csv")))
    agree = 0
    for rx, angle in zip(req["rx_mono_s"], req["angle_deg"], strict=True):
        k = bisect.bisect_right(woke, rx) - 1
        sent = angles[max(0, k - 2) : k + 1] if k >= 0 else []
        if any(abs(a - angle) <= 0.006 for a in sent):  # the wire carries 0.01 deg
            agree += 1
    assert agree >= 0.95 * len(req["rx_mono_s"]) > 0.5 * summary["cycles"], (agree, len(woke))
