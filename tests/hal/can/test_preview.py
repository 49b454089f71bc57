"""The preview channel on CAN (the PREVIEW frame -> ``Sample.preview``): value, preview time and
their own health (OK, STALE after its timeout, INVALID on SNA, a bad preview time or E2E
INVALID), never touching the control channels; a second sender and a replayed frame judged by
E2E like any frame; no preview channel without the config's signal or the DBC's frame."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import can
import pytest

from hal.base import CHANNELS, HalInitError, Health, Preview, VirtualClock
from hal.can.backend import create
from hal.can.node import SeatCanNode
from hal.can.params import PREVIEW_SIGNAL, CanParams, CanSignalsParams
from hal.registry import BuildContext

from .conftest import DBC, make_params, make_preview_params
from .test_backend import PERIOD, VALUES

LEAD = 0.12


class Rig:
    """The daemon's CAN sensors and the seat node (with a preview sensor) on one channel."""

    def __init__(self, params: CanParams) -> None:
        self.params = params
        self.clock = VirtualClock(100.0)
        self.sensors = create("sensors", params, BuildContext(clock=self.clock, period_s=PERIOD))
        self.node = SeatCanNode(params)
        self.node.open()
        self.sensors.open()
        self.k = 0

    def step(self, preview: Preview | str | None = "auto", **kw):
        """One period: the node publishes (with the preview ``preview``; "auto": a fresh one)."""
        self.clock.advance(PERIOD)
        self.k += 1
        if preview == "auto":
            preview = Preview(self.vel(self.k), LEAD)
        self.node.publish(**VALUES, preview=preview, **kw)  # type: ignore[arg-type]
        return self.sensors.read()

    @staticmethod
    def vel(k: int) -> float:
        return 0.5 * math.sin(0.3 * k)

    def close(self) -> None:
        self.sensors.close()
        self.node.close()


@pytest.fixture
def rig():
    r = Rig(make_preview_params())
    try:
        r.step()
        assert r.step().preview.health == Health.OK  # reference + confirmation
        yield r
    finally:
        r.close()


def test_fresh_previews_are_ok_with_their_value_and_preview_time(rig: Rig) -> None:
    for _ in range(5):
        s = rig.step()
        assert s.healthy
        assert s.preview.health == Health.OK
        assert s.preview.floor_vel_mps == pytest.approx(rig.vel(rig.k), abs=5e-5)
        assert s.preview.lead_s == pytest.approx(LEAD, abs=5e-4)


def test_a_silent_preview_sensor_is_stale_after_its_timeout_and_the_channels_stay_ok(
    rig: Rig,
) -> None:
    last = rig.vel(rig.k)
    seen = [rig.step(preview=None) for _ in range(4)]
    # up to the 0.03 s timeout's boundary (the third), then stale
    assert [s.preview.health for s in seen[:2]] == [Health.OK] * 2
    assert seen[3].preview.health == Health.STALE
    assert all(s.healthy for s in seen)  # never waited for, never the channels' fault
    assert seen[-1].preview.floor_vel_mps == pytest.approx(last, abs=5e-5)  # the last kept
    assert rig.step().preview.health == Health.STALE  # after a timeout: a new reference ...
    assert rig.step().preview.health == Health.OK  # ... confirmed by the next frame
    d = rig.sensors.diagnostics()
    assert d["PREVIEW.timeouts"] == 1 and d["LASER_DEFLECTION.timeouts"] == 0


def test_a_shorter_preview_timeout_is_its_own() -> None:
    p = make_preview_params()
    r = Rig(dataclasses.replace(p, timeouts=dataclasses.replace(p.timeouts, preview=0.015)))
    try:
        r.step()
        r.step()
        assert r.step(preview=None).preview.health == Health.OK
        s = r.step(preview=None)
        assert s.preview.health == Health.STALE and s.healthy
    finally:
        r.close()


