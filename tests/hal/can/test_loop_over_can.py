"""The control loop with its sensors and rheostat on CAN (python-can virtual, virtual time):
a run of corrupted frames takes the control channels stale, the loop fails safe and logs it,
then control resumes; the seat side receives every command."""

from __future__ import annotations

import math

import can

from hal.base import Health, Preview, VirtualClock
from hal.can.backend import create
from hal.can.node import SeatCanNode
from hal.registry import BuildContext
from regenctl.runtime import app
from regenctl.runtime.config import Config
from regenctl.runtime.control.mapping import Branch
from regenctl.runtime.telemetry.schema import FAULT_AUX

from .conftest import make_params, make_preview_params
from .test_bus_errors import RecordingLog

PERIOD = 0.01


def _publish(node: SeatCanNode, state: dict, **extra: object) -> None:
    """The seat of these tests: a 1.5 Hz sine, an ideal rheostat at the last command."""
    t = state["k"] * PERIOD
    w = 2 * math.pi * 1.5
    node.publish(
        deflection_m=0.01 * math.sin(w * t),
        seat_acc_mps2=-0.01 * w * w * math.sin(w * t),
        base_acc_mps2=0.3 * math.sin(w * t),
        current_a=0.1 + 0.05 * math.cos(w * t),
        voltage_v=2.0 + math.cos(w * t),
        rheostat_angle_deg=state["angle"],
        **extra,  # type: ignore[arg-type]
    )


def _rig(params, options=None):
    """The daemon's CAN side (the sensors and rheostat backends of ``params``, built with the
    context ``options``), the seat's node, and a loop with the default controller over them
    in virtual time with a recording log: (clock, log, sensors, drive, node, loop)."""
    cfg = Config()
    clock = VirtualClock(0.0)
    log = RecordingLog()
    ctx = BuildContext(clock=clock, period_s=PERIOD, log=log, options=options or {})
    sensors = create("sensors", params, ctx)
    drive = create("rheostat", params, ctx)
    node = SeatCanNode(params)
    controller = app.build_controller(cfg, app.build_law(cfg))
    loop = app.build_loop(cfg, sensors, drive, controller, clock, None, log, realtime=False)
    return clock, log, sensors, drive, node, loop


def _run_confirmed(loop, node, sensors, drive, clock, publish, seconds: float = 4.0):
    """Open the seat node and the daemon's CAN side, publish each frame's E2E reference and its
    confirmation a period later (so the first cycle is healthy), run the loop, close all."""
    node.open()
    sensors.open()
    drive.open()
    try:
        publish()  # the E2E reference of each frame ...
        sensors.read()
        clock.advance(PERIOD)
        publish()  # ... and its confirmation: the first cycle is healthy
        return loop.run(seconds)
    finally:
        drive.close()
        sensors.close()
        node.close()


def test_loop_fails_safe_on_corrupted_frames_and_resumes() -> None:
    clock, log, sensors, drive, node, loop = _rig(make_params())
    state = {"angle": 100.0, "k": 0}
    snaps = []
    commands = []

    def publish() -> None:
        _publish(node, state)

    def after_cycle(snap) -> None:
        snaps.append(snap)
        cmd = node.poll_command()
        if cmd is not None:
            commands.append(cmd)
            state["angle"] = cmd  # an ideal rheostat
        state["k"] += 1
        if state["k"] == 150:
            node.inject("IMU_ACCEL", "corrupt", count=20)
        publish()

    loop.after_cycle = after_cycle
    result = _run_confirmed(loop, node, sensors, drive, clock, publish)
    assert result.cycles == 400 and result.missed_deadlines == 0
    fault = [s for s in snaps[150:175] if s.branch == Branch.FAIL_SAFE]
    assert len(fault) >= 15
    # stale once the timeout passed; then INVALID (20 corrupted frames are more than the E2E
    # window tolerates) until e2e.recovery_frames good frames
    assert all(s.health[1] in (Health.STALE, Health.INVALID) for s in fault)
    assert {s.health[1] for s in fault} == {Health.STALE, Health.INVALID}
    before = snaps[50:150]
    after = snaps[200:]
    assert not any(s.branch == Branch.FAIL_SAFE for s in before + after)
    assert all(not any(s.health) for s in after)
    assert len(commands) == 400  # every cycle's command reached the seat side
    assert sensors.diagnostics()["IMU_ACCEL.corrupted"] == 20
    names = [e for _, e, _ in log.events]
    assert "can_bus_error" not in names
    events = [(e, kw) for _, e, kw in log.events if e.startswith("fault")]
    assert [(e, kw["fault"]) for e, kw in events] == [
        ("fault", "unhealthy_sample"),
        ("fault_cleared", "unhealthy_sample"),
    ]
    assert events[0][1]["channels"] == ["seat_acc", "base_acc"]


