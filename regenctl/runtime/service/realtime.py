"""The real-time setup of the control thread: SCHED_FIFO, CPU pinning, locked memory and the
collector out of the cycle; every refusal is recorded (``RealtimeState.degraded``), never fatal."""

from __future__ import annotations

import contextlib
import gc
import os
from dataclasses import dataclass, field
from typing import Any

from hal.base import libc

#: GIL switch interval for the daemon: a background thread hands the GIL back within 0.5 ms
#: (Python's default is 5 ms) when the control thread wakes.
SWITCH_INTERVAL_S = 0.0005


@dataclass
class RealtimeState:
    """What the real-time setup got; ``degraded`` lists every refusal (shown in the status)."""

    policy: str = "SCHED_OTHER"
    priority: int = 0
    cpu: int | None = None
    memory_locked: bool = False
    gc: str = "default"
    degraded: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "priority": self.priority,
            "cpu": self.cpu,
            "memory_locked": self.memory_locked,
            "gc": self.gc,
            "degraded": list(self.degraded),
        }


_MCL_CURRENT = 1
_MCL_FUTURE = 2


def _mlockall() -> str:
    """mlockall(MCL_CURRENT | MCL_FUTURE); '' on success, else the error text."""
    import ctypes

    try:
        if libc().mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            return ""
        return os.strerror(ctypes.get_errno())
    except (OSError, AttributeError) as exc:
        return str(exc)


def lock_memory(st: RealtimeState) -> None:
    """mlockall for the whole process, before the loop starts (it takes about a second with
    numba's code mapped: never inside the cycle). A refusal goes to ``st.degraded``."""
    error = _mlockall()
    if error:
        st.degraded.append(f"mlockall refused: {error}")
    else:
        st.memory_locked = True


def realtime_setup(
    priority: int, cpu: int, log: Any, st: RealtimeState | None = None
) -> RealtimeState:
    """Make the calling thread the control thread: SCHED_FIFO at ``priority`` (0: keep normal
    scheduling), pinned to ``cpu`` (-1: any), the collector off (the loop calls
    :func:`collect_in_slack` instead). Every refusal (also an earlier :func:`lock_memory`'s) is
    logged as an error and recorded in ``degraded``; the daemon runs on without it."""
    st = st or RealtimeState()
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            st.policy, st.priority = "SCHED_FIFO", priority
        except (OSError, AttributeError) as exc:
            st.degraded.append(f"SCHED_FIFO {priority} refused: {exc}")
    if cpu >= 0:
        try:
            os.sched_setaffinity(0, {cpu})
            st.cpu = cpu
        except (OSError, AttributeError, ValueError) as exc:
            st.degraded.append(f"pinning to CPU {cpu} refused: {exc}")
    gc.disable()
    st.gc = "off in the cycle; generations 0-1 collected right after a stats line"
    for text in st.degraded:
        log.error("realtime_degraded", detail=text)
    log.info("realtime", **st.as_dict())
    return st


def realtime_undo(st: RealtimeState) -> None:
    """Back to normal scheduling on every CPU, memory unlocked and the collector on (when the
    run is over)."""
    if st.policy == "SCHED_FIFO":
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if st.cpu is not None:
        with contextlib.suppress(OSError, AttributeError):
            os.sched_setaffinity(0, range(os.cpu_count() or 1))
    if st.memory_locked:  # a process that goes on (a test, a tool) must not stay locked
        with contextlib.suppress(OSError, AttributeError):
            if libc().munlockall() == 0:
                st.memory_locked = False
    gc.enable()


def collect_in_slack() -> None:
    """Collect the young generations now, in the slack right after a cycle (~0.1-1.6 ms)."""
    gc.collect(1)
