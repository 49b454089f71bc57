"""Validation of config mappings against parameter dataclasses."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from hal.params import (
    ConfigError,
    build,
    check_numbers,
    iter_params,
    param,
    render,
    section,
    to_plain,
)


@dataclass(frozen=True)
class Inner:
    r_ohm: float = param(5.0, unit="Ohm", lo=0.0, hi=50.0, doc="a resistance")
    n: int = param(3, lo=1, hi=10)


@dataclass(frozen=True)
class Outer:
    gains: tuple[float, float] = param((4600.0, -600.0), unit="N/m, N s/m", live=True)
    law: str = param("hinf", choices=("hinf", "fixed"))
    on: bool = param(True)
    inner: Inner = section(Inner, doc="nested")


def test_defaults_fill_missing_keys():
    cfg = build(Outer, {"inner": {"n": 4}})
    assert cfg == Outer(inner=Inner(n=4))


@pytest.mark.parametrize(
    ("data", "key", "message"),
    [
        ({"gains": [1, 2, 3]}, "gains", "expected 2 numbers, got 3"),
        ({"gains": "fast"}, "gains", "expected a list"),
        ({"law": "pid"}, "law", "expected one of hinf, fixed"),
        ({"on": "yes"}, "on", "expected true or false"),
        ({"inner": {"r_ohm": 60}}, "inner.r_ohm", "above the maximum 50.0 Ohm"),
        ({"inner": {"r_ohm": -1}}, "inner.r_ohm", "below the minimum 0.0 Ohm"),
        ({"inner": {"n": 2.5}}, "inner.n", "expected a whole number"),
        ({"inner": {"r_ohm": "abc"}}, "inner.r_ohm", "expected a number"),
        ({"inner": {"r_ohm": float("nan")}}, "inner.r_ohm", "NaN"),
        ({"inner": {"r_ohm": True}}, "inner.r_ohm", "expected a number"),
        ({"inner": 3}, "inner", "expected a mapping"),
        ({"inner": {"bogus": 1}}, "inner.bogus", "unknown option (valid here: r_ohm, n)"),
        ({"gainz": [1, 2]}, "gainz", "unknown option"),
    ],
)
def test_bad_values_name_the_key_and_the_problem(data, key, message):
    with pytest.raises(ConfigError) as ei:
        build(Outer, data)
    assert ei.value.key == key
    assert message in ei.value.message
    assert str(ei.value.with_source("x.yaml")).startswith(f"x.yaml: {key}: ")


def test_quoted_numbers_are_not_numbers():
    with pytest.raises(ConfigError, match="expected a number, got string '5'"):
        build(Inner, {"r_ohm": "5"})


def test_an_empty_section_takes_its_defaults():
    assert build(Outer, {"inner": None}) == Outer()


def test_render_shows_values_units_and_live_flag():
    text = render(Outer())
    assert "gains: [4600.0, -600.0]  # [N/m, N s/m] (live)" in text
    assert "  r_ohm: 5.0  # [Ohm] a resistance" in text


def test_plain_and_iter_round_trip():
    cfg = Outer()
    assert build(Outer, to_plain(cfg)) == cfg
    keys = [k for k, _v, _m in iter_params(cfg)]
    assert keys == ["gains", "law", "on", "inner.r_ohm", "inner.n"]


@dataclass(frozen=True)
class Checked:
    r_ohm: float = param(5.0, unit="Ohm", lo=0.0, hi=50.0)
    n: int = param(3, lo=1, hi=10)
    t_s: float = param(float("inf"), lo=0.0)  # an infinite default: infinity allowed
    free: float = param(1.0)  # no bounds declared: any finite float, as a file would take
    name: str = param("a", choices=("a", "b"))

    def __post_init__(self) -> None:
        check_numbers(self)


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(r_ohm=-1.0), "r_ohm: -1.0 is below the minimum 0.0 Ohm"),
        (dict(r_ohm=51.0), "r_ohm: 51.0 is above the maximum 50.0 Ohm"),
        (dict(r_ohm=float("nan")), "r_ohm: expected a number, got NaN"),
        (dict(r_ohm=float("inf")), "r_ohm: expected a finite number"),
        (dict(r_ohm="5"), "r_ohm: expected a number, got string '5'"),
        (dict(n=3.0), "n: expected a whole number, got number 3.0"),
        (dict(n=True), "n: expected a whole number, got boolean True"),
        (dict(n=11), "n: 11 is above the maximum 10"),
        (dict(t_s=-1.0), "t_s: -1.0 is below the minimum 0.0"),
        (dict(free=float("nan")), "free: expected a number, got NaN"),
    ],
)
def test_check_numbers_holds_an_instance_built_in_code_to_its_declared_bounds(
    changes, message
) -> None:
    with pytest.raises(ValueError) as err:
        Checked(**changes)
    assert str(err.value).startswith(message)


def test_check_numbers_accepts_what_the_declaration_allows() -> None:
    ok = Checked(r_ohm=50.0, n=10, t_s=float("inf"), free=-1e300)
    assert ok.n == 10 and ok.t_s == float("inf")
    # built from a file, the same check names the file's key
    with pytest.raises(ConfigError, match=r"^x\.yaml: r_ohm: 60.0 is above the maximum"):
        try:
            build(Checked, {"r_ohm": 60.0})
        except ConfigError as exc:
            raise exc.with_source("x.yaml") from None
