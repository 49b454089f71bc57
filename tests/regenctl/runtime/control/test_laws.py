"""Control laws (Eq. 18 and baselines) and the command-line parser."""

from __future__ import annotations

import pytest

from regenctl.runtime.control.laws import (
    DEFAULT_SKYHOOK_NS_M,
    PAPER_GAINS,
    FixedResistanceLaw,
    HInfinityLaw,
    SkyhookLaw,
    parse_controller,
)


def test_hinf_force_is_k_times_state() -> None:
    law = HInfinityLaw()
    assert law.gains == PAPER_GAINS == (4600.0, -600.0)
    # u = k1 (zs - zv) + k2 zs'; h' plays no part.
    assert law.force(0.01, 0.2, 99.0) == pytest.approx(4600.0 * 0.01 - 600.0 * 0.2)
    assert HInfinityLaw((1.0, 2.0)).force(3.0, 4.0, 0.0) == pytest.approx(11.0)
    assert law.fixed_re_ohm is None


def test_skyhook_opposes_seat_velocity() -> None:
    law = SkyhookLaw()
    assert law.c_sky_ns_m == DEFAULT_SKYHOOK_NS_M == 1500.0
    assert law.force(0.05, 0.1, -3.0) == pytest.approx(-150.0)
    assert SkyhookLaw(800.0).force(0.0, -0.5, 0.0) == pytest.approx(400.0)
    assert law.fixed_re_ohm is None


def test_fixed_law_bypasses_the_force_mapping() -> None:
    law = FixedResistanceLaw(12.5)
    assert law.fixed_re_ohm == 12.5
    with pytest.raises(TypeError):
        law.force(0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("hinf", HInfinityLaw()),
        ("hinf:5000,-700", HInfinityLaw((5000.0, -700.0))),
        (" HInf : 1e3 , -2.5 ", HInfinityLaw((1000.0, -2.5))),
        ("skyhook", SkyhookLaw()),
        ("skyhook:900", SkyhookLaw(900.0)),
        ("fixed:0", FixedResistanceLaw(0.0)),
        ("fixed:50", FixedResistanceLaw(50.0)),
    ],
)
def test_parse_controller_accepts_the_command_line_forms(text: str, expected: object) -> None:
    assert parse_controller(text) == expected


@pytest.mark.parametrize(
    "text",
    [
        "",
        "hinf:",
        "hinf:1",
        "hinf:1,2,3",
        "hinf:a,b",
        "hinf:nan,1",
        "skyhook:",
        "skyhook:-5",
        "skyhook:inf",
        "fixed",
        "fixed:",
        "fixed:-1",
        "fixed:1,2",
        "pid",
        "lqr:1,2",
    ],
)
def test_parse_controller_rejects_bad_input_showing_the_expected_forms(text: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_controller(text)
    msg = str(info.value)
    assert repr(text) in msg
    for form in ("'hinf'", "'hinf:<k1>,<k2>'", "'skyhook'", "'skyhook:<c N s/m>'", "'fixed:<Ohm>'"):
        assert form in msg


@pytest.mark.parametrize(
    "law", [HInfinityLaw((4321.5, -123.25)), SkyhookLaw(777.0), FixedResistanceLaw(3.25)]
)
def test_spec_round_trips_through_the_parser(law: object) -> None:
    assert parse_controller(law.spec()) == law  # type: ignore[attr-defined]


def test_laws_are_immutable_and_hashable() -> None:
    law = HInfinityLaw()
    with pytest.raises(AttributeError):
        law.k1 = 1.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        FixedResistanceLaw(1.0).fixed_re_ohm = 2.0  # type: ignore[misc]
    assert len({HInfinityLaw(), HInfinityLaw(), SkyhookLaw()}) == 2
    assert HInfinityLaw() != SkyhookLaw()


def test_law_constructors_reject_bad_numbers() -> None:
    with pytest.raises(ValueError):
        HInfinityLaw((1.0,))  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        HInfinityLaw((float("nan"), 1.0))
    with pytest.raises(ValueError):
        SkyhookLaw(-1.0)
    with pytest.raises(ValueError):
        FixedResistanceLaw(-0.1)
