"""The one compiled extension: the planning laws' trajectory cost.

Everything else about the package is declared in pyproject.toml; setuptools reads both. The
extension is plain C on the CPython API (no numpy headers, no JIT: it loads under the service's
MemoryDenyWriteExecute=yes); regenctl/runtime/control/planner.py says why it exists and keeps the
numpy form it is tested against. ``make ext`` rebuilds it in place.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "regenctl.runtime.control._planner",
            sources=["regenctl/runtime/control/_planner.c"],
        )
    ]
)
