"""The telemetry schema's units agree with the unit suffix of each column's name."""

from __future__ import annotations

from regenctl.runtime.telemetry.schema import (
    COLUMN_SPECS,
    COLUMNS,
    DESCRIPTIONS,
    INTEGER_COLUMN_NAMES,
    UNITS,
)

SUFFIX_UNITS = {
    "_s": "s",
    "_m": "m",
    "_mps": "m/s",
    "_mps2": "m/s^2",
    "_n": "N",
    "_ohm": "Ohm",
    "_deg": "deg",
    "_a": "A",
    "_v": "V",
    "_w": "W",
    "_us": "us",
}


def test_every_column_has_one_unit_and_a_description_in_row_order():
    assert [c for c, _, _ in COLUMN_SPECS] == list(COLUMNS)
    assert len(set(COLUMNS)) == len(COLUMNS)
    assert all(DESCRIPTIONS[c] for c in COLUMNS)


def test_the_unit_is_the_one_the_name_ends_in_and_codes_have_none():
    for c in COLUMNS:
        suffix = "_" + c.rsplit("_", 1)[1] if "_" in c else ""
        if c in INTEGER_COLUMN_NAMES:
            assert UNITS[c] == "", c
        else:
            assert UNITS[c] == SUFFIX_UNITS[suffix], c
