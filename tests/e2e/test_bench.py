"""End to end on the hardware-in-the-loop bench: ``regenctl plant`` and ``regenctl run`` as two
processes, both on a copy of config/bench.yaml (its own pty path, multicast group and port, and
status socket), for 10 s of control.

The run is started and ended by handshake, not by the clock: the daemon starts once the plant
logged ``plant_loop_start`` (its numba kernels loaded or compiled, the pty served, CAN
publishing: seconds on a fresh clone's first run), and gets SIGTERM once its status shows 1000
cycles after READY and its telemetry on disk holds 6 s that ``regenctl analyze`` evaluates
(healthy stretches of 5 s or more after the first 2 s: a write error is excluded from the
evaluation, and on a loaded machine they come in bursts, so the run then goes on a little
longer). Checked, with the bounds stated here:

* the daemon ran at its rate: missed deadlines at most 5 % of the periods (the VM here pauses
  for 60-130 ms now and then, each pause costing 6-13 periods);
* control was active: the commanded resistance took at least 20 distinct values over at least
  10 Ohm; harvested power (telemetry U I) has a mean above 0.1 W;
* serial commands without a reply in the cycle budget (write errors) at most 25 % of the cycles;
* the plant followed the daemon: at least 95 % of the SET_ANGLE requests the plant received carry
  the angle the daemon's telemetry commanded in that cycle, and the plant's rheostat ended
  within 0.5 Ohm (median) of its commanded resistance;
* ``regenctl analyze`` of the bench telemetry and of ``regenctl simulate`` (same config with the
  simulated seat in-process, same seed 2 road, same controller, as many periods as the bench
  ran, both with the first 2 s skipped): the seat's frequency-weighted RMS acceleration
  (ISO 2631-1 Wk, ``ride.fw_rms``) within 15 %. These two commands run in the test's own
  process: only the bench's two processes are under test here.

Costs about 20 s on a quiet machine (10 s of real time plus start-up, the simulation and two
analyses).
"""

from __future__ import annotations

import bisect
import csv
import json
import math
import os
import random
import time
from pathlib import Path

import yaml

from .conftest import FIFO_PRIORITY, run_bench, wait_until

ROOT = Path(__file__).resolve().parents[2]
CYCLES = 1000  # 10 s at 100 Hz
SETTLE_S = 2.0
#: Seconds of the bench record the analysis must evaluate (3/4 of 10 s after the settling).
EVALUATED_S = 0.75 * (CYCLES / 100.0 - SETTLE_S)


# The daemon's control thread and the plant's threads run at FIFO_PRIORITY, as on a real bench
# (the shared VM here runs other loads; without CAP_SYS_NICE both log a warning and run normal).


def _configs(tmp: Path) -> tuple[Path, Path]:
    """The bench config with a private pty path, multicast group/port and status socket, and
    its twin with the simulated seat in-process."""
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    doc = yaml.safe_load((ROOT / "config" / "bench.yaml").read_text())
    doc["loop"]["realtime_priority"] = FIFO_PRIORITY
    hal = doc["hal"]
    hal["serial"]["url"] = str(tmp / "rheostat")
    hal["can"]["channel"] = f"239.74.163.{rnd.randint(100, 199)}"
    hal["can"]["bus_options"] = [f"port={rnd.randint(43200, 43999)}"]
    doc.setdefault("daemon", {})["status_socket"] = str(tmp / "status.sock")
    bench = tmp / "bench.yaml"
    bench.write_text(yaml.safe_dump(doc, sort_keys=False))
    hal["sensors"] = hal["rheostat"] = "sim"
    sim = tmp / "sim.yaml"
    sim.write_text(yaml.safe_dump(doc, sort_keys=False))
    return bench, sim


def _csv(path: Path) -> dict[str, list[float]]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def _cli_json(capsys, *argv: str) -> dict:
    """``regenctl ARGV --json`` in this process (the two bench processes are the ones under
    test; the simulation and the analyses need no process of their own), its JSON answer."""
    from regenctl.cli import main

    capsys.readouterr()
    code = main([*argv, "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err[-3000:]
    return json.loads(out)


def _evaluated_s(tel: Path) -> float:
    """Seconds of the record on disk that ``regenctl analyze --settle 2`` evaluates now."""
    from regenctl.studies.evaluation.analysis import analyze_telemetry

    try:
        return analyze_telemetry(tel, settle_s=SETTLE_S)["segments"]["evaluated_s"]
    except ValueError:  # too short yet, or no healthy 5 s stretch yet
        return 0.0


def _analyze(capsys, tel: Path, cfg: Path) -> dict:
    return _cli_json(capsys, "analyze", str(tel), "--config", str(cfg), "--settle", str(SETTLE_S))


def test_daemon_and_plant_as_two_processes_match_the_simulation(tmp_path, capsys):
    bench_cfg, sim_cfg = _configs(tmp_path)
    record = tmp_path / "plant.csv"
    run, _status = run_bench(
        tmp_path,
        bench_cfg,
        CYCLES,
        telemetry=tmp_path / "bench-telemetry.csv",
        record=record,
        before_stop=lambda run: wait_until(
            lambda: _evaluated_s(run.telemetry) >= EVALUATED_S,
            "6 s to evaluate",
            proc=run,
            interval_s=1.0,
        ),
    )
    summary = run.summary
    tel = run.telemetry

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

    # the plant followed the daemon's commands: each command it received is one the daemon sent
    # in the cycle it was received in, or in one of the two before (on a loaded machine a
    # command, or its retry, reaches the plant up to a period or two after its cycle began)
    req = _csv(Path(str(record).replace(".csv", ".serial.csv")))
    deadlines, angles = t["t_s"], t["angle_cmd_deg"]
    agree = 0
    for rx, angle in zip(req["rx_mono_s"], req["angle_deg"], strict=True):
        k = bisect.bisect_right(deadlines, rx) - 1
        sent = angles[max(0, k - 2) : k + 1] if k >= 0 else []
        if any(abs(a - angle) <= 0.006 for a in sent):  # the wire carries 0.01 deg
            agree += 1
    assert agree >= 0.95 * len(req["rx_mono_s"]) > 0.8 * summary["cycles"]
    rec = _csv(record)
    running = [i for i, pt in enumerate(rec["plant_t_s"]) if math.isfinite(pt)]
    gaps = sorted(abs(rec["re_ohm"][i] - rec["re_cmd_ohm"][i]) for i in running)
    assert gaps[len(gaps) // 2] <= 0.5

    # the same controller in simulation on the same scenario
    sim_tel = tmp_path / "sim-telemetry.csv"
    duration_s = f"{summary['periods'] / 100.0:.2f}"  # the span the bench ran, at 100 Hz
    _cli_json(
        capsys,
        "simulate",
        "--config",
        str(sim_cfg),
        "--duration",
        duration_s,
        "--telemetry",
        str(sim_tel),
    )
    a_bench = _analyze(capsys, tel, bench_cfg)
    a_sim = _analyze(capsys, sim_tel, sim_cfg)
    # write errors are excluded from the evaluation (short gaps bridged): waited for above
    assert a_bench["segments"]["evaluated_s"] >= EVALUATED_S, a_bench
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