@pytest.mark.parametrize(
    ("preview", "health"),
    [
        (Preview(math.nan, LEAD), Health.INVALID),  # SNA
        (Preview(0.3, LEAD, Health.INVALID), Health.INVALID),  # the sender's sensor failed
        (Preview(2.5, LEAD), Health.OUT_OF_RANGE),  # beyond the +-2 m/s span
        (Preview(0.3, math.nan), Health.INVALID),  # a preview of no known time
        (Preview(0.3, -0.05), Health.INVALID),  # ... of the past
        (Preview(0.3, 2.5), Health.INVALID),  # ... beyond the 2 s span
    ],
)
def test_sna_a_bad_value_or_preview_time_makes_the_preview_unhealthy(
    rig: Rig, preview: Preview, health: Health
) -> None:
    s = rig.step(preview=preview)
    assert s.preview.health == health
    assert s.healthy
    if health == Health.INVALID and math.isnan(preview.floor_vel_mps):
        assert math.isnan(s.preview.floor_vel_mps)
    assert rig.step().preview.health == Health.OK  # the next good frame is good again


def test_a_frozen_preview_sensor_goes_stale(rig: Rig) -> None:
    seen = [rig.step(frozen=("preview",)) for _ in range(4)]
    assert seen[-1].preview.health == Health.STALE
    assert all(s.healthy for s in seen)
    assert rig.sensors.diagnostics()["PREVIEW.repeated"] == 4


def test_a_second_preview_sender_makes_it_invalid_never_good_and_it_recovers(rig: Rig) -> None:
    spoofer = SeatCanNode(rig.params)
    spoofer.open()
    try:
        spoofer.codec.withdraw("PREVIEW", (rig.node.codec.next_counter("PREVIEW") + 8) & 15)
        seen = []
        for _ in range(5):  # each period: the real frame, then the spoofer's of 1.9 m/s
            rig.clock.advance(PERIOD)
            rig.k += 1
            rig.node.publish(**VALUES, preview=Preview(rig.vel(rig.k), LEAD))
            spoofer.send_frame("PREVIEW", {"PreviewFloorVel": 1.9, "PreviewLead": LEAD})
            seen.append(rig.sensors.read())
    finally:
        spoofer.close()
    assert seen[-1].preview.health == Health.INVALID
    assert all(s.healthy for s in seen)  # the control channels' frames are untouched
    assert not any(
        s.preview.health == Health.OK and s.preview.floor_vel_mps == pytest.approx(1.9)
        for s in seen
    )
    d = rig.sensors.diagnostics()
    assert d["PREVIEW.invalid_episodes"] == 1 and d["PREVIEW.e2e"].startswith("INVALID")
    recovery = [rig.step().preview.health for _ in range(10)]  # e2e.recovery_frames
    assert recovery == [Health.INVALID] * 9 + [Health.OK]


def test_a_replayed_preview_frame_is_never_taken_as_new(rig: Rig) -> None:
    tap = can.Bus(interface="virtual", channel=rig.params.channel)
    try:
        rig.step()
        captured = [m for m in iter(lambda: tap.recv(timeout=0), None) if m.arbitration_id == 0x150]
        assert len(captured) == 1
        old = captured[0]
        rig.step()
        rig.step()
        rig.clock.advance(PERIOD)
        tap.send(can.Message(arbitration_id=0x150, data=old.data, is_extended_id=False))
        s = rig.sensors.read()
    finally:
        tap.shutdown()
    assert s.preview.health != Health.OK  # an old counter: a wrong sequence
    assert s.healthy
    assert rig.sensors.diagnostics()["PREVIEW.wrong_sequence"] == 1


def test_without_a_preview_signal_the_sample_has_no_preview() -> None:
    p = make_params()  # the default: a vehicle without a preview sensor
    assert p.signals.preview == ""
    r = Rig(p)
    try:
        for _ in range(3):
            s = r.step()  # the node has no preview channel either: it sends no PREVIEW
        assert s.preview is None and s.healthy
        assert r.sensors.diagnostics()["PREVIEW.received"] == 0
    finally:
        r.close()


def _dbc_without_preview(tmp_path: Path) -> str:
    text = Path(DBC).read_text()
    text = re.sub(r"\nBO_ 336 PREVIEW:.*?\n\n", "\n\n", text, flags=re.S)
    text = "\n".join(ln for ln in text.split("\n") if " 336 " not in ln) + "\n"
    path = tmp_path / "seat-no-preview.dbc"
    path.write_text(text)
    return str(path)


