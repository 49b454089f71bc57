"""Parameters of the simulated seat: plants, end stops, rheostat motor, sensors, faults.

Every number is a field declared with :func:`hal.params.param` so the config loader derives the
schema (unit, bounds, meaning) from these dataclasses. Equation and table numbers refer to Ning et
al. 2018, MSSP 106:94-113 (restated in ``shared/spec/seat-suspension.md``).

Times of faults (``start_s``) are on the plant's clock: 0 is the moment the seat was opened.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from hal.params import param, require, section

#: Sensor fault modes, in the order of their integer codes inside the sensor kernel.
FAULT_MODES: tuple[str, ...] = ("none", "freeze", "dropout", "nan", "out_of_range")
#: Plant models.
PLANTS: tuple[str, ...] = ("integrated", "simplified")
#: Friction models, in the order of their integer codes inside the plant kernels.
FRICTION_MODELS: tuple[str, ...] = ("coulomb", "dahl", "lugre")
#: The steepest slope of the Stribeck curve g(v) = f0 + (fs - f0) exp(-(v / vs)^2) is
#: (fs - f0) / vs times this (at v = vs / sqrt(2)): sqrt(2 / e).
STRIBECK_MAX_SLOPE = math.sqrt(2.0 / math.e)
#: The integrated plant never lets |H| = |h0 + h| past this fraction of L0 inside
#: sqrt(L0^2 - H^2) of Eq. 1 (a defensive clamp, reached only far beyond an end stop).
H_CLAMP_FRACTION = 0.95
#: Room kept beyond each stroke end for bump-stop penetration, m: the geometry must keep
#: |h0 + h| + this under H_CLAMP_FRACTION * L0 over the whole stroke (the default stops let a
#: 1 m/s impact in by about 6 mm).
STOP_PENETRATION_MARGIN_M = 0.02


def _positive(**values: float) -> None:
    for name, value in values.items():
        require(0.0 < value < math.inf, f"{name} must be a positive number, got {value!r}")


def _non_negative(**values: float) -> None:
    for name, value in values.items():
        require(0.0 <= value < math.inf, f"{name} must be a finite number >= 0, got {value!r}")


def _check_stroke(l0_m: float, h0_m: float, stops: EndStopParams, which: str) -> None:
    """The scissor geometry of Eq. 1 must hold over the stroke ``stops`` plus the margin."""
    reach = max(abs(h0_m + stops.lo_m), abs(h0_m + stops.hi_m))
    limit = H_CLAMP_FRACTION * l0_m
    require(
        reach + STOP_PENETRATION_MARGIN_M <= limit,
        f"the stroke ({which} lo_m {stops.lo_m:g} / hi_m {stops.hi_m:g}) reaches "
        f"|H| = |h0_m + h| = {reach:.4g} m with h0_m {h0_m:g}; with "
        f"{STOP_PENETRATION_MARGIN_M:g} m for bump-stop penetration it must stay within "
        f"{H_CLAMP_FRACTION:g} * l0_m = {limit:.4g} m, or sqrt(L0^2 - H^2) of Eq. 1 leaves "
        f"the scissor's geometry: shorten the stroke or check l0_m, h0_m",
    )


def _check_stop_step(stops: EndStopParams, mass_kg: float, dt_s: float, which: str) -> None:
    """The explicit bump stop must be well inside its stability limit (omega dt < 2)."""
    w = math.sqrt(stops.stiffness_npm / mass_kg)
    require(
        w * dt_s <= 1.0 and stops.damping_nspm / mass_kg * dt_s <= 1.0,
        f"{which} stiffness {stops.stiffness_npm:g} N/m / damping "
        f"{stops.damping_nspm:g} N s/m on {mass_kg:g} kg are too stiff for the "
        f"{dt_s:g} s step (need sqrt(k / m) dt <= 1 and c dt / m <= 1)",
    )


@dataclass(frozen=True)
class EndStopParams:
    """Rubber bump stops at both ends of the stroke (not in the paper; the real seat has them).

    A stop pushes back with ``stiffness * penetration + damping * h'`` (never pulls). The default
    stiffness keeps the penetration to about 6 mm per m/s of impact speed (sqrt(m / k)); its
    frequency sqrt(k / m) = 158 rad/s is far inside the stability limit of a 1 ms step (2 / dt).
    The damping gives a contact damping ratio of about 0.12 (restitution about 0.7, rubber-like).
    """

    lo_m: float = param(
        -0.06, unit="m", doc="deflection h where the lower stop engages", lo=-0.2, hi=0.0
    )
    hi_m: float = param(
        0.06, unit="m", doc="deflection h where the upper stop engages", lo=0.0, hi=0.2
    )
    stiffness_npm: float = param(2.0e6, unit="N/m", doc="bump-stop stiffness", lo=0.0, hi=5.0e6)
    damping_nspm: float = param(
        3000.0, unit="N s/m", doc="bump-stop damping while engaged", lo=0.0, hi=2.0e4
    )

    def __post_init__(self) -> None:
        require(
            self.lo_m < 0.0 < self.hi_m,
            f"need lo_m < 0 < hi_m (the equilibrium h = 0 inside the stroke), got lo_m "
            f"{self.lo_m!r}, hi_m {self.hi_m!r}",
        )
        _non_negative(stiffness_npm=self.stiffness_npm, damping_nspm=self.damping_nspm)


@dataclass(frozen=True)
class FrictionParams:
    """The linkage's friction f_r (Eq. 8) / Fd (Eq. 14) on the deflection h, level ``f0_n``.

    ``f0_n`` (N) stays a field of the plant's section (Table 1's 60 N): it is the Coulomb force
    and the force a Dahl or LuGre bristle saturates at, so ``f0_n: 0`` removes the friction of
    every model. The models (positive F resists a positive deflection rate h'):

    * ``coulomb`` (the paper's Eq. 8, the default): F = f0 sgn(h'), stick-slip solved
      implicitly (the seat sticks exactly while f0 dt can absorb its free momentum).
    * ``dahl``: F = sigma0 z, dz/dt = h' - |h'| z / x_ps, sigma0 = f0 / x_ps. A linkage whose
      bushings deflect elastically before it slides: after a reversal the force builds up from
      -f0 to f0 over a few x_ps of stroke (``presliding_m``). Rate-independent; x_ps -> 0 gives
      Coulomb friction.
    * ``lugre``: F = sigma0 z + sigma1 dz/dt + sigma2 h', dz/dt = h' - sigma0 |h'| z / g(h'),
      with g(v) = f0 + (fs - f0) exp(-(v / vs)^2) (Stribeck) when ``static_n`` fs > f0, else
      g = f0. sigma1 = 0, sigma2 = 0 and no Stribeck is the Dahl model.

    The kernels update the bristle state z exactly over a step for the step's displacement
    (the solution of dz/dx = sgn(dx) - z / z_ss at constant z_ss = g / sigma0) and solve the
    velocity implicitly with the friction force at the step end, so stiff bristles (x_ps of a
    micrometre at a 1 ms step) neither chatter nor lose stability; LuGre's g is taken at the
    step-start rate (explicit, bounded by the check in :class:`SimSeatParams`).
    """

    model: str = param(
        "coulomb", choices=FRICTION_MODELS, doc="friction model: coulomb | dahl | lugre"
    )
    presliding_m: float = param(
        0.002,
        unit="m",
        lo=1e-9,
        hi=0.05,
        doc="Dahl / LuGre pre-sliding displacement x_ps = f0 / sigma0 (bristle stiffness)",
    )
    bristle_damping_nspm: float = param(
        0.0, unit="N s/m", lo=0.0, hi=1e5, doc="LuGre bristle damping sigma1 on dz/dt"
    )
    viscous_nspm: float = param(
        0.0, unit="N s/m", lo=0.0, hi=1e5, doc="LuGre viscous friction sigma2 on h'"
    )
    static_n: float = param(
        0.0,
        unit="N",
        lo=0.0,
        hi=1e4,
        doc="LuGre Stribeck: static (break-away) force fs, at least f0_n (0: no Stribeck)",
    )
    stribeck_mps: float = param(0.01, unit="m/s", lo=1e-5, hi=1.0, doc="LuGre Stribeck velocity vs")

    def __post_init__(self) -> None:
        if self.model not in FRICTION_MODELS:
            raise ValueError(f"friction model must be one of {FRICTION_MODELS}, got {self.model!r}")
        require(
            1e-9 <= self.presliding_m <= 0.05,
            f"presliding_m must be in [1e-09, 0.05] m, got {self.presliding_m!r}",
        )
        _non_negative(
            bristle_damping_nspm=self.bristle_damping_nspm,
            viscous_nspm=self.viscous_nspm,
            static_n=self.static_n,
        )
        _positive(stribeck_mps=self.stribeck_mps)

    @property
    def stribeck(self) -> bool:
        """True when the LuGre model has a Stribeck peak (``static_n`` > 0)."""
        return self.model == "lugre" and self.static_n > 0.0

    def describe(self, f0_n: float) -> str:
        """One line naming the model and its parameters (``f0_n`` the plant's level, N)."""
        if f0_n <= 0.0:
            return "no friction"
        if self.model == "coulomb":
            return f"Coulomb {f0_n:g} N"
        name = {"dahl": "Dahl", "lugre": "LuGre"}[self.model]
        text = f"{name} {f0_n:g} N, x_ps {self.presliding_m * 1000:g} mm"
        if self.model == "lugre":
            text += (
                f", sigma1 {self.bristle_damping_nspm:g} N s/m, sigma2 {self.viscous_nspm:g} N s/m"
            )
            if self.stribeck:
                text += f", fs {self.static_n:g} N at vs {self.stribeck_mps:g} m/s"
        return text


def _check_friction(friction: FrictionParams, f0_n: float, which: str) -> None:
    """A Stribeck peak must lie at or above the Coulomb level."""
    require(
        not friction.stribeck or friction.static_n >= f0_n,
        f"{which}.friction.static_n {friction.static_n:g} N is below {which}.f0_n {f0_n:g} N: "
        "the static (break-away) force of the Stribeck curve is at least the Coulomb level "
        "(0 for no Stribeck peak)",
    )


def _check_stribeck_step(
    friction: FrictionParams, f0_n: float, mass_kg: float, dt_s: float, which: str
) -> None:
    """LuGre's Stribeck curve is taken at the step-start rate: its steepest (negative) slope,
    an explicit damping, must stay well inside its stability limit (c dt / m < 2)."""
    if not friction.stribeck or f0_n <= 0.0:
        return
    slope = STRIBECK_MAX_SLOPE * (friction.static_n - f0_n) / friction.stribeck_mps
    require(
        slope * dt_s / mass_kg <= 1.0,
        f"{which}.friction: the Stribeck curve falls by up to {slope:.4g} N s/m ((static_n - "
        f"f0_n) / stribeck_mps * 0.86), too steep for the {dt_s:g} s step on {mass_kg:g} kg "
        "(need slope dt / m <= 1): raise stribeck_mps or lower static_n",
    )


@dataclass(frozen=True)
class IntegratedParams:
    """Integrated electromechanical model, Eq. 1-10 and Table 1."""

    ri_ohm: float = param(
        5.0, unit="Ohm", doc="generator internal resistance Ri (Eq. 5)", lo=0.01, hi=1000.0
    )
    ke_vspr: float = param(
        0.45, unit="V s/rad", doc="back-EMF constant ke (Eq. 4)", lo=0.0, hi=10.0
    )
    kt_nmpa: float = param(0.45, unit="N m/A", doc="torque constant kT (Eq. 6)", lo=0.0, hi=10.0)
    inductance_h: float = param(
        0.01, unit="H", doc="internal inductance L (Eq. 5)", lo=1e-6, hi=1.0
    )
    jm_kgm2: float = param(0.26e-4, unit="kg m^2", doc="rotor inertia Jm (Eq. 7)", lo=0.0, hi=1e-2)
    rg: float = param(20.0, doc="gear reducer ratio rg (Eq. 3)", lo=1.0, hi=200.0)
    f0_n: float = param(
        60.0,
        unit="N",
        doc="friction level f0 (Eq. 8): Coulomb force, or where Dahl / LuGre saturate",
        lo=0.0,
        hi=1000.0,
    )
    l0_m: float = param(0.287, unit="m", doc="scissor bar length L0 (Eq. 1)", lo=0.05, hi=2.0)
    h0_m: float = param(
        0.01, unit="m", doc="initial suspension height term h0 (Eq. 1)", lo=-0.5, hi=0.5
    )
    ks_npm: float = param(4600.0, unit="N/m", doc="spring stiffness ks (Eq. 8)", lo=0.0, hi=1.0e6)
    mass_kg: float = param(80.0, unit="kg", doc="seat load mass m", lo=1.0, hi=500.0)
    diode_drop_v: float = param(
        0.0, unit="V", doc="rectifier drop on the generator circuit (paper: none)", lo=0.0, hi=5.0
    )
    test_bias_force_n: float = param(
        -952.87,
        unit="N",
        doc="test rig bias force f_b (Eq. 9), imposed-motion test",
        lo=-1e4,
        hi=1e4,
    )
    end_stops: EndStopParams = section(EndStopParams, doc="bump stops at the stroke ends")
    friction: FrictionParams = section(FrictionParams, doc="friction model (level f0_n)")

    def __post_init__(self) -> None:
        _positive(
            ri_ohm=self.ri_ohm,
            ke_vspr=self.ke_vspr,
            kt_nmpa=self.kt_nmpa,
            inductance_h=self.inductance_h,
            rg=self.rg,
            l0_m=self.l0_m,
            mass_kg=self.mass_kg,
        )
        _non_negative(
            jm_kgm2=self.jm_kgm2, f0_n=self.f0_n, ks_npm=self.ks_npm, diode_drop_v=self.diode_drop_v
        )
        require(
            math.isfinite(self.h0_m) and math.isfinite(self.test_bias_force_n),
            "h0_m and test_bias_force_n must be finite",
        )
        _check_stroke(self.l0_m, self.h0_m, self.end_stops, "end_stops")
        _check_friction(self.friction, self.f0_n, "integrated")


@dataclass(frozen=True)
class SimplifiedParams:
    """Simplified mass-spring-damper model for control, Eq. 11-14 and Table 2.

    k(Re) = k0 + ak / (bk + Re) + ck (Eq. 11), c(Re) = c0 + ac / (bc + Re) + cc (Eq. 12).
    """

    k0_npm: float = param(4500.0, unit="N/m", doc="base stiffness k0 (Eq. 11)", lo=0.0, hi=1e6)
    c0_nspm: float = param(136.16, unit="N s/m", doc="base damping c0 (Eq. 12)", lo=0.0, hi=1e5)
    ak: float = param(3592.0, unit="N Ohm/m", doc="ak of Eq. 11", lo=-1e6, hi=1e6)
    bk_ohm: float = param(2.345, unit="Ohm", doc="bk of Eq. 11", lo=1e-3, hi=1e3)
    ck_npm: float = param(-99.94, unit="N/m", doc="ck of Eq. 11", lo=-1e6, hi=1e6)
    ac: float = param(4065.0, unit="N s Ohm/m", doc="ac of Eq. 12", lo=-1e6, hi=1e6)
    bc_ohm: float = param(5.292, unit="Ohm", doc="bc of Eq. 12", lo=1e-3, hi=1e3)
    cc_nspm: float = param(-78.73, unit="N s/m", doc="cc of Eq. 12", lo=-1e6, hi=1e6)
    mass_kg: float = param(80.0, unit="kg", doc="seat load mass m (Eq. 13)", lo=1.0, hi=500.0)
    f0_n: float = param(
        60.0,
        unit="N",
        doc="friction level, the disturbance Fd of Eq. 14 (Coulomb force, or Dahl / LuGre level)",
        lo=0.0,
        hi=1000.0,
    )
    end_stops: EndStopParams = section(EndStopParams, doc="bump stops at the stroke ends")
    friction: FrictionParams = section(FrictionParams, doc="friction model (level f0_n)")

    def __post_init__(self) -> None:
        _positive(mass_kg=self.mass_kg, bk_ohm=self.bk_ohm, bc_ohm=self.bc_ohm)
        _non_negative(f0_n=self.f0_n)
        _check_friction(self.friction, self.f0_n, "simplified")
        for name in ("k0_npm", "c0_nspm", "ak", "ck_npm", "ac", "cc_nspm"):
            value = getattr(self, name)
            require(math.isfinite(value), f"{name} must be finite, got {value!r}")
        # k(Re) and c(Re) are monotonic in Re >= 0: their extremes are at Re = 0 and Re -> inf
        k_ends = (self.k0_npm + self.ak / self.bk_ohm + self.ck_npm, self.k0_npm + self.ck_npm)
        c_ends = (self.c0_nspm + self.ac / self.bc_ohm + self.cc_nspm, self.c0_nspm + self.cc_nspm)
        require(
            min(k_ends) > 0.0,
            f"the stiffness k(Re) of Eq. 11 must stay positive for Re >= 0; it runs from "
            f"{k_ends[0]:.6g} (0 Ohm) to {k_ends[1]:.6g} N/m (Re -> inf)",
        )
        require(
            min(c_ends) >= 0.0,
            f"the damping c(Re) of Eq. 12 must not go negative for Re >= 0; it runs from "
            f"{c_ends[0]:.6g} (0 Ohm) to {c_ends[1]:.6g} N s/m (Re -> inf)",
        )


@dataclass(frozen=True)
class RheostatParams:
    """The rotary rheostat and the small motor that turns it.

    Re = clip(angle / deg_per_ohm, r_min, r_max). The motor turns at most ``rate_limit_deg_s``;
    the paper does not give it. The default 1500 deg/s sweeps the full 100 degrees in 67 ms,
    15 degrees (7.5 Ohm) per 10 ms control cycle: the slowest rate at which the paper's Fig. 15
    holds here (the H-infinity seat's resonance peak at or below the hard seat's; measured at
    300 to 3000 deg/s in docs/evaluation.md, "Rheostat rate"). 600 deg/s (a hobby-servo-class
    drive) is kept as the named slow case.
    """

    r_min_ohm: float = param(0.0, unit="Ohm", doc="lowest resistance", lo=0.0, hi=1000.0)
    r_max_ohm: float = param(50.0, unit="Ohm", doc="highest resistance", lo=0.0, hi=1000.0)
    deg_per_ohm: float = param(2.0, unit="deg/Ohm", doc="rotation per Ohm", lo=0.01, hi=100.0)
    angle_max_deg: float = param(
        100.0, unit="deg", doc="mechanical travel (0 to this)", lo=1.0, hi=360.0
    )
    rate_limit_deg_s: float = param(
        1500.0, unit="deg/s", doc="motor rotation-rate limit", lo=1.0, hi=1e5
    )
    initial_angle_deg: float = param(
        100.0, unit="deg", doc="angle at open (100 = 50 Ohm)", lo=0.0, hi=360.0
    )

    def __post_init__(self) -> None:
        require(
            0.0 <= self.r_min_ohm < self.r_max_ohm < math.inf,
            f"need 0 <= r_min_ohm < r_max_ohm (finite), got {self.r_min_ohm!r} and "
            f"{self.r_max_ohm!r}",
        )
        _positive(
            deg_per_ohm=self.deg_per_ohm,
            angle_max_deg=self.angle_max_deg,
            rate_limit_deg_s=self.rate_limit_deg_s,
        )
        require(
            math.isfinite(self.deg_per_ohm) and math.isfinite(self.angle_max_deg),
            "deg_per_ohm and angle_max_deg must be finite",
        )
        full = self.deg_per_ohm * self.r_max_ohm
        require(
            full <= self.angle_max_deg * (1.0 + 1e-9),
            f"r_max_ohm {self.r_max_ohm:g} Ohm sits at {full:g} deg (deg_per_ohm "
            f"{self.deg_per_ohm:g}), beyond the travel angle_max_deg "
            f"{self.angle_max_deg:g} deg: the top of the range could never be reached",
        )
        require(
            0.0 <= self.initial_angle_deg <= self.angle_max_deg,
            f"initial_angle_deg {self.initial_angle_deg!r} is outside the travel "
            f"0 .. {self.angle_max_deg:g} deg",
        )


@dataclass(frozen=True)
class ChannelSensorParams:
    """One sensor channel: delay, bias, Gaussian noise, quantisation, measuring range.

    The reading is ``quantise(true(t - delay) + bias + noise)``; outside [range_lo, range_hi]
    the value saturates at the range end and the channel reports Health.OUT_OF_RANGE.
    """

    noise_std: float = param(
        0.0, doc="standard deviation of white noise, channel unit", lo=0.0, hi=1e3
    )
    bias: float = param(0.0, doc="constant offset, channel unit", lo=-1e3, hi=1e3)
    quantum: float = param(0.0, doc="quantisation step, channel unit (0 = none)", lo=0.0, hi=1e3)
    delay_s: float = param(
        0.0, unit="s", doc="transport delay (rounded to internal steps)", lo=0.0, hi=0.5
    )
    range_lo: float = param(-math.inf, doc="lower end of the measuring range, channel unit")
    range_hi: float = param(math.inf, doc="upper end of the measuring range, channel unit")

    def __post_init__(self) -> None:
        require(
            self.range_lo < self.range_hi,
            f"range_lo ({self.range_lo!r}) must be below range_hi ({self.range_hi!r})",
        )
        _non_negative(noise_std=self.noise_std, quantum=self.quantum, delay_s=self.delay_s)
        require(math.isfinite(self.bias), f"bias must be finite, got {self.bias!r}")


def _laser() -> ChannelSensorParams:
    # Laser triangulation (ILD1302 class): ~20 um noise and resolution, ~1 ms latency (750 Hz).
    # The span (+-70 mm) covers the stroke (+-60 mm) plus the end-stop penetration, so a healthy
    # seat stays in range; an ILD1302-100 centred on the equilibrium would cover +-50 mm.
    return ChannelSensorParams(
        noise_std=20e-6, quantum=20e-6, delay_s=1e-3, range_lo=-0.07, range_hi=0.07
    )


def _accelerometer() -> ChannelSensorParams:
    # ACXL203EB class: +-2 g span, ~0.015 m/s^2 noise, a 16-bit ADC over +-2 g (0.6 mm/s^2).
    return ChannelSensorParams(
        noise_std=0.015, quantum=6e-4, delay_s=0.0, range_lo=-19.6133, range_hi=19.6133
    )


def _current() -> ChannelSensorParams:
    # Current through Re (NI 9227 class, +-5 A): ~1 mA noise.
    return ChannelSensorParams(noise_std=1e-3, delay_s=0.0, range_lo=-5.0, range_hi=5.0)


def _voltage() -> ChannelSensorParams:
    # Voltage across Re: ~5 mV noise, +-100 V span.
    return ChannelSensorParams(noise_std=5e-3, delay_s=0.0, range_lo=-100.0, range_hi=100.0)


def _angle() -> ChannelSensorParams:
    # Rheostat shaft potentiometer: 0.05 deg noise, 0.1 deg resolution.
    return ChannelSensorParams(
        noise_std=0.05, quantum=0.1, delay_s=0.0, range_lo=-5.0, range_hi=105.0
    )


@dataclass(frozen=True)
class SensorsParams:
    """One :class:`ChannelSensorParams` per channel of :data:`hal.base.CHANNELS`."""

    deflection: ChannelSensorParams = section(_laser, doc="laser deflection sensor, m")
    seat_acc: ChannelSensorParams = section(_accelerometer, doc="seat-top accelerometer, m/s^2")
    base_acc: ChannelSensorParams = section(_accelerometer, doc="seat-base accelerometer, m/s^2")
    current: ChannelSensorParams = section(_current, doc="current through Re, A")
    voltage: ChannelSensorParams = section(_voltage, doc="voltage across Re, V")
    rheostat_angle: ChannelSensorParams = section(_angle, doc="rheostat angle feedback, deg")


@dataclass(frozen=True)
class ChannelFaultParams:
    """A fault injected on one sensor channel during [start_s, start_s + duration_s).

    Modes: ``freeze`` (the value stays at the last reading before the fault, Health.STALE),
    ``dropout`` (a fraction ``dropout_rate`` of the reads is lost; a lost read repeats the last
    delivered value, Health.STALE), ``nan`` (NaN, Health.INVALID), ``out_of_range`` (a value 10%
    of the span beyond the range, Health.OUT_OF_RANGE).
    """

    mode: str = param("none", doc="fault mode", choices=FAULT_MODES)
    start_s: float = param(0.0, unit="s", doc="fault start on the plant clock", lo=0.0)
    duration_s: float = param(math.inf, unit="s", doc="fault length (inf = forever)", lo=0.0)
    dropout_rate: float = param(1.0, doc="fraction of reads lost in dropout mode", lo=0.0, hi=1.0)

    def __post_init__(self) -> None:
        if self.mode not in FAULT_MODES:
            raise ValueError(f"fault mode must be one of {FAULT_MODES}, got {self.mode!r}")
        _non_negative(start_s=self.start_s)
        require(self.duration_s >= 0.0, f"duration_s must be >= 0, got {self.duration_s!r}")
        require(
            0.0 <= self.dropout_rate <= 1.0,
            f"dropout_rate must be in [0, 1], got {self.dropout_rate!r}",
        )


@dataclass(frozen=True)
class RheostatStuckParams:
    """The rheostat motor stops moving during [start_s, start_s + duration_s) when enabled."""

    enabled: bool = param(False, doc="inject the stuck-motor fault")
    start_s: float = param(0.0, unit="s", doc="fault start on the plant clock", lo=0.0)
    duration_s: float = param(math.inf, unit="s", doc="fault length (inf = forever)", lo=0.0)

    def __post_init__(self) -> None:
        _non_negative(start_s=self.start_s)
        require(self.duration_s >= 0.0, f"duration_s must be >= 0, got {self.duration_s!r}")


@dataclass(frozen=True)
class FaultsParams:
    """Injected faults, one per sensor channel plus the stuck rheostat motor. Off by default."""

    deflection: ChannelFaultParams = section(ChannelFaultParams, doc="deflection channel")
    seat_acc: ChannelFaultParams = section(ChannelFaultParams, doc="seat acceleration channel")
    base_acc: ChannelFaultParams = section(ChannelFaultParams, doc="base acceleration channel")
    current: ChannelFaultParams = section(ChannelFaultParams, doc="current channel")
    voltage: ChannelFaultParams = section(ChannelFaultParams, doc="voltage channel")
    rheostat_angle: ChannelFaultParams = section(ChannelFaultParams, doc="angle channel")
    rheostat_stuck: RheostatStuckParams = section(RheostatStuckParams, doc="stuck motor")
    preview: ChannelFaultParams = section(ChannelFaultParams, doc="preview channel (floor ahead)")


@dataclass(frozen=True)
class PreviewParams:
    """The preview channel (:class:`hal.base.Preview`): the floor velocity ``lead_s`` ahead.

    In the simulated seat the floor is known ahead (the excitation is computed before the plant
    reaches it), so the channel is the true floor velocity zv'(t + lead_s) seen by a sensor:
    ``quantise(zv'(t + lead) + bias + noise)``, noise ~ N(0, noise_std^2) white, one draw per
    read from a random stream of its own (switching the preview on changes no other channel's
    noise), saturated at +-``range_mps`` (``Health.OUT_OF_RANGE``). The lead is rounded to whole
    plant steps. Faults: ``hal.sim.faults.preview`` (freeze, dropout, nan, out_of_range, as
    for the other channels). Off by default: a seat without it gives ``Sample.preview = None``.
    """

    enabled: bool = param(False, doc="give the preview channel (the floor velocity ahead)")
    lead_s: float = param(
        0.1, unit="s", doc="preview time tau: how far ahead of the sample", lo=0.0, hi=2.0
    )
    noise_std_mps: float = param(
        0.0, unit="m/s", doc="standard deviation of the preview's white noise", lo=0.0, hi=10.0
    )
    bias_mps: float = param(
        0.0, unit="m/s", doc="constant offset of the preview", lo=-10.0, hi=10.0
    )
    quantum_mps: float = param(
        0.0, unit="m/s", doc="quantisation step of the preview (0 = none)", lo=0.0, hi=1.0
    )
    range_mps: float = param(
        2.0, unit="m/s", doc="measuring range +-range_mps (OUT_OF_RANGE beyond)", lo=1e-3, hi=100.0
    )

    def __post_init__(self) -> None:
        require(0.0 <= self.lead_s <= 2.0, f"lead_s must be in [0, 2] s, got {self.lead_s!r}")
        _non_negative(noise_std_mps=self.noise_std_mps, quantum_mps=self.quantum_mps)
        _positive(range_mps=self.range_mps)
        require(math.isfinite(self.bias_mps), f"bias_mps must be finite, got {self.bias_mps!r}")

    def sensor(self) -> ChannelSensorParams:
        """The channel's sensor model (no delay: the lead is the preview's whole timing)."""
        return ChannelSensorParams(
            noise_std=self.noise_std_mps,
            bias=self.bias_mps,
            quantum=self.quantum_mps,
            delay_s=0.0,
            range_lo=-self.range_mps,
            range_hi=self.range_mps,
        )


# --- floor excitation (hal.sim.excitation builds it from these) ----------------------------
#: ISO 8608 geometric-mean displacement PSD Gd(n0) per road class, m^3 (n0 = 0.1 cycles/m).
ISO8608_GD_N0: dict[str, float] = {
    c: 16e-6 * 4.0**i for i, c in enumerate(("A", "B", "C", "D", "E", "F", "G", "H"))
}
#: ISO 8608 reference spatial frequency, cycles/m.
ISO8608_N0 = 0.1


@dataclasses.dataclass(frozen=True)
class SineParams:
    """Sinusoidal floor motion (the paper's 1.5 Hz sine test)."""

    freq_hz: float = param(1.5, unit="Hz", doc="sine frequency", lo=0.01, hi=200.0)
    amplitude_m: float = param(
        0.01,
        unit="m",
        doc="displacement amplitude (10 mm at 1.5 Hz: 0.89 m/s^2 peak)",
        lo=0.0,
        hi=0.5,
    )
    fade_in_periods: float = param(
        2.0,
        doc="raised-cosine fade-in length in periods (0: start at full amplitude)",
        lo=0.0,
        hi=1000.0,
    )


@dataclasses.dataclass(frozen=True)
class SweepParams:
    """Linear chirp (the paper's Fig. 15 simulation: 1 to 3 Hz in 40 s, 30 mm)."""

    f0_hz: float = param(1.0, unit="Hz", doc="start frequency", lo=0.0, hi=200.0)
    f1_hz: float = param(3.0, unit="Hz", doc="end frequency", lo=0.0, hi=200.0)
    duration_s: float = param(40.0, unit="s", doc="sweep length T", lo=0.01, hi=1e5)
    amplitude_m: float = param(0.03, unit="m", doc="displacement amplitude", lo=0.0, hi=0.5)
    fade_s: float = param(
        0.0,
        unit="s",
        doc="raised-cosine taper at both ends (0: the paper's bare chirp)",
        lo=0.0,
        hi=1e4,
    )


@dataclasses.dataclass(frozen=True)
class BumpParams:
    """A single raised-cosine bump passed at constant speed (the paper's bump test)."""

    height_m: float = param(0.025, unit="m", doc="bump height H", lo=-0.5, hi=0.5)
    length_m: float = param(1.0, unit="m", doc="bump length L along the road", lo=0.01, hi=100.0)
    speed_kmh: float = param(
        10.0, unit="km/h", doc="vehicle speed V over the bump", lo=0.1, hi=300.0
    )
    start_s: float = param(1.0, unit="s", doc="time the bump starts", lo=0.0, hi=1e4)
    tail_s: float = param(
        3.0,
        unit="s",
        doc="still floor after the bump counted in the natural duration",
        lo=0.0,
        hi=1e4,
    )


@dataclasses.dataclass(frozen=True)
class RandomRoadParams:
    """ISO 8608 random road seen through a cabin filter (the paper's random test)."""

    iso_class: str = param("C", doc="ISO 8608 road class", choices=tuple(ISO8608_GD_N0))
    speed_kmh: float = param(34.0, unit="km/h", doc="vehicle speed V", lo=0.1, hi=300.0)
    low_cut_cpm: float = param(
        0.01,
        unit="cycles/m",
        doc="low cut-off n_c of the road (keeps its elevation bounded)",
        lo=1e-4,
        hi=1.0,
    )
    envelope_cpm: float = param(
        5.0,
        unit="cycles/m",
        doc="tyre envelope cut-off n_h (2nd-order Butterworth low-pass on the road)",
        lo=0.5,
        hi=100.0,
    )
    cabin: str = param(
        "quarter_car", doc="filter between road and cab floor", choices=("quarter_car", "none")
    )
    body_freq_hz: float = param(
        2.0,
        unit="Hz",
        doc="quarter car: sqrt(ks/ms)/(2 pi), body on its suspension spring",
        lo=0.1,
        hi=20.0,
    )
    body_damping: float = param(
        0.3, doc="quarter car: body damping ratio cs / (2 sqrt(ks ms))", lo=0.01, hi=2.0
    )
    wheel_freq_hz: float = param(
        10.0,
        unit="Hz",
        doc="quarter car: sqrt(kt/mu)/(2 pi), unsprung mass on the tyre",
        lo=1.0,
        hi=100.0,
    )
    mass_ratio: float = param(
        0.15, doc="quarter car: unsprung / sprung mass mu/ms", lo=0.01, hi=2.0
    )
    scale: float = param(
        1.0,
        doc="gain on the road amplitude (calibration; the PSD scales with its square)",
        lo=0.0,
        hi=100.0,
    )


@dataclasses.dataclass(frozen=True)
class ReplayParams:
    """A recorded floor motion read from a CSV file with a header row."""

    path: str = param("", doc="CSV file (header row, comma separated)")
    quantity: str = param(
        "auto",
        doc="what the value column holds (auto: displacement column if present)",
        choices=("auto", "displacement", "acceleration"),
    )
    time_column: str = param("t", doc="name of the time column, s (strictly increasing)")
    displacement_column: str = param("zv", doc="name of the floor displacement column, m")
    acceleration_column: str = param("acc", doc="name of the floor acceleration column, m/s^2")
    smooth_hz: float = param(
        25.0,
        unit="Hz",
        doc="displacement: zero-phase low-pass before differentiation (0: none)",
        lo=0.0,
        hi=1e4,
    )
    drift_cut_hz: float = param(
        0.0,
        unit="Hz",
        doc="acceleration: optional zero-phase high-pass before integration (0: none)",
        lo=0.0,
        hi=100.0,
    )


@dataclasses.dataclass(frozen=True)
class ExcitationParams:
    """Which floor excitation drives the simulated seat, and the settings of each kind."""

    kind: str = param(
        "sine", doc="excitation kind", choices=("sine", "sweep", "bump", "random", "replay")
    )
    sine: SineParams = section(SineParams, doc="sine excitation")
    sweep: SweepParams = section(SweepParams, doc="linear chirp excitation")
    bump: BumpParams = section(BumpParams, doc="single bump excitation")
    random: RandomRoadParams = section(RandomRoadParams, doc="ISO 8608 random road")
    replay: ReplayParams = section(ReplayParams, doc="recorded floor motion")


KINDS: tuple[str, ...] = ("sine", "sweep", "bump", "random", "replay")


# --- the whole seat -------------------------------------------------------------------------
@dataclass(frozen=True)
class SimSeatParams:
    """The whole simulated seat."""

    plant: str = param("integrated", doc="plant model", choices=PLANTS)
    dt_s: float = param(1e-3, unit="s", doc="internal integration step", lo=1e-6, hi=1e-3)
    seed: int = param(0, doc="seed of the sensor noise and fault random streams", lo=0)
    integrated: IntegratedParams = section(IntegratedParams, doc="integrated model, Eq. 1-10")
    simplified: SimplifiedParams = section(SimplifiedParams, doc="simplified model, Eq. 11-14")
    rheostat: RheostatParams = section(RheostatParams, doc="rheostat and its motor")
    sensors: SensorsParams = section(SensorsParams, doc="sensor models")
    faults: FaultsParams = section(FaultsParams, doc="fault injection")
    excitation: ExcitationParams = section(ExcitationParams, doc="floor motion driving the seat")
    preview: PreviewParams = section(PreviewParams, doc="preview channel: the floor ahead")

    def __post_init__(self) -> None:
        if self.plant not in PLANTS:
            raise ValueError(f"plant must be one of {PLANTS}, got {self.plant!r}")
        _positive(dt_s=self.dt_s)
        ip, sp = self.integrated, self.simplified
        # the simplified plant reports its quasi-static current through the integrated lever
        _check_stroke(ip.l0_m, ip.h0_m, sp.end_stops, "simplified.end_stops")
        _check_stop_step(ip.end_stops, ip.mass_kg, self.dt_s, "integrated.end_stops")
        _check_stop_step(sp.end_stops, sp.mass_kg, self.dt_s, "simplified.end_stops")
        _check_stribeck_step(ip.friction, ip.f0_n, ip.mass_kg, self.dt_s, "integrated")
        _check_stribeck_step(sp.friction, sp.f0_n, sp.mass_kg, self.dt_s, "simplified")
        exc = self.excitation
        require(
            exc.kind != "replay" or bool(exc.replay.path),
            "excitation.kind is replay but excitation.replay.path is empty (expected a CSV)",
        )
