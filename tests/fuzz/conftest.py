"""Shared harness of the hostile-input fuzz suite (hypothesis).

Every case calls the command line in-process (``regenctl.cli.main([...])``) or the reader
directly, under a watchdog (``signal.setitimer``: a case that has used ``HANG_S`` of CPU time,
or is still running after ``HANG_WALL_S`` of wall time, is a hang and fails the test), and
classifies the outcome:

* ``accepted``: exit 0 (or the reader returned data, which the test then checks);
* ``clean_error``: exit 2 (a bad command-line value or input file) or 78 (a bad config file)
  with exactly one line on standard error, ``error: ...``;
* anything else (a traceback, another exit status, several lines, a hang) fails the test.

Examples per property: ``REGENCTL_FUZZ_EXAMPLES`` (default :data:`DEFAULT_EXAMPLES`, what
``make test`` runs); e.g. ``REGENCTL_FUZZ_EXAMPLES=5000 pytest tests/fuzz`` is the longer
campaign. The counts are printed at the end of the run and, with ``REGENCTL_FUZZ_REPORT=<file>``,
written there as JSON (the README's table comes from it).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
from collections import defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import pytest
from hypothesis import HealthCheck, settings

DEFAULT_EXAMPLES = 200
EXAMPLES = int(os.environ.get("REGENCTL_FUZZ_EXAMPLES", DEFAULT_EXAMPLES))
#: CPU seconds a single case may use before it counts as a hang (a spinning parser). CPU time,
#: not wall time: a loaded machine (other processes, the other pytest-xdist worker) stretches
#: the wall time of a case, not the CPU it needs.
HANG_S = float(os.environ.get("REGENCTL_FUZZ_HANG_S", "20"))
#: Wall seconds a single case may take before it counts as a hang (one blocked for good, e.g. on
#: a FIFO, uses no CPU): far beyond a healthy case on a loaded machine.
HANG_WALL_S = float(os.environ.get("REGENCTL_FUZZ_HANG_WALL_S", "120"))

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=os.environ.get("REGENCTL_FUZZ_RANDOM", "") == "",
    database=None,
)

#: property -> outcome -> count (accepted, clean_error, crash, hang)
TALLY: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))


class Hang(Exception):
    """A case used HANG_S of CPU time or ran HANG_WALL_S of wall time."""


@contextlib.contextmanager
def watchdog(cpu_s: float = HANG_S, wall_s: float = HANG_WALL_S) -> Iterator[None]:
    """Raise :class:`Hang` in the body after ``cpu_s`` of this process's CPU time
    (``ITIMER_PROF``: a spin) or ``wall_s`` of wall time (``ITIMER_REAL``: blocked), whichever
    comes first."""

    def fire(signum, _frame):
        what = f"{cpu_s:g} s of CPU" if signum == signal.SIGPROF else f"{wall_s:g} s"
        raise Hang(f"still running after {what}")

    old = {s: signal.signal(s, fire) for s in (signal.SIGALRM, signal.SIGPROF)}
    signal.setitimer(signal.ITIMER_PROF, cpu_s)
    signal.setitimer(signal.ITIMER_REAL, wall_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.setitimer(signal.ITIMER_PROF, 0)
        for s, h in old.items():
            signal.signal(s, h)


@dataclass
class Outcome:
    code: int
    out: str
    err: str

    @property
    def clean_error(self) -> bool:
        """Exit 2 or 78 and one ``error:`` line, after nothing but ``warning:`` lines."""
        lines = self.err.splitlines()
        return (
            self.code in (2, 78)
            and len(lines) >= 1
            and lines[-1].startswith("error: ")
            and all(x.startswith("warning: ") for x in lines[:-1])
        )


def run_cli(prop: str, argv: Sequence[str]) -> Outcome:
    """``regenctl.cli.main(argv)`` in-process, classified and counted under ``prop``.

    Fails (raises AssertionError) on a crash, a hang or an error that is not one clean line.
    """
    from regenctl.cli import main
    from regenctl.runtime import log as rlog

    out, err = io.StringIO(), io.StringIO()
    tally = TALLY[prop]
    tally["cases"] += 1
    try:
        with watchdog(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(list(argv))
    except Hang:
        tally["hangs"] += 1
        raise
    except BaseException:
        tally["crashes"] += 1
        raise
    finally:
        rlog.shutdown(0.5)
    res = Outcome(int(code), out.getvalue(), err.getvalue())
    if res.code == 0:
        tally["accepted"] += 1
        return res
    if not res.clean_error:
        tally["crashes"] += 1
        raise AssertionError(
            f"{list(argv)}: exit {res.code}, stderr not one 'error:' line:\n{res.err[-2000:]}"
        )
    tally["clean_errors"] += 1
    return res


def count(prop: str, outcome: str) -> None:
    """Count one case of a property that does not go through the CLI."""
    TALLY[prop]["cases"] += 1
    TALLY[prop][outcome] += 1


@pytest.fixture
def fuzz_dir(tmp_path_factory) -> str:
    """A directory for the files a property writes (one per test, reused across examples)."""
    return str(tmp_path_factory.mktemp("fuzz"))


def merge_tally(other: dict[str, dict[str, int]]) -> None:
    """Add another process's counts (a pytest-xdist worker's) to :data:`TALLY`."""
    for prop, counts in other.items():
        for k, v in counts.items():
            TALLY[prop][k] += v


def pytest_sessionfinish(session):
    """Under pytest-xdist a worker hands its counts to the controller, which prints the table
    (see tests/conftest.py)."""
    workeroutput = getattr(session.config, "workeroutput", None)
    if workeroutput is not None and TALLY:
        workeroutput["regenctl_fuzz_tally"] = {p: dict(t) for p, t in TALLY.items()}


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if not TALLY:
        return
    tr = terminalreporter
    tr.section(f"regenctl fuzz: {EXAMPLES} examples per property")
    total: dict[str, int] = defaultdict(int)
    for prop in sorted(TALLY):
        t = TALLY[prop]
        for k, v in t.items():
            total[k] += v
        tr.write_line(
            f"{prop:>18}: {t['cases']:6d} cases, {t['accepted']:6d} accepted, "
            f"{t['clean_errors']:6d} clean errors, {t['crashes']} crashes, {t['hangs']} hangs"
        )
    tr.write_line(
        f"{'total':>18}: {total['cases']:6d} cases, {total['accepted']:6d} accepted, "
        f"{total['clean_errors']:6d} clean errors, {total['crashes']} crashes, "
        f"{total['hangs']} hangs"
    )
    report = os.environ.get("REGENCTL_FUZZ_REPORT")
    if report:
        with open(report, "w") as f:
            json.dump({"examples": EXAMPLES, "properties": TALLY, "total": total}, f, indent=2)
