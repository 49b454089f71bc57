"""End to end on the hardware-in-the-loop bench: ``regenctl plant`` and ``regenctl run`` as two
processes, both on a copy of config/bench.yaml (its own pty path and multicast port), for 10 s.

Checked, with the bounds stated here:

* the daemon ran at its rate: missed deadlines at most 5 % of the periods (the VM here pauses
  for 60-130 ms now and then, each pause costing 6-13 periods);
* control was active: the commanded resistance took at least 20 distinct values over at least
  10 Ohm; harvested power (telemetry U I) has a mean above 0.1 W;
* serial commands without a reply in the cycle budget (write errors) at most 25 % of the cycles;
* the plant followed the daemon: at least 95 % of the SET_ANGLE requests the plant received carry
  the angle the daemon's telemetry commanded in that cycle, and the plant's rheostat ended
  within 0.5 Ohm (median) of its commanded resistance;
* ``regenctl analyze`` of the bench telemetry and of ``regenctl simulate`` (same config with the
  simulated seat in-process, same seed 2 road, same controller, same 10 s, both with the first
  2 s skipped): the seat's frequency-weighted RMS acceleration (ISO 2631-1 Wk, ``ride.fw_rms``)
  within 15 %.

Costs about 20 s (10 s of real time plus start-up, the simulation and two analyses).
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 10.0
SETTLE_S = 2.0
#: SCHED_FIFO priority of the daemon's control thread and the plant's threads, as on a real bench
#: (the shared VM here runs other loads; without CAP_SYS_NICE both log a warning and run normal).
FIFO_PRIORITY = 10

pytestmark = pytest.mark.timeout(120)


def _regenctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "regenctl.cli", *args]


def _plant(*args: str) -> list[str]:
    return _regenctl("plant", *args)


def _configs(tmp: Path) -> tuple[Path, Path]:
    """The bench config with a private pty path and multicast group/port, and its sim twin."""
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    text = (ROOT / "config" / "bench.yaml").read_text()
    text = text.replace("/tmp/regenctl-bench/rheostat", str(tmp / "rheostat"))
    text = text.replace("239.74.163.9", f"239.74.163.{rnd.randint(100, 199)}")
    text = text.replace("port=43179", f"port={rnd.randint(43200, 43999)}")
    text = text.replace("realtime_priority: 0", f"realtime_priority: {FIFO_PRIORITY}")
    assert str(tmp / "rheostat") in text
    bench = tmp / "bench.yaml"
    bench.write_text(text)
    sim = tmp / "sim.yaml"
    sim.write_text(
        text.replace("  sensors: can", "  sensors: sim").replace(
            "  rheostat: serial", "  rheostat: sim"
        )
    )
    return bench, sim


def _csv(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def _analyze(tel: Path, cfg: Path) -> dict:
    out = subprocess.run(
        _regenctl("analyze", str(tel), "--config", str(cfg), "--settle", str(SETTLE_S), "--json"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)


def test_daemon_and_plant_as_two_processes_match_the_simulation(tmp_path):
    bench_cfg, sim_cfg = _configs(tmp_path)
    link = tmp_path / "rheostat"
    record = tmp_path / "plant.csv"
    tel = tmp_path / "bench-telemetry.csv"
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
    assert plant.returncode == 0, (tmp_path / "plant.log").read_text()[-3000:]
    summary = json.loads(run.stdout)

    # the daemon kept its rate
    periods = summary["periods"]
    assert summary["cycles"] + summary["missed_deadlines"] == periods
    assert summary["missed_deadlines"] <= 0.05 * periods, summary

    # control was active and energy was harvested
    t = _csv(tel)
    re_cmd = t["re_cmd_ohm"]
    assert len({round(r, 2) for r in re_cmd}) >= 20
    assert max(re_cmd) - min(re_cmd) >= 10.0
    power = [p for p in t["power_w"] if math.isfinite(p)]
    assert sum(power) / len(power) > 0.1
    assert summary["faults"].get("write_error", 0) <= 0.25 * summary["cycles"], summary

    # the plant followed the daemon's commands
    req = _csv(Path(str(record).replace(".csv", ".serial.csv")))
    deadlines, angles = t["t_s"], t["angle_cmd_deg"]
    agree = 0
    for rx, angle in zip(req["rx_mono_s"], req["angle_deg"], strict=True):
        k = bisect.bisect_right(deadlines, rx) - 1
        if k >= 0 and abs(angles[k] - angle) <= 0.006:  # the wire carries 0.01 deg
            agree += 1
    assert agree >= 0.95 * len(req["rx_mono_s"]) > 0.8 * summary["cycles"]
    rec = _csv(record)
    running = [i for i, pt in enumerate(rec["plant_t_s"]) if math.isfinite(pt)]
    gaps = sorted(abs(rec["re_ohm"][i] - rec["re_cmd_ohm"][i]) for i in running)
    assert gaps[len(gaps) // 2] <= 0.5

    # the same controller in simulation on the same scenario
    sim_tel = tmp_path / "sim-telemetry.csv"
    sim = subprocess.run(
        _regenctl(
            "simulate",
            "--config",
            str(sim_cfg),
            "--duration",
            str(DURATION_S),
            "--telemetry",
            str(sim_tel),
            "--json",
        ),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert sim.returncode == 0, sim.stderr[-3000:]
    a_bench = _analyze(tel, bench_cfg)
    a_sim = _analyze(sim_tel, sim_cfg)
    # write errors are excluded from the evaluation (short gaps bridged): most of it remains
    assert a_bench["segments"]["evaluated_s"] >= 0.75 * (DURATION_S - SETTLE_S), a_bench
    fw_bench, fw_sim = a_bench["ride"]["fw_rms"], a_sim["ride"]["fw_rms"]
    print(
        f"bench: {summary['cycles']} cycles, {summary['missed_deadlines']} missed, "
        f"{summary['faults'].get('write_error', 0)} write errors, {agree}/{len(req['rx_mono_s'])} "
        f"requests agree, evaluated {a_bench['segments']['evaluated_s']:.1f} s"
    )
    print(
        f"bench fw_rms {fw_bench:.4f} m/s^2, simulate {fw_sim:.4f} m/s^2 "
        f"({(fw_bench / fw_sim - 1) * 100:+.1f} %); power mean bench "
        f"{a_bench['power_w']['mean']:.3f} W, simulate {a_sim['power_w']['mean']:.3f} W"
    )
    assert abs(fw_bench / fw_sim - 1.0) <= 0.15
