"""Shared helpers for the simulated-seat tests: a tiny sine floor and a plant runner.

The floor here is deliberately independent of ``hal.sim.excitation`` (written separately), so
these tests pin the plant, sensors and seat alone; it follows the same interface.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest

from hal.sim.params import ChannelSensorParams, SensorsParams, SimSeatParams
from hal.sim.plant import Plant


class SineFloor:
    """zv = A w(t) sin(2 pi f t) sampled at t = k dt, w a raised-cosine fade-in over ``fade_s``.

    zv' and zv'' are exact derivatives. Implements the ``Excitation`` interface.
    """

    duration_s = None

    def __init__(
        self, dt_s: float, amplitude_m: float = 0.0, freq_hz: float = 1.0, fade_s: float = 0.0
    ) -> None:
        self.dt_s = dt_s
        self.amplitude_m = amplitude_m
        self.freq_hz = freq_hz
        self.fade_s = fade_s
        self._k = 0

    def samples(self, k0: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """zv, zv', zv'' at sample indices k0 .. k0 + n - 1."""
        t = np.arange(k0, k0 + n, dtype=np.float64) * self.dt_s
        w = 2.0 * math.pi * self.freq_hz
        s, c = np.sin(w * t), np.cos(w * t)
        if self.fade_s > 0.0:
            q = math.pi / self.fade_s
            inside = t < self.fade_s
            e0 = np.where(inside, 0.5 - 0.5 * np.cos(q * t), 1.0)
            e1 = np.where(inside, 0.5 * q * np.sin(q * t), 0.0)
            e2 = np.where(inside, 0.5 * q * q * np.cos(q * t), 0.0)
        else:
            e0, e1, e2 = np.ones_like(t), np.zeros_like(t), np.zeros_like(t)
        a = self.amplitude_m
        return (
            a * e0 * s,
            a * (e1 * s + e0 * w * c),
            a * (e2 * s + 2.0 * e1 * w * c - e0 * w * w * s),
        )

    def next_block(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        block = self.samples(self._k, n)
        self._k += n
        return block

    def reset(self) -> None:
        self._k = 0


def quiet_sensors() -> SensorsParams:
    """Sensors with no noise, bias, quantisation, delay or range limits (exact readings)."""
    ch = ChannelSensorParams()
    return SensorsParams(
        deflection=ch, seat_acc=ch, base_acc=ch, current=ch, voltage=ch, rheostat_angle=ch
    )


RunPlant = Callable[..., tuple[dict[str, np.ndarray], Plant]]


def _run_plant(
    params: SimSeatParams,
    re_ohm: float,
    duration_s: float,
    amplitude_m: float,
    freq_hz: float,
    fade_s: float = 0.0,
    h_m: float = 0.0,
) -> tuple[dict[str, np.ndarray], Plant]:
    """Run ``params``' plant at a fixed Re against a sine floor; outputs at t = dt .. duration."""
    floor = SineFloor(params.dt_s, amplitude_m, freq_hz, fade_s)
    n = round(duration_s / params.dt_s)
    z, v, a = floor.samples(0, n + 1)
    plant = Plant(params, h_m=h_m, zv_acc0=float(a[0]))
    plant.set_resistance(re_ohm)
    return plant.run(z[1:], v[1:], a[1:]), plant


@pytest.fixture
def sine_floor() -> type[SineFloor]:
    return SineFloor


@pytest.fixture
def run_plant() -> RunPlant:
    return _run_plant


@pytest.fixture
def exact_params() -> Callable[..., SimSeatParams]:
    """SimSeatParams with exact sensors; keyword arguments replace top-level fields."""

    def make(**kw: object) -> SimSeatParams:
        kw.setdefault("sensors", quiet_sensors())
        return dataclasses.replace(SimSeatParams(), **kw)

    return make
