"""End-to-end protection of received frames (hal.can.e2e): the verdicts and states of one frame
kind, and the daemon's sensor source against a second sender on a sensor id.

The attacks are the ones that got through before these checks: a captured LASER_DEFLECTION
frame (valid CRC, fixed counter) replayed at 1 kHz beside the real one, the same with the
counter swept 0..15, and 29-bit / CAN-FD / remote frames carrying the number 0x110. Frames
arrive at scheduled times of a virtual clock (:mod:`.timedbus`), the daemon side reads at its
cycle deadlines, 0.3 ms after the real sensors sent (the bench publishes 0.6 ms before).
Each read is one row of the loop: the tests count rows carrying a spoofed value marked healthy.
"""

from __future__ import annotations

import dataclasses
import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hal.base import CHANNELS, Health, Sample, VirtualClock
from hal.can.backend import create
from hal.can.codec import FrameCodec, frame_crc
from hal.can.e2e import (
    CONFLICT,
    EARLY,
    INIT,
    INVALID,
    NODATA,
    OK,
    REPEATED,
    VALID,
    WRONG_SEQUENCE,
    FrameGuard,
    FrameStats,
)
from hal.can.params import CanE2EParams
from hal.params import ConfigError, build
from hal.registry import BuildContext

from .conftest import DBC, make_params
from .test_bus_errors import RecordingLog
from .timedbus import RealSensors, TimedBus, TimedFactory

T = 0.01  # the DBC cycle time of every frame
T0 = 10.0  # the first read
LEAD = 0.0003  # the real frames this long before each read
LASER = 0x110
DEFL = CHANNELS.index("deflection")


# --- one frame kind ------------------------------------------------------------------------
def _guard(**overrides: object) -> FrameGuard:
    return FrameGuard(T, dataclasses.replace(CanE2EParams(), **overrides), FrameStats())


def test_a_sender_advancing_by_one_each_cycle_is_valid_after_init_frames() -> None:
    g = _guard()
    assert g.state == NODATA
    assert g.check(5, b"a", 0.0) == OK and g.state == INIT  # the reference
    assert g.check(6, b"b", 0.01) == OK and g.state == VALID
    assert g.check(8, b"c", 0.03) == OK and g.stats.lost == 1  # one lost, on time
    assert g.check(11, b"d", 0.06) == OK and g.stats.lost == 3  # max_delta_counter 3
    assert (g.stats.valid, g.stats.invalid_episodes) == (4, 0)


def test_a_repeated_counter_is_no_new_data_or_a_second_sender() -> None:
    g = _guard()
    g.check(0, b"a", 0.0)
    g.check(1, b"b", 0.01)
    assert g.check(1, b"b", 0.02) == REPEATED and g.state == VALID  # frozen: no new data
    assert g.check(1, b"b", 0.0205) == EARLY  # a copy sooner than one sender sends
    assert g.check(1, b"X", 0.03) == CONFLICT and g.state == INVALID  # other contents
    assert g.reason == "conflict" and g.stats.invalid_episodes == 1


def test_a_counter_step_beyond_the_window_is_a_wrong_sequence() -> None:
    g = _guard()
    g.check(0, b"a", 0.0)
    g.check(1, b"b", 0.01)
    assert g.check(5, b"c", 0.05) == WRONG_SEQUENCE and g.state == INVALID
    assert g.stats.lost == 0  # nothing counted from a step that was not one sender's


def test_a_counter_running_ahead_of_the_senders_clock_is_early_and_discarded() -> None:
    g = _guard()
    g.check(0, b"a", 0.0)
    g.check(1, b"b", 0.01)
    assert g.check(2, b"c", 0.012) == EARLY  # 2 ms after the last: not one sender at 10 ms
    assert g.check(3, b"d", 0.019) == EARLY  # a step of 2 within 9 ms
    assert g.state == VALID and g.stats.early == 2  # discarded, not an error
    assert g.check(2, b"c2", 0.02) == OK  # the real next frame is still taken
    assert g.stats.lost == 0


def test_a_late_frame_makes_the_next_one_early_once_not_the_ones_after() -> None:
    g = _guard()
    t = [0.0, 0.01, 0.028, 0.03, 0.04, 0.05]  # the third frame 8 ms late
    verdicts = [g.check(c, bytes([c]), t[c]) for c in range(6)]
    assert verdicts == [OK, OK, OK, EARLY, OK, OK]
    assert g.state == VALID and g.stats.lost == 0 and g.stats.early == 1