class FlakyVirtualBus(can.BusABC):
    """A python-can virtual bus that can be made to fail like an unplugged adapter."""

    fail = False  # class-wide: the re-opened bus fails too while set

    def __init__(self, channel: str, **kwargs: object) -> None:
        super().__init__(channel=channel)
        self._bus = can.Bus(interface="virtual", channel=channel)

    def _recv_internal(self, timeout):
        if FlakyVirtualBus.fail:
            raise can.CanOperationError("adapter unplugged (test)")
        return self._bus.recv(timeout=timeout), False

    def send(self, msg, timeout=None):
        if FlakyVirtualBus.fail:
            raise can.CanOperationError("adapter unplugged (test)")
        self._bus.send(msg, timeout=timeout)

    def shutdown(self):
        self._bus.shutdown()
        super().shutdown()


def test_loop_rides_out_a_bus_failure_and_recovers_without_restart() -> None:
    flaky = {"can.bus_factory": lambda interface, channel, **kw: FlakyVirtualBus(channel)}
    _clock, log, sensors, drive, node, loop = _rig(make_params(recovery_interval_s=0.2), flaky)
    state = {"angle": 100.0, "k": 0}
    snaps = []

    def after_cycle(snap) -> None:
        snaps.append(snap)
        cmd = node.poll_command()
        if cmd is not None:
            state["angle"] = cmd
        state["k"] += 1
        if state["k"] == 150:
            FlakyVirtualBus.fail = True
        if state["k"] == 200:
            FlakyVirtualBus.fail = False
        sensors.session.link.wait_reopen()  # a re-open attempt finishes within the cycle
        _publish(node, state)

    loop.after_cycle = after_cycle
    FlakyVirtualBus.fail = False
    node.open()
    sensors.open()
    drive.open()
    try:
        _publish(node, state)
        result = loop.run(4.0)
        d = sensors.diagnostics()
    finally:
        FlakyVirtualBus.fail = False
        drive.close()
        sensors.close()
        node.close()
    assert result.cycles == 400 and result.missed_deadlines == 0
    down = snaps[152:195]
    assert all(s.branch == Branch.FAIL_SAFE for s in down)
    assert all(Health.STALE in s.health for s in down)
    assert not any(s.branch == Branch.FAIL_SAFE for s in snaps[300:])
    assert d["bus_state"] == "active" and d["error_episodes"] == 1
    assert d["reopens"] >= 2  # re-opened while the adapter was still failing, then for good
    names = [e for _, e, _ in log.events]
    assert names.count("can_bus_error") == 1 and names.count("can_bus_recovered") == 1
    assert result.faults.get("write_error", 0) >= 1 or any(
        kw.get("fault") == "write_error" for _, e, kw in log.events
    ), result.faults


def test_a_preview_gone_stale_mid_run_is_an_aux_fault_never_a_fail_safe_and_recovers() -> None:
    """The preview sender falls silent for half a second: the loop counts an ``aux_channel``
    fault (the preview's bit) in those cycles and logs it once, never fails safe for it, keeps
    its rate, and the fault clears when the PREVIEW frames come back."""
    clock, log, sensors, drive, node, loop = _rig(make_preview_params())
    state = {"angle": 100.0, "k": 0}
    snaps = []
    previews = []

    def publish() -> None:
        k = state["k"]
        silent = ("preview",) if 150 <= k < 200 else ()
        t = k * PERIOD
        _publish(node, state, preview=Preview(0.2 * math.cos(9.4 * (t + 0.1)), 0.1), silent=silent)

    def after_cycle(snap) -> None:
        snaps.append(snap)
        previews.append(sensors.session.receiver.sample(clock.now()).preview)
        cmd = node.poll_command()
        if cmd is not None:
            state["angle"] = cmd
        state["k"] += 1
        publish()

    loop.after_cycle = after_cycle
    result = _run_confirmed(loop, node, sensors, drive, clock, publish)
    assert result.cycles == 400 and result.missed_deadlines == 0
    assert result.fail_safe_cycles == 0  # the preview is no control channel
    assert not any(s.branch == Branch.FAIL_SAFE for s in snaps)
    assert all(not any(s.health) for s in snaps)  # the control channels never paid for it
    stale = snaps[155:199]
    assert all("aux_channel" in s.active_faults and s.fault == FAULT_AUX for s in stale)
    assert all(p is not None and p.health == Health.STALE for p in previews[155:199])
    assert not any(s.active_faults for s in snaps[5:148] + snaps[205:])
    assert all(p.health == Health.OK for p in previews[205:])
    assert 45 <= result.faults["aux_channel"] <= 55
    events = [(e, kw) for _, e, kw in log.events if e.startswith("fault")]
    assert [(e, kw["fault"]) for e, kw in events] == [
        ("fault", "aux_channel"),
        ("fault_cleared", "aux_channel"),
    ]
    assert events[0][1]["channels"] == ["preview"]
