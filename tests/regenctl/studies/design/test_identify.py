"""Identification round trip: records generated from the simulated seat identify it again.

The reference values are analytic, not produced by the estimator under test: for an imposed
h = A sin(w t) on the integrated model (Eq. 1-10) with the lever g0 = 2 rg / sqrt(L0^2 - h0^2),
G = g0^2 ke kT and R = Ri + Re, the first harmonic of the force is

    c(Re) = 4 f0 / (pi A w) + G R / (R^2 + w^2 L^2)              (friction + generator)
    k(Re) = ks + G w^2 L / (R^2 + w^2 L^2) - Jm g0^2 w^2         (spring + inductance - rotor)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hal.sim.params import IntegratedParams, RheostatParams, SimSeatParams
from regenctl.studies.design import identify, records

#: The simulated rheostat's default rate: what the records are generated with (deg/s).
_RATE = SimSeatParams().rheostat.rate_limit_deg_s

TABLE1 = IntegratedParams()


def _true_coefficients(p: IntegratedParams, re_ohm: float, amp: float, freq: float):
    g0 = 2 * p.rg / math.sqrt(p.l0_m**2 - p.h0_m**2)
    big_g = g0**2 * p.ke_vspr * p.kt_nmpa
    w = 2 * math.pi * freq
    r = p.ri_ohm + re_ohm
    den = r**2 + (w * p.inductance_h) ** 2
    c = 4 * p.f0_n / (math.pi * amp * w) + big_g * r / den
    k = p.ks_npm + big_g * w**2 * p.inductance_h / den - p.jm_kgm2 * g0**2 * w**2
    return k, c


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    directory = tmp_path_factory.mktemp("records")
    paths = records.generate(directory, SimSeatParams(), seed=3)
    recs = records.read_many([str(directory)])
    return directory, paths, recs, identify.identify(recs, known=TABLE1)


def test_generator_writes_the_fig7_to_9_tests_and_a_step_test(generated) -> None:
    _, paths, recs, _ = generated
    assert len(paths) == len(records.DEFAULT_TESTS) + 1
    kinds = [type(r).__name__ for r in recs]
    assert kinds.count("StepRecord") == 1
    assert kinds.count("ForceRecord") == len(records.DEFAULT_TESTS)


def test_equivalent_damping_of_every_test_within_5_percent(generated) -> None:
    *_, report = generated
    assert len(report.tests) == len(records.DEFAULT_TESTS)
    for t in report.tests:
        _, c_true = _true_coefficients(TABLE1, t.re_ohm, t.amplitude_m, t.freq_hz)
        assert t.c_eq == pytest.approx(c_true, rel=0.05), t.name
        assert t.c_energy == pytest.approx(c_true, rel=0.05), t.name


def test_equivalent_stiffness_frequency_and_amplitude_of_every_test(generated) -> None:
    *_, report = generated
    for t in report.tests:
        re, amp, freq = (float(x) for x in _parse_name(t.name))
        assert t.freq_hz == pytest.approx(freq, rel=1e-4)
        assert t.amplitude_m == pytest.approx(amp, rel=1e-3)
        k_true, _ = _true_coefficients(TABLE1, re, amp, freq)
        # +0.5 % (1 % at 10 mm): the friction's reversal lands between 1 kHz samples
        assert t.k_eq == pytest.approx(k_true, rel=0.015), t.name
        assert t.bias_n == pytest.approx(TABLE1.test_bias_force_n, abs=1.0)


def _parse_name(name: str) -> tuple[float, float, float]:
    # force_re{R}_a{mm}mm_f{Hz}hz
    _, re, a, f = name.split("_")
    return float(re[2:]), float(a[1:-2]) / 1000, float(f[1:-2])


def test_table2_curves_within_10_percent_over_0_to_50_ohm(generated) -> None:
    *_, report = generated
    t2 = report.table2
    assert t2 is not None
    assert t2.amplitude_m == pytest.approx(0.02) and t2.freq_hz == pytest.approx(2.0)
    for re in np.linspace(0.0, 50.0, 51):
        k_true, c_true = _true_coefficients(TABLE1, re, 0.02, 2.0)
        assert t2.damping(re) == pytest.approx(c_true, rel=0.10), re
        assert t2.stiffness(re) == pytest.approx(k_true, rel=0.10), re
    # the generator part is exactly Eq. 12's form: ac = G, bc = Ri (within the fit)
    assert t2.bc == pytest.approx(TABLE1.ri_ohm, rel=0.05)
    assert t2.ac == pytest.approx(3935.0, rel=0.03)


def test_integrated_model_parameters_recovered(generated) -> None:
    *_, report = generated
    fit = report.integrated
    assert fit is not None and fit.converged
    v = fit.values
    assert v["ke_vspr"] == pytest.approx(TABLE1.ke_vspr, rel=0.02)
    assert v["ri_ohm"] == pytest.approx(TABLE1.ri_ohm, rel=0.05)
    assert v["f0_n"] == pytest.approx(TABLE1.f0_n, rel=0.05)
    assert v["ks_npm"] == pytest.approx(TABLE1.ks_npm, rel=0.02)
    assert v["bias_n"] == pytest.approx(TABLE1.test_bias_force_n, abs=1.0)
    assert fit.r2 > 0.99
    assert max(fit.nrmse.values()) < 0.1


def test_rheostat_rate_within_10_percent(generated) -> None:
    *_, report = generated
    (rate,) = report.rates
    assert len(rate.steps) == 2  # down to 0 deg, back up to 100 deg
    for s in rate.steps:
        assert s.rate_deg_s == pytest.approx(_RATE, rel=0.10)
    assert rate.rate_deg_s == pytest.approx(_RATE, rel=0.10)


def test_a_different_seat_is_identified_as_different(tmp_path) -> None:
    # the round trip follows the seat, not Table 1: a slower rheostat, a stronger generator
    p = IntegratedParams(ke_vspr=0.6, kt_nmpa=0.6, f0_n=30.0, ri_ohm=3.0)
    sim = SimSeatParams(integrated=p, rheostat=RheostatParams(rate_limit_deg_s=300.0))
    tests = ((0.0, 0.02, 2.0), (5.0, 0.02, 2.0), (10.0, 0.02, 2.0), (50.0, 0.02, 2.0))
    records.generate(tmp_path, sim, tests=tests, seed=1)
    report = identify.identify(records.read_many([str(tmp_path)]), known=p)
    assert report.integrated.values["ke_vspr"] == pytest.approx(0.6, rel=0.02)
    assert report.integrated.values["ri_ohm"] == pytest.approx(3.0, rel=0.05)
    assert report.integrated.values["f0_n"] == pytest.approx(30.0, rel=0.05)
    assert report.rates[0].rate_deg_s == pytest.approx(300.0, rel=0.10)


def test_too_few_resistances_leave_table2_unfitted_with_the_reason(generated) -> None:
    directory, *_ = generated
    recs = records.read_many(
        [str(directory / "force_re0_a20mm_f2hz.csv"), str(directory / "force_re50_a20mm_f2hz.csv")]
    )
    report = identify.identify(recs, known=TABLE1)
    assert report.table2 is None
    assert "4 or more resistances" in report.table2_note
    assert report.integrated is not None  # two resistances are enough for ke and Ri
    assert "not fitted" in report.text()


def test_one_cycle_is_too_short(tmp_path) -> None:
    t, h, f = records.simulate_force_test(SimSeatParams(), 5.0, 0.02, 2.0, cycles=1)
    path = tmp_path / "short.csv"
    records.write_force_csv(path, t, h, f, 5.0)
    with pytest.raises(identify.IdentifyError, match="whole cycles"):
        identify.identify([records.read_record(path)])


def test_a_200_hz_record_still_gives_the_damping_within_5_percent(tmp_path) -> None:
    # the derivative filter scales with the sample rate: a tenth of a period, not 51 samples
    tests = ((0.0, 0.02, 2.0), (5.0, 0.02, 3.0), (10.0, 0.02, 2.0), (50.0, 0.02, 2.0))
    records.generate(tmp_path, SimSeatParams(), tests=tests, seed=2, sample_hz=200.0)
    report = identify.identify(records.read_many([str(tmp_path)]), known=TABLE1)
    for t in report.tests:
        _, c_true = _true_coefficients(TABLE1, t.re_ohm, t.amplitude_m, t.freq_hz)
        assert t.c_eq == pytest.approx(c_true, rel=0.05), t.name
    v = report.integrated.values
    assert v["ke_vspr"] == pytest.approx(TABLE1.ke_vspr, rel=0.05)
    assert v["ri_ohm"] == pytest.approx(TABLE1.ri_ohm, rel=0.10)
    assert report.rates[0].rate_deg_s == pytest.approx(_RATE, rel=0.10)