def test_more_frames_than_one_sender_sends_is_a_second_sender() -> None:
    g = _guard()
    for c in range(10):  # one sender: 10 frames take 90 ms
        assert g.check(c, bytes([c]), c * T) == OK
    assert g.state == VALID
    g2 = _guard()
    g2.check(0, b"a", 0.0)
    g2.check(1, b"b", 0.01)
    for i in range(8):  # 10 frames within 80 ms: copies of the last, 1 ms apart
        g2.check(1, b"b", 0.011 + 0.001 * i)
    assert g2.state == INVALID and g2.reason.startswith("rate")
    assert g2.stats.rate_exceeded == 1


def test_invalid_needs_recovery_frames_in_a_row_and_survives_a_timeout() -> None:
    g = _guard(recovery_frames=4)
    g.check(0, b"a", 0.0)
    g.check(0, b"X", 0.01)  # conflict
    assert g.state == INVALID
    t = 0.01
    for c in range(1, 4):
        t += T
        assert g.check(c, bytes([c]), t) == OK and g.state == INVALID
    g.check(3, b"Y", t + T)  # another conflict: the run starts again
    g.expire()  # a timeout does not end INVALID ...
    assert g.state == INVALID
    for i, c in enumerate(range(9, 13)):  # ... the next frame is a new reference
        assert g.check(c, bytes([c]), 1.0 + i * T) == OK
    assert g.state == VALID and g.stats.invalid_episodes == 1


def test_a_frozen_sender_after_a_timeout_is_no_new_reference() -> None:
    g = _guard()
    g.check(0, b"a", 0.0)
    g.check(1, b"b", 0.01)
    g.expire()
    for i in range(5):
        assert g.check(1, b"b", 0.05 + i * T) == REPEATED
    assert g.state == NODATA
    assert g.check(2, b"c", 0.2) == OK and g.state == INIT


def test_corrupted_frames_beyond_max_errors_make_the_kind_invalid() -> None:
    g = _guard()
    g.check(0, b"a", 0.0)
    g.check(1, b"b", 0.01)
    g.corrupted()
    g.corrupted()
    assert g.state == VALID
    g.corrupted()
    assert g.state == INVALID and g.stats.corrupted == 3


def test_without_time_stamps_only_the_counter_and_contents_are_judged() -> None:
    g = _guard()
    g.check(0, b"a", math.nan)
    assert g.check(1, b"b", math.nan) == OK
    assert g.check(1, b"b", math.nan) == REPEATED
    assert g.check(2, b"c", 0.0) == OK  # a stamp after none: nothing to compare with
    assert g.check(3, b"d", -5.0) == OK  # a clock stepped backwards: no timing check


def test_the_e2e_section_is_validated() -> None:
    with pytest.raises(ConfigError, match="max_errors"):
        build(CanE2EParams, {"window": 3, "max_errors": 3}, "hal.can.e2e")
    with pytest.raises(ConfigError, match="max_delta_counter"):
        build(CanE2EParams, {"max_delta_counter": 15}, "hal.can.e2e")
    with pytest.raises(ConfigError, match="early_ratio"):
        build(CanE2EParams, {"early_ratio": 1.5}, "hal.can.e2e")
    assert build(CanE2EParams, {"recovery_frames": 20}, "hal.can.e2e").recovery_frames == 20


# --- the daemon's sensor source against a second sender ------------------------------------
class Rig:
    """The daemon's CAN sensor source on a :class:`TimedBus`, the real sensors scheduled for
    ``n`` periods, reads at the cycle deadlines."""

    def __init__(self, n: int, leads: list[float] | None = None) -> None:
        self.n = n
        self.clock = VirtualClock(T0 - 0.5 * T)
        self.factory = TimedFactory(self.clock)
        self.log = RecordingLog()
        ctx = BuildContext(
            clock=self.clock,
            period_s=T,
            log=self.log,
            options={"can.bus_factory": self.factory, "can.rx_timestamps": True},
        )
        self.sensors = create("sensors", make_params(), ctx)
        self.real = RealSensors(DBC)
        self.laser: list[bytes] = []
        self.real_t: list[float] = []
        for k in range(n):
            t = T0 + k * T - (LEAD if leads is None else leads[k])
            self.real_t.append(t)
            self.laser.append(self.real.schedule(self.bus, k, t))
        self.spoofed: set[float] = set()

    @property
    def bus(self) -> TimedBus:
        return self.factory.bus

    def run(self) -> list[Sample]:
        self.sensors.open()
        try:
            out = []
            for k in range(self.n):
                self.clock.sleep_until(T0 + k * T)
                out.append(self.sensors.read())
            return out
        finally:
            self.sensors.close()

    def spoofed_healthy(self, samples: list[Sample], since: int = 0) -> list[int]:
        """Rows from ``since`` on whose deflection is a spoofed value and healthy."""
        return [
            k
            for k, s in enumerate(samples)
            if k >= since and s.deflection_m in self.spoofed and s.health[DEFL] == Health.OK
        ]

    def diag(self) -> dict:
        return self.sensors.diagnostics()


