"""python-can, imported for the daemon without its MF4 (asammdf) support.

``import can`` imports ``can.io``, whose ``can.io.mf4`` imports asammdf when it is installed, and
asammdf imports pandas: 2.5 s of a 3 s start-up on this machine when the records extra
(``regenctl[records]``, asammdf for ``regenctl export``) sits in the same environment, for a
writer the daemon never uses (its CAN traces are BLF, ASC or candump .log:
:data:`hal.can.bus.RECORD_SUFFIXES`). While python-can is imported here, asammdf is marked
absent (``sys.modules["asammdf"] = None`` makes its ``import`` raise ImportError, which
python-can handles: its MF4 reader and writer report themselves unavailable); the mark is
removed right after, so a desk tool in the same process still imports asammdf itself. When
asammdf was already imported, nothing is changed.
"""

from __future__ import annotations

import importlib
import sys
from types import ModuleType


def _import_can() -> ModuleType:
    if "can" in sys.modules:
        return sys.modules["can"]
    marked = "asammdf" not in sys.modules
    if marked:
        sys.modules["asammdf"] = None  # type: ignore[assignment]
    try:
        return importlib.import_module("can")
    finally:
        if marked and sys.modules.get("asammdf", 0) is None:
            del sys.modules["asammdf"]


#: The ``can`` package (python-can).
can = _import_can()