def test_a_dbc_without_the_preview_frame_serves_a_vehicle_without_a_preview(
    tmp_path: Path,
) -> None:
    r = Rig(make_params(dbc=_dbc_without_preview(tmp_path)))
    try:
        assert "PREVIEW" not in r.node.codec.by_name
        for _ in range(3):
            s = r.step()  # the node has nothing to send it in
        assert s.preview is None and s.healthy
    finally:
        r.close()


@pytest.mark.parametrize(
    ("signals", "key", "what"),
    [
        (
            {"preview": "FRONT_AXLE.Velocity", "preview_lead": "FRONT_AXLE.Lead"},
            "preview",
            "no frame 'FRONT_AXLE'",
        ),
        ({"preview": "PREVIEW.FloorVel"}, "preview", "no measured signal 'FloorVel'"),
        (
            {"preview": PREVIEW_SIGNAL, "preview_lead": "PREVIEW.Lead"},
            "preview_lead",
            "no measured signal 'Lead'",
        ),
        ({"deflection": "LASER_DEFLECTION.Nope"}, "deflection", "no measured signal 'Nope'"),
    ],
)
def test_a_signal_not_in_the_dbc_is_one_error_naming_the_file_and_key(
    signals: dict, key: str, what: str
) -> None:
    p = make_params(signals=CanSignalsParams(**signals))
    with pytest.raises(HalInitError) as err:
        create("sensors", p, BuildContext(clock=VirtualClock(), period_s=PERIOD))
    msg = str(err.value)
    assert msg.startswith(f"{DBC}: hal.can.signals.{key}: ") and what in msg


def test_a_preview_named_with_a_dbc_without_its_frame_is_an_error(tmp_path: Path) -> None:
    p = make_preview_params(dbc=_dbc_without_preview(tmp_path))
    with pytest.raises(HalInitError, match=r"hal\.can\.signals\.preview: .*no frame 'PREVIEW'"):
        create("sensors", p, BuildContext(clock=VirtualClock(), period_s=PERIOD))


def test_the_preview_frame_is_not_one_a_frame_driven_cycle_waits_for(rig: Rig) -> None:
    waits = {rig.node.codec.frames[fid].name for fid in rig.sensors.wake_frames}
    assert waits == {"LASER_DEFLECTION", "IMU_ACCEL", "LOAD_POWER", "RHEO_STATUS"}
    assert len(CHANNELS) == 6


def test_a_receive_filter_without_the_preview_frame_is_an_error() -> None:
    p = make_preview_params(receive_ids=(0x110, 0x120, 0x130, 0x140))
    with pytest.raises(HalInitError, match=r"receive_ids: the preview's frame PREVIEW \(0x150\)"):
        create("sensors", p, BuildContext(clock=VirtualClock(), period_s=PERIOD))
    p = make_preview_params(receive_ids=(0x110, 0x120, 0x130, 0x140, 0x150))
    create("sensors", p, BuildContext(clock=VirtualClock(), period_s=PERIOD))  # builds


def test_a_preview_not_renewed_this_period_tells_the_floor_at_the_time_it_meant(
    rig: Rig,
) -> None:
    s = rig.step()
    assert s.preview.lead_s == pytest.approx(LEAD, abs=5e-4)
    at = s.t_s + s.preview.lead_s  # the time its floor velocity is for
    later = rig.step(preview=None)  # the sender's next frame is lost: within the timeout
    assert later.preview.health == Health.OK
    assert later.preview.floor_vel_mps == s.preview.floor_vel_mps
    assert later.t_s + later.preview.lead_s == pytest.approx(at, abs=1e-9)  # not a period on
    assert later.preview.lead_s == pytest.approx(LEAD - PERIOD, abs=5e-4)


def test_a_frame_whose_preview_time_has_passed_is_stale(rig: Rig) -> None:
    rig.step(preview=Preview(0.3, 0.015))
    assert rig.step(preview=None).preview.health == Health.OK  # 5 ms ahead still
    s = rig.step(preview=None)  # 20 ms after a frame for 15 ms ahead: in the past
    assert s.preview.health == Health.STALE and s.healthy
