"""The bench's plant process (hal.sim.bench), in-process: python-can ``virtual`` for CAN, a pty
for serial, and the daemon's own HAL backends (CAN sensors, serial or CAN rheostat) as the other
side. No timed assertions: the plant runs on a thread, for a fixed wall time where the checks
are on its own plant time, else until the test has seen what it checks (waited for with a
deadline that only catches a hang) and stops it; the checks are on what it recorded.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import itertools
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from hal.base import HalInitError, HalIOError, Health, WallClock
from hal.can.params import CanParams
from hal.params import ConfigError
from hal.registry import BuildContext, create
from hal.serial.params import SerialParams
from hal.sim.bench import (
    RECORD_COLUMNS,
    REQUEST_COLUMNS,
    BenchPlant,
    PlantParams,
    daemon_grid,
    load_plant,
    requests_path,
)
from hal.sim.params import SimSeatParams

ROOT = Path(__file__).resolve().parents[3]
DBC = str(ROOT / "config" / "seat.dbc")
_n = itertools.count()


def _can() -> CanParams:
    return CanParams(
        interface="virtual", channel=f"bench-{os.getpid()}-{next(_n)}", bitrate=0, dbc=DBC
    )


#: Seconds after which a wait counts as a hang (not a speed check).
HANG_S = 60.0
#: SCHED_FIFO priority of a plant thread whose sending times are judged (tests/e2e uses 10 too).
FIFO = 10


def _run_in_thread(
    plant: BenchPlant, duration_s: float | None = None
) -> tuple[threading.Thread, dict]:
    """Run ``plant`` on a thread for ``duration_s`` (None: until :func:`_stop`); its summary
    lands in the dict."""
    out: dict = {}

    def body() -> None:
        out.update(plant.run(duration_s))

    t = threading.Thread(target=body, daemon=True)
    t.start()
    return t, out


def _stop(plant: BenchPlant, thread: threading.Thread) -> None:
    plant.request_stop()
    thread.join(timeout=HANG_S)
    assert not thread.is_alive(), "the plant did not stop"


def _truth(plant: BenchPlant) -> tuple[float, float]:
    """The plant's commanded and true rheostat angle now, deg."""
    with plant._lock:
        return plant.seat.commanded_angle_deg, plant.seat.truth.angle_deg


def _settled_at(plant: BenchPlant, angle_deg: float) -> None:
    """Wait until the plant's rheostat was commanded to and reached ``angle_deg``, and the
    plant has recorded two periods more."""
    assert _wait(lambda: all(abs(a - angle_deg) <= 0.01 for a in _truth(plant))), _truth(plant)
    n = plant.cycles
    assert _wait(lambda: plant.cycles >= n + 2)