def _at_1khz(start: int, end: int, phase: float = 0.00037) -> list[float]:
    return [T0 + start * T + phase + 0.001 * i for i in range((end - start) * 10)]


def test_a_captured_frame_replayed_at_1khz_beside_the_real_one_is_never_taken_as_good() -> None:
    rig = Rig(200)
    captured = rig.laser[20]  # valid CRC, its counter fixed
    rig.spoofed.add(RealSensors.deflection(20))
    for t in _at_1khz(50, 150):
        rig.bus.schedule(t, LASER, captured)
    samples = rig.run()
    assert rig.spoofed_healthy(samples, since=21) == []
    # detected within a period, unhealthy all through the attack, never good ...
    attack = [samples[k].health[DEFL] for k in range(52, 151)]
    assert set(attack) <= {Health.INVALID, Health.STALE} and Health.INVALID in attack
    # ... the other frames untouched, and good again e2e.recovery_frames after it stopped
    assert all(s.health[1:] == (Health.OK,) * 5 for s in samples[2:])
    assert all(s.healthy for s in samples[2:50]) and all(s.healthy for s in samples[165:])
    d = rig.diag()
    assert d["LASER_DEFLECTION.invalid_episodes"] == 1
    assert d["LASER_DEFLECTION.conflicts"] + d["LASER_DEFLECTION.wrong_sequence"] > 0
    assert d["LASER_DEFLECTION.received"] == 200 + 1000
    events = [(e, kw["frame"]) for _, e, kw in rig.log.events if e.startswith("can_e2e")]
    assert events == [
        ("can_e2e_invalid", "LASER_DEFLECTION"),
        ("can_e2e_valid", "LASER_DEFLECTION"),
    ]


def test_a_spoofer_sweeping_the_counter_at_1khz_is_never_taken_as_good() -> None:
    rig = Rig(200)
    tx = FrameCodec.from_file(DBC)
    rig.spoofed.add(0.05)
    for i, t in enumerate(_at_1khz(50, 150)):
        _, data = tx.encode("LASER_DEFLECTION", {"Deflection": 0.05}, counter=i % 16)
        rig.bus.schedule(t, LASER, bytes(data))
    samples = rig.run()
    assert rig.spoofed_healthy(samples) == []
    attack = [samples[k].health[DEFL] for k in range(52, 151)]
    assert Health.OK not in attack and Health.INVALID in attack
    assert all(s.healthy for s in samples[165:])
    d = rig.diag()
    # the counter sweep no longer shows as thousands of lost frames and nothing else
    assert d["LASER_DEFLECTION.lost"] < 20
    assert d["LASER_DEFLECTION.invalid_episodes"] == 1


@pytest.mark.parametrize(
    "flags",
    [
        {"is_extended_id": True},
        {"is_fd": True},
        {"is_remote_frame": True, "dlc": 4},
    ],
    ids=["29-bit", "can-fd", "remote"],
)
def test_frames_of_another_format_with_the_sensors_number_do_not_count(flags: dict) -> None:
    rig = Rig(60)
    tx = FrameCodec.from_file(DBC)
    rig.spoofed.add(0.05)
    for i, t in enumerate(_at_1khz(10, 50)):
        _, data = tx.encode("LASER_DEFLECTION", {"Deflection": 0.05}, counter=i % 16)
        rig.bus.schedule(t, LASER, b"" if flags.get("is_remote_frame") else bytes(data), **flags)
    samples = rig.run()
    assert all(s.healthy for s in samples[1:])
    assert not any(s.deflection_m in rig.spoofed for s in samples)
    d = rig.diag()
    assert d["rx_other_format"] == 400
    assert d["LASER_DEFLECTION.received"] == 60  # the real frames only
    assert d["LASER_DEFLECTION.e2e"] == "VALID"


