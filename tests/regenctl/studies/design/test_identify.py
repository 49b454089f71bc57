"""Identification round trip: records generated from the simulated seat identify it again.

The reference values are analytic, not produced by the estimator under test: for an imposed
h = A sin(w t) on the integrated model (Eq. 1-10) with the lever g0 = 2 rg / sqrt(L0^2 - h0^2),
G = g0^2 ke kT and R = Ri + Re, the first harmonic of the force is

    c(Re) = 4 f0 / (pi A w) + G R / (R^2 + w^2 L^2)              (friction + generator)
    k(Re) = ks + G w^2 L / (R^2 + w^2 L^2) - Jm g0^2 w^2         (spring + inductance - rotor)
            + 4 f0 sin(w T / 2) / (pi A)                         (sampling, see below)

The last term is the record's, not the seat's: a Coulomb reversal lands between two samples T
apart, on average half a sample late, which puts that much of the friction's square wave in
phase with h (24 N/m at 20 mm and 1 kHz, 960 N/m at 0.5 mm). The friction models' round trips
generate records from Dahl and LuGre seats and compare the identified parameters with the
seat's.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from hal.sim.params import FrictionParams, IntegratedParams, RheostatParams, SimSeatParams
from regenctl.studies.design import identify, records

#: The simulated rheostat's default rate: what the records are generated with (deg/s).
_RATE = SimSeatParams().rheostat.rate_limit_deg_s

TABLE1 = IntegratedParams()


def _true_coefficients(
    p: IntegratedParams, re_ohm: float, amp: float, freq: float, sample_s: float = 1e-3
):
    g0 = 2 * p.rg / math.sqrt(p.l0_m**2 - p.h0_m**2)
    big_g = g0**2 * p.ke_vspr * p.kt_nmpa
    w = 2 * math.pi * freq
    r = p.ri_ohm + re_ohm
    den = r**2 + (w * p.inductance_h) ** 2
    c = 4 * p.f0_n / (math.pi * amp * w) + big_g * r / den
    k = p.ks_npm + big_g * w**2 * p.inductance_h / den - p.jm_kgm2 * g0**2 * w**2
    k += 4 * p.f0_n * math.sin(w * sample_s / 2) / (math.pi * amp)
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
        # the 2 N load-cell noise over the analysed cycles: sigma_k = 2 N sqrt(2 / rows) / A
        # (126 N/m at 0.5 mm, 2 Hz, 4 cycles of 1 kHz)
        sigma_k = 2.0 * math.sqrt(2.0 / (t.cycles / freq * 1000.0)) / amp
        assert t.k_eq == pytest.approx(k_true, rel=0.01, abs=4 * sigma_k), t.name
        assert t.bias_n == pytest.approx(TABLE1.test_bias_force_n, abs=1.0)


def _name(re_ohm: float, amp: float, freq: float) -> str:
    return f"force_re{re_ohm:g}_a{amp * 1000:g}mm_f{freq:g}hz"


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
    # the paper's strokes fit to a few %; a Coulomb reversal in a 0.5 mm stroke with 10 um
    # deflection noise cannot (the sign of the measured rate is noise for a few samples)
    paper = {_name(*t) for t in records.PAPER_TESTS}
    assert max(v for name, v in fit.nrmse.items() if name in paper) < 0.1
    assert max(fit.nrmse.values()) < 0.3
    # a Coulomb seat: no pre-sliding resolved, whatever the bristle fits make of its noise
    assert fit.friction == "coulomb"
    assert set(report.friction_fits) == {"coulomb", "dahl", "lugre"}
    assert report.friction_fits["dahl"].values["presliding_m"] < 0.02 * 0.0005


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


# --- friction from small strokes ---------------------------------------------------------------
#: Three of the paper's resistances at 20 mm (ke and Ri) and the small strokes (the friction).
FRICTION_TESTS = (
    (0.0, 0.02, 2.0),
    (5.0, 0.02, 2.0),
    (50.0, 0.02, 2.0),
    *records.SMALL_STROKE_TESTS,
)
BRISTLE_SEATS = {
    "dahl": FrictionParams(model="dahl", presliding_m=0.002),
    "lugre": FrictionParams(
        model="lugre", presliding_m=0.001, bristle_damping_nspm=300.0, viscous_nspm=40.0
    ),
}


@pytest.fixture(scope="module", params=sorted(BRISTLE_SEATS))
def bristle_round_trip(request, tmp_path_factory):
    truth = BRISTLE_SEATS[request.param]
    seat = dataclasses.replace(TABLE1, friction=truth)
    directory = tmp_path_factory.mktemp(f"records_{request.param}")
    records.generate(directory, SimSeatParams(integrated=seat), tests=FRICTION_TESTS, seed=5)
    recs = records.read_many([str(directory)])
    return truth, recs, identify.identify(recs, known=seat)


def test_bristle_friction_round_trip_within_10_percent(bristle_round_trip) -> None:
    truth, _, report = bristle_round_trip
    fit = report.integrated
    assert fit is not None and fit.converged
    assert fit.friction == truth.model  # the tests tell the model
    v = fit.values
    assert v["f0_n"] == pytest.approx(TABLE1.f0_n, rel=0.10)
    assert v["presliding_m"] == pytest.approx(truth.presliding_m, rel=0.10)
    # measured to 0.3 % and 0.2 % here: the tolerance is the issue's
    assert v["f0_n"] == pytest.approx(TABLE1.f0_n, rel=0.01)
    assert v["presliding_m"] == pytest.approx(truth.presliding_m, rel=0.01)
    assert v["ke_vspr"] == pytest.approx(TABLE1.ke_vspr, rel=0.02)
    assert v["ks_npm"] == pytest.approx(TABLE1.ks_npm, rel=0.02)
    if truth.model == "lugre":
        assert v["bristle_damping_nspm"] == pytest.approx(300.0, rel=0.10)
        assert v["viscous_nspm"] == pytest.approx(40.0, rel=0.10)
    # the standard error says the small strokes pin x_ps
    assert fit.stderr["presliding_m"] < 0.02 * truth.presliding_m
    # the wrong models fit visibly worse than the noise (2 N)
    coulomb = report.friction_fits["coulomb"]
    assert coulomb.rms_weighted > 3 * fit.rms_weighted
    assert fit.rms_weighted == pytest.approx(2.0, rel=0.15)


def test_20mm_loops_barely_show_the_presliding_in_their_energy_but_do_in_their_shape(
    bristle_round_trip,
) -> None:
    truth, recs, report = bristle_round_trip
    # energy: the 20 mm loop loses x_ps / A of Coulomb's friction part (the 0.90 at
    # 2 mm), an equivalent damping a Coulomb seat with a 10 % lower f0 would have as well
    for t in report.tests:
        if abs(t.amplitude_m - 0.02) > 1e-4:
            continue
        u = 0.02 / truth.presliding_m
        share = 1.0 - math.tanh(u) / u
        _, c_coulomb = _true_coefficients(TABLE1, t.re_ohm, 0.02, 2.0)
        c_fric = 4 * TABLE1.f0_n / (math.pi * 0.02 * 4 * math.pi)
        c_expected = c_coulomb - c_fric * (1.0 - share)
        if truth.model == "lugre":  # its viscous term, and a little bristle damping
            c_expected += 40.0
        assert t.c_energy == pytest.approx(c_expected, rel=0.02), t.name
    # shape: fitted to the 20 mm records alone, Coulomb friction is 10 times the load cell's
    # noise, and takes its stiffness and damping for friction
    big = [r for r in recs if isinstance(r, records.ForceRecord) and "a20mm" in r.name]
    alone = identify.identify(big, known=TABLE1)
    coulomb = alone.friction_fits["coulomb"]
    assert coulomb.rms_weighted > 5 * alone.integrated.rms_weighted
    assert alone.integrated.friction != "coulomb"
    assert coulomb.values["ks_npm"] > 1.1 * TABLE1.ks_npm


def test_identify_text_lists_every_friction_model_and_the_choice(bristle_round_trip) -> None:
    truth, _, report = bristle_round_trip
    text = report.text()
    assert "Friction models (each fitted" in text
    chosen = [line for line in text.splitlines() if line.endswith("<- selected")]
    assert len(chosen) == 1 and chosen[0].split()[0] == truth.model
    d = report.to_dict()
    assert d["integrated"]["friction"] == truth.model
    assert set(d["friction_fits"]) == {"coulomb", "dahl", "lugre"}


def test_plots_show_the_small_stroke_loops(bristle_round_trip, tmp_path) -> None:
    pytest.importorskip("matplotlib")
    from regenctl.studies.design import plots

    _, recs, report = bristle_round_trip
    files = {p.name for p in plots.write_identify_plots(report, recs, str(tmp_path))}
    assert {"friction_small_strokes.png", "friction_loops.png"} <= files


def test_unknown_friction_choice_is_refused() -> None:
    with pytest.raises(identify.IdentifyError, match="unknown friction 'stiction'"):
        identify._fit_frictions([], [], TABLE1, None, "stiction")


# --- bounded reading (issue 14) ----------------------------------------------------------------
def _write(path, rows: list[str]) -> None:
    path.write_text("time_s,deflection_m,force_n,resistance_ohm\n" + "\n".join(rows) + "\n")


def _rows(n: int = 200, dt: float = 0.001, force: str = "-950") -> list[str]:
    return [f"{k * dt!r},{0.02 * math.sin(k * 0.05):.6f},{force},5" for k in range(n)]


def test_a_huge_sparse_file_is_refused_by_its_size_before_reading(tmp_path) -> None:
    import resource

    path = tmp_path / "sparse.csv"
    with open(path, "wb") as f:
        f.truncate(2 * 1024**3)  # 2 GB of holes: no disk used
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(records.RecordError, match=r"2147483648 bytes, more than the 67108864"):
        records.read_record(path)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50_000  # kB


def test_one_long_line_of_nul_bytes_is_a_one_line_error(tmp_path) -> None:
    path = tmp_path / "nul.csv"
    path.write_bytes(b"time_s,deflection_m,force_n,resistance_ohm\n" + b"\0" * 300_000 + b"\n")
    with pytest.raises(records.RecordError, match=r"line 2: not CSV"):
        records.read_record(path)


@pytest.mark.parametrize(
    ("rows", "match"),
    [
        (_rows(force="1e308"), r"line 2: force_n: 1e\+308 N is outside the plausible range"),
        (_rows(force="-2e6"), r"force_n: -2e\+06 N is outside"),
        ([r.replace(",5", ",-1") for r in _rows()], "resistance_ohm: -1 Ohm is outside"),
        ([f"{k * 1e300!r},0.01,-950,5" for k in range(200)], r"time_s: 1e\+300 s is outside"),
        ([f"{k * 1.0!r},0.01,-950,5" for k in range(200)], r"time step 1 s is outside"),
        ([f"{k * 1e-8!r},0.01,-950,5" for k in range(200)], r"time step 1e-08 s is outside"),
        (
            [*_rows(50), "0.05,5.0,-950,5", *_rows(200)[51:]],
            r"line 52: deflection_m: 5 m is outside the plausible range \[-1, 1\] m",
        ),
    ],
)
def test_absurd_values_are_refused_with_one_line(tmp_path, rows: list[str], match: str) -> None:
    path = tmp_path / "absurd.csv"
    _write(path, rows)
    with pytest.raises(records.RecordError, match=match) as info:
        records.read_record(path)
    assert "\n" not in str(info.value) and str(info.value).startswith(str(path))


def test_a_fifo_is_refused_without_blocking(tmp_path) -> None:
    import os

    path = tmp_path / "fifo.csv"
    os.mkfifo(path)
    with pytest.raises(records.RecordError, match="not a regular file"):
        records.read_record(path)


def test_identify_on_the_command_line_gives_one_line_and_exit_2(tmp_path, capsys) -> None:
    from regenctl.cli import main

    path = tmp_path / "huge.csv"
    _write(path, _rows(force="1e308"))
    assert main(["identify", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "force_n: 1e+308 N is outside the plausible range [-1e+06, 1e+06] N" in err