def _read_csv(path: str) -> list[dict[str, float]]:
    with open(path, newline="") as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def _wait(cond, timeout_s: float = HANG_S):
    """Poll ``cond`` until it returns something truthy (returned), or the deadline (a hang)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = cond()
        if value:
            return value
        time.sleep(0.005)
    return cond()


def test_plant_holds_until_the_first_serial_command_then_follows_it(tmp_path):
    from hal.serial.backend import SerialRheostatDrive

    link = os.fspath(tmp_path / "rheostat")
    record = os.fspath(tmp_path / "plant.csv")
    plant = BenchPlant(
        SimSeatParams(seed=3),
        _can(),
        SerialParams(url=link),
        PlantParams(record_path=record),
    )
    plant.open()
    thread, summary = _run_in_thread(plant)
    # generous timeouts: this test checks what the plant does, not how fast a loaded VM answers
    drive = SerialRheostatDrive(
        SerialParams(
            url=link,
            open_probe_timeout_s=1.0,
            reply_timeout_s=0.05,
            retries=3,
            cycle_budget_s=0.25,
            stale_after_s=1.0,
        )
    )
    try:
        drive.open()  # its probe is a READ: it must not start the plant

        def read() -> object:
            try:
                return drive.read_status(timeout_s=1.0)  # READs again until one is answered
            except HalIOError:
                return None

        reply = _wait(read)
        assert reply and reply.angle_deg == pytest.approx(100.0)  # initial 50 Ohm
        # held while no command came: over periods the plant has run and recorded (a row is
        # complete once the next period has begun), not over a wall-clock pause
        assert _wait(lambda: plant.cycles >= 3), plant.cycles
        assert plant.seat.plant_time_s == 0.0
        sent = []
        for angle in [40.0] * 20 + [20.0] * 20:
            try:
                drive.command_angle(angle)
                sent.append(angle)
            except Exception:  # a VM stall may time an exchange out; the next one goes
                pass
            time.sleep(0.01)
        assert sent, drive.diagnostics()
        assert plant.seat.plant_time_s > 0.0
        _settled_at(plant, 20.0)  # 600 deg/s: 80 deg in well under a second of plant time
        assert _wait(lambda: plant.cycles > 50)
    finally:
        drive.close()
        _stop(plant, thread)
        plant.close()
    rows = _read_csv(record)
    assert list(rows[0]) == list(RECORD_COLUMNS)
    assert summary["record_rows"] == len(rows) > 50
    started = [r for r in rows if not math.isnan(r["plant_t_s"])]
    held = [r for r in rows if math.isnan(r["plant_t_s"])]
    assert held and started and rows.index(started[0]) == len(held)  # held, then running
    # plant time runs on (two readings a late wake-up apart may fall in one 1 ms plant step)
    assert all(b["plant_t_s"] >= a["plant_t_s"] for a, b in itertools.pairwise(started))
    assert started[-1]["plant_t_s"] > started[0]["plant_t_s"]
    # the plant's commanded resistance is the daemon's command (2 deg per Ohm) ...
    cmds = {r["angle_cmd_deg"] for r in started}
    assert {40.0, 20.0} <= cmds
    for r in started:
        assert r["re_cmd_ohm"] == pytest.approx(r["angle_cmd_deg"] / 2.0)
    # ... and the rheostat got there, as the record shows
    assert rows[-1]["angle_deg"] == pytest.approx(20.0, abs=0.01)
    assert rows[-1]["re_ohm"] == pytest.approx(10.0, abs=0.01)
    req = _read_csv(requests_path(record))
    assert list(req[0]) == list(REQUEST_COLUMNS)
    assert [r["angle_deg"] for r in req][-1] == pytest.approx(20.0)
    assert len(req) >= len(sent)


def test_sensor_frames_reach_the_daemons_can_backend(tmp_path):
    can = _can()
    plant = BenchPlant(
        SimSeatParams(seed=4), can, SerialParams(url=os.fspath(tmp_path / "r")), PlantParams()
    )
    plant.open()
    thread, summary = _run_in_thread(plant)
    ctx = BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01)
    sensors = create("sensors", "can", can, ctx)
    sensors.open()
    try:
        # one reading with every channel fresh: each frame kind is valid after its own first
        # frames, and a reader late by more than a freshness timeout finds some stale again
        def fresh() -> object:
            s = sensors.read()
            return s if all(h == Health.OK for h in s.health) else None

        s = _wait(fresh)
        assert s, sensors.read()
        with plant._lock:
            truth = plant.seat.truth
        # at rest at the equilibrium (held): deflection near 0, the angle at 50 Ohm
        assert abs(s.deflection_m - truth.h) < 1e-3
        assert s.rheostat_angle_deg == pytest.approx(100.0, abs=0.5)
    finally:
        sensors.close()
        _stop(plant, thread)
        plant.close()
    assert summary["can_published"] > 0 and summary["commands"] == 0


def test_rheostat_on_can_takes_commands_from_the_bus(tmp_path):
    can = _can()
    record = os.fspath(tmp_path / "plant.csv")
    plant = BenchPlant(SimSeatParams(seed=5), can, None, PlantParams(record_path=record))
    plant.open()
    thread, _summary = _run_in_thread(plant)
    ctx = BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01)
    drive = create("rheostat", "can", can, ctx)
    drive.open()
    try:
        for _ in range(30):
            drive.command_angle(30.0)
            time.sleep(0.01)
        _settled_at(plant, 30.0)
    finally:
        drive.close()
        _stop(plant, thread)
        plant.close()
    rows = _read_csv(record)
    assert rows[-1]["angle_cmd_deg"] == pytest.approx(30.0, abs=0.01)
    assert rows[-1]["angle_deg"] == pytest.approx(30.0, abs=0.01)
    assert not os.path.exists(requests_path(record))  # no serial line, no serial log


def test_bench_config_loads_for_the_plant(tmp_path):
    text = (ROOT / "config" / "bench.yaml").read_text()
    cfg = tmp_path / "bench.yaml"
    cfg.write_text(text.replace("rate_hz: 100", "rate_hz: 50"))
    plant = load_plant(cfg, record_path=os.fspath(tmp_path / "p.csv"))
    assert plant.serial is not None and plant.serial.url.startswith("/")
    assert plant.can.interface == "udp_multicast"
    assert plant.plant.period_s == pytest.approx(0.02)
    assert plant.sim.excitation.kind == "random" and plant.sim.seed == 2


def test_plant_refuses_configs_it_cannot_serve(tmp_path):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("hal:\n  sensors: sim\n  rheostat: sim\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: hal\.sensors: .*on CAN; got 'sim'"):
        load_plant(cfg)  # a config error: exit 78, which systemd does not restart
    cfg.write_text("hal:\n  sensors: can\n  rheostat: sim\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: hal\.rheostat: .*serial or CAN; got 'sim'"):
        load_plant(cfg)
    cfg.write_text("hal:\n  sensors: can\n  rheostat: serial\n  serial:\n    url: 'loop://'\n")
    plant = load_plant(cfg)
    plant = dataclasses.replace(plant.plant)  # the params themselves are fine
    bad = BenchPlant(SimSeatParams(), _can(), SerialParams(url="loop://"), plant)
    with pytest.raises(HalInitError, match="pty"):
        bad.open()
    cfg.write_text("loop:\n  rate_hz: fast\n")
    with pytest.raises(ConfigError, match="rate_hz"):
        daemon_grid(cfg)


def test_held_clock_stands_still_then_runs_on_from_where_it_stood():
    from hal.sim.bench import HeldClock

    class Wall:
        t = 100.0

        def now(self) -> float:
            return self.t

    wall = Wall()
    clock = HeldClock(wall)  # type: ignore[arg-type]
    wall.t = 105.0
    assert clock.now() == 100.0 and not clock.running
    assert clock.release() == 105.0
    wall.t = 107.5
    assert clock.now() == pytest.approx(102.5) and clock.running
    clock.release()  # a second release changes nothing
    assert clock.now() == pytest.approx(102.5)


@pytest.mark.parametrize("mode", ["freeze", "dropout"])
def test_a_frozen_or_dropped_out_sensor_behind_can_is_seen_by_the_daemon(
    mode: str, tmp_path: Path
) -> None:
    """A frozen ECU repeats its frame (same counter, same payload), a dropped-out one sends
    nothing: the daemon's CAN backend finds the deflection stale during the fault, the other
    channels healthy, and the deflection healthy again after it. Every period the plant ran
    during the fault (its record says which: a loaded machine skips some) sent the faulty frame,
    and the daemon got each repeat."""
    from hal.sim.params import ChannelFaultParams, FaultsParams

    start_s, duration_s = 0.4, 0.4
    fault = ChannelFaultParams(mode=mode, start_s=start_s, duration_s=duration_s, dropout_rate=1.0)
    sim = SimSeatParams(seed=6, faults=FaultsParams(deflection=fault))
    can = _can()
    record = os.fspath(tmp_path / "plant.csv")
    # the daemon's side first: the plant's clock runs from its open (no command to wait for),
    # and the fault is on that clock; a first CAN open in a process (cantools, the DBC) takes
    # seconds on a loaded machine, which would carry the plant past the fault unobserved
    ctx = BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01)
    sensors = create("sensors", "can", can, ctx)
    sensors.open()
    # the plant's thread at SCHED_FIFO, as the bench runs it (``--realtime-priority``): what is
    # judged is a sender's timing, and a sender preempted past a period by CPU-bound neighbours
    # sends bunched frames that E2E rightly refuses (10 within 8 periods: too fast for one
    # sender; early copies: a counter run too long); without CAP_SYS_NICE it logs and goes on
    params = PlantParams(wait_for_command=False, record_path=record, realtime_priority=FIFO)
    plant = BenchPlant(sim, can, None, params)
    seen: list[tuple[float, Health, Health]] = []
    try:
        plant.open()
        # until the test has seen the deflection healthy again after the fault (a frame kind
        # that timed out takes a few good frames to be valid again), or a hang
        thread, summary = _run_in_thread(plant)
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline and not any(
            t > 0.95 and h == Health.OK for t, h, _ in seen
        ):
            s = sensors.read()
            with plant._lock:
                plant_t = plant.seat.plant_time_s
            seen.append((plant_t, s.channel_health("deflection"), s.channel_health("seat_acc")))
            time.sleep(0.004)
        _stop(plant, thread)
        sensors.read()  # the frames sent before the stop
        d = sensors.diagnostics()
    finally:
        plant.close()
        sensors.close()
    before = [h for t, h, _ in seen if 0.15 < t < 0.35]
    during = [h for t, h, _ in seen if 0.48 < t < 0.78]  # past the 30 ms freshness timeout
    after = [h for t, h, _ in seen if t > 0.95]
    assert Health.OK in before and Health.OK in after, [(round(t, 3), h.name) for t, h, _ in seen]
    assert during and Health.OK not in during, sorted(set(during))
    assert Health.OK in [a for t, _, a in seen if 0.48 < t < 0.78]  # the IMU frame carries on
    ran = [r["plant_t_s"] for r in _read_csv(record)]
    faulty = sum(start_s <= t < start_s + duration_s for t in ran)  # periods in the fault
    assert faulty > 0 and len(ran) == summary["cycles"]
    if mode == "freeze":
        assert abs(summary["can_frames_frozen"] - faulty) <= 1  # (a step on the boundary)
        # each repeat reached the daemon as such, or as a copy come too soon (frames the
        # loaded plant sent late arrive bunched: E2E discards such a copy as early)
        rep, early = d["LASER_DEFLECTION.repeated"], d["LASER_DEFLECTION.early"]
        assert 0 < rep <= summary["can_frames_frozen"] <= rep + early, d
        assert summary["can_frames_silent"] == 0
    else:
        assert abs(summary["can_frames_silent"] - faulty) <= 1
        assert summary["can_frames_frozen"] == 0
    # stale, not a second sender. E2E judges the frames' send times: a sender whose thread was
    # held up past a period sends bunched frames, which it rightly refuses (ten within eight
    # periods: more than one sender sends; a copy sooner than half a period: early, and a run
    # of them a wrong sequence). Such a verdict is accepted only when the plant's own record
    # shows that bunching: a frame goes out between a period's wake-up and its publishing end.
    laser = str({k: v for k, v in d.items() if k.startswith("LASER_DEFLECTION")})
    assert d["LASER_DEFLECTION.conflicts"] == 0, laser  # no timing makes a second payload
    if d["LASER_DEFLECTION.invalid_episodes"]:
        rec = _read_csv(record)
        wake, pub, period = [r["wake_mono_s"] for r in rec], [r["pub_mono_s"] for r in rec], 0.01
        too_fast = any(wake[i + 9] - pub[i] < 8 * period for i in range(len(rec) - 9))
        early = any(wake[i + 1] - pub[i] < 0.5 * period for i in range(len(rec) - 1))
        assert too_fast or early, f"INVALID without a bunched sender: {laser}"


def test_rheostat_on_can_takes_every_command_as_it_arrives_and_logs_it(tmp_path):
    can = _can()
    record = os.fspath(tmp_path / "plant.csv")
    plant = BenchPlant(SimSeatParams(seed=5), can, None, PlantParams(record_path=record))
    plant.open()
    thread, _summary = _run_in_thread(plant)
    ctx = BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01)
    drive = create("rheostat", "can", can, ctx)
    drive.open()
    try:
        time.sleep(0.05)
        for angle in (30.0, 31.0, 32.5):  # a burst within one period: each one is taken
            drive.command_angle(angle)
            time.sleep(0.002)
        assert _wait(lambda: plant.seat.commanded_angle_deg == pytest.approx(32.5))
    finally:
        drive.close()
        _stop(plant, thread)
        plant.close()
    from hal.sim.bench import can_commands_path

    log = _read_csv(can_commands_path(record))
    assert [r["angle_deg"] for r in log] == pytest.approx([30.0, 31.0, 32.5])
    assert [r["seq"] for r in log] == [0.0, 1.0, 2.0]  # the alive counters
    assert all(b["rx_mono_s"] >= a["rx_mono_s"] for a, b in itertools.pairwise(log))
    assert plant.commands == 3


def test_the_rheostat_on_can_takes_no_command_from_two_commanders():
    from hal.can.e2e import INVALID

    can = _can()
    plant = BenchPlant(SimSeatParams(seed=5), can, None, PlantParams())
    plant.open()
    thread, _summary = _run_in_thread(plant)
    ctx = BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01)
    a = create("rheostat", "can", can, ctx)
    b = create("rheostat", "can", can, BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01))
    a.open()
    b.open()
    try:

        def both(angle_b: float) -> None:  # each daemon reports the other (HalIOError)
            with contextlib.suppress(HalIOError):
                a.command_angle(20.0)
            with contextlib.suppress(HalIOError):
                b.command_angle(angle_b)

        for i in range(6):  # two daemons, each with its own counter, interleaved
            both(80.0 + i)
            time.sleep(0.005)
        assert _wait(lambda: plant.node.command_state == INVALID)
        taken = plant.commands
        both(90.0)
        time.sleep(0.05)
        assert plant.commands == taken  # neither is followed while both send
        assert plant.node.commands_refused >= 2
    finally:
        a.close()
        b.close()
        _stop(plant, thread)
        plant.close()


@pytest.mark.parametrize("mode", ["freeze", "dropout"])
def test_the_seats_preview_goes_out_on_can_and_its_faults_reach_the_daemon_as_stale(
    mode: str, tmp_path: Path
) -> None:
    """With a preview on the simulated seat and on the CAN section, the plant sends PREVIEW
    every period: the daemon's CAN backend reads the floor ahead with the seat's lead, OK; a
    frozen or dropped-out preview sensor reaches it as a STALE preview while every control
    channel stays healthy, and the preview is OK again after the fault."""
    from hal.can.params import PREVIEW_SIGNAL, CanSignalsParams
    from hal.sim.params import ChannelFaultParams, FaultsParams, PreviewParams

    fault = ChannelFaultParams(mode=mode, start_s=0.4, duration_s=0.4, dropout_rate=1.0)
    sim = SimSeatParams(
        seed=6,
        preview=PreviewParams(enabled=True, lead_s=0.15),
        faults=FaultsParams(preview=fault),
    )
    can = dataclasses.replace(_can(), signals=CanSignalsParams(preview=PREVIEW_SIGNAL))
    ctx = BuildContext(clock=WallClock(spin_s=0.0), period_s=0.01)
    sensors = create("sensors", "can", can, ctx)
    sensors.open()  # first (cantools, the DBC): see the fault test above
    params = PlantParams(wait_for_command=False, realtime_priority=FIFO)
    plant = BenchPlant(sim, can, None, params)
    seen: list[tuple[float, Any]] = []
    try:
        plant.open()
        thread, summary = _run_in_thread(plant)
        deadline = time.monotonic() + HANG_S
        while time.monotonic() < deadline and not any(
            t > 0.95 and s.preview.health == Health.OK for t, s in seen
        ):
            s = sensors.read()
            with plant._lock:
                plant_t = plant.seat.plant_time_s
            seen.append((plant_t, s))
            time.sleep(0.004)
        _stop(plant, thread)
        d = sensors.diagnostics()
    finally:
        plant.close()
        sensors.close()
    before = [s.preview for t, s in seen if 0.15 < t < 0.35]
    during = [s.preview.health for t, s in seen if 0.48 < t < 0.78]
    after = [s.preview.health for t, s in seen if t > 0.95]
    ok = [p for p in before if p.health == Health.OK]
    assert ok and Health.OK in after, [(round(t, 3), s.preview) for t, s in seen]
    # the seat's lead, less the frame's age when read (within the 30 ms freshness timeout)
    assert all(abs(p.floor_vel_mps) < 2.0 and 0.119 < p.lead_s <= 0.1505 for p in ok)
    assert during and Health.OK not in during, sorted(set(during))
    assert Health.STALE in during
    # the control channels carry on through the preview's fault
    assert any(s.healthy for t, s in seen if 0.48 < t < 0.78)
    assert d["PREVIEW.received"] > 0 and d["PREVIEW.conflicts"] == 0
    key = "can_frames_frozen" if mode == "freeze" else "can_frames_silent"
    assert summary[key] > 0