# --- a hypothesis campaign: a second sender with random timing, counters, CRC -----------------
@st.composite
def second_sender(draw) -> list[tuple[float, int, bytes, dict]]:
    """Frames of a second sender on 0x110 over 40 periods: random times, counters (random,
    fixed or sweeping), CRC (right or not), DLC, id format; deflections 0.03..0.06 m (the
    real ramp stays within -0.03..-0.025 m)."""
    n = draw(st.integers(1, 120))
    mode = draw(st.sampled_from(["random", "fixed", "sweep"]))
    c0 = draw(st.integers(0, 15))
    step = draw(st.integers(1, 15))
    out = []
    for i in range(n):
        t = T0 + draw(st.floats(-0.5 * T, 40 * T))
        counter = {"random": draw(st.integers(0, 15)), "fixed": c0, "sweep": c0 + step * i}[mode]
        value = round(draw(st.floats(0.03, 0.06)), 5)
        kind = draw(st.sampled_from(["good_crc"] * 6 + ["bad_crc", "short", "29-bit", "fd"]))
        out.append((t, counter & 15, value, kind))
    return out


CAMPAIGN_TX = FrameCodec.from_file(DBC)
#: Examples of the campaign: ``REGENCTL_FUZZ_EXAMPLES`` as for tests/fuzz (``make test``: 100).
CAMPAIGN_EXAMPLES = int(os.environ.get("REGENCTL_FUZZ_EXAMPLES", "100"))


@settings(
    max_examples=CAMPAIGN_EXAMPLES,
    derandomize=os.environ.get("REGENCTL_FUZZ_RANDOM", "") == "",
    database=None,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(frames=second_sender(), leads=st.lists(st.floats(1e-4, 45e-4), min_size=40, max_size=40))
def test_campaign_a_second_sender_is_never_taken_as_good(frames, leads) -> None:
    rig = Rig(40, leads=leads)
    params = make_params().e2e
    for t, counter, value, kind in frames:
        _, data = CAMPAIGN_TX.encode("LASER_DEFLECTION", {"Deflection": value}, counter=counter)
        data = bytes(data)
        flags: dict = {}
        if kind == "bad_crc":
            data = bytes([data[0] ^ 0x5A]) + data[1:]
        elif kind == "short":
            data = data[:3]
        elif kind == "29-bit":
            flags["is_extended_id"] = True
        elif kind == "fd":
            flags["is_fd"] = True
        rig.spoofed.add(value)
        rig.bus.schedule(t, LASER, data, **flags)
    samples = rig.run()
    # 1. no row carries a spoofed deflection marked healthy
    assert rig.spoofed_healthy(samples) == []
    d = rig.diag()
    # 2. a spoofed value that reached a row at all was seen as a second sender
    if any(s.deflection_m in rig.spoofed for s in samples):
        assert d["LASER_DEFLECTION.invalid_episodes"] >= 1
    # 3. more frames on 0x110 than one sender sends are never missed: ``window`` classic
    #    frames (any CRC) within ``window - 2`` cycles
    arrivals = sorted(
        [t for t in rig.real_t if t <= samples[-1].t_s]
        + [t for t, _, _, kind in frames if kind not in ("29-bit", "fd") and t <= samples[-1].t_s]
    )
    w = params.window
    if any(b - a < (w - 2) * T for a, b in zip(arrivals, arrivals[w - 1 :], strict=False)):
        assert d["LASER_DEFLECTION.invalid_episodes"] >= 1
    # 4. every frame on 0x110 is accounted for; the others' frames are untouched
    st_ = rig.sensors.session.codec.stats[LASER]
    assert st_.received == (
        st_.valid + st_.repeated + st_.corrupted + st_.wrong_sequence + st_.conflicts + st_.early
    )
    other = sum(1 for _, _, _, kind in frames if kind in ("29-bit", "fd"))
    assert d["rx_other_format"] == other - sum(
        1 for t, _, _, kind in frames if kind in ("29-bit", "fd") and t > samples[-1].t_s
    )
    assert all(s.health[1:] == (Health.OK,) * 5 for s in samples[1:])


def test_the_crc_covers_the_id_so_another_frames_payload_fails() -> None:
    fid, data = CAMPAIGN_TX.encode("RHEO_STATUS", {"RheoAngle": 10.0, "RheoSt_Status": 0})
    assert data[0] == frame_crc(fid, data, 0)
    assert data[0] != frame_crc(LASER, data, 0)
