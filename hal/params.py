"""Declaring parameters once: default, unit, bounds, description, live flag.

Every tunable number of the HAL and of the controller is a field of a frozen dataclass declared
with :func:`param`. The config loader (``regenctl.config``) walks those dataclasses to validate a
YAML file and to print the effective configuration, so a parameter's unit, bounds and meaning are
written in exactly one place, next to the code that uses it.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def param(
    default: Any,
    *,
    unit: str = "",
    doc: str = "",
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    live: bool = False,
) -> Any:
    """A dataclass field carrying schema metadata.

    Args:
        default: the default value (a factory is used for lists, tuples are kept as they are).
        unit: SI unit of the value ("m", "N s/m", "Ohm", "deg/s", ...), empty when dimensionless.
        doc: one line saying what the parameter is (with the paper's equation number if any).
        lo, hi: inclusive numeric bounds, checked for numbers and for each element of a sequence.
        choices: allowed values for a string parameter.
        live: True when the value may be changed on a running daemon at a cycle boundary
            (hot reload); False when a restart is needed.
    """
    meta = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "choices": choices, "live": live}
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata=meta)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(
            default_factory=lambda: dataclasses.replace(default), metadata=meta
        )
    return dataclasses.field(default=default, metadata=meta)


def section(factory: Any, *, doc: str = "") -> Any:
    """A nested parameter group (another dataclass), built by ``factory`` by default."""
    return dataclasses.field(default_factory=factory, metadata={"doc": doc, "section": True})
