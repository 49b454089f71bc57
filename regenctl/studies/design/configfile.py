"""``regenctl design --write``: the designed gains into a config file's ``control.gains``.

The file is edited by the one config writer (:mod:`regenctl.studies.configfile`: comments and
layout kept, checked with the daemon's loader, replaced atomically with its mode); only
``control.gains`` changes, each gain rounded to six significant digits (plenty for a gain, and
the file stays readable).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from regenctl.studies.configfile import ConfigWriteError, write_keys

__all__ = ["ConfigWriteError", "write_gains"]


def write_gains(path: str | os.PathLike[str], gains: Sequence[float]) -> str:
    """Write ``gains`` (k1 N/m, k2 N s/m) into ``path``'s ``control.gains``; return the new text.

    Raises ConfigWriteError when the file cannot take them, or the result would not load
    (the loader's message names the key); the file is then left as it was.
    """
    return write_keys(path, {"control.gains": [float(f"{g:.6g}") for g in gains]})
