"""Shared harness of the hostile-input fuzz suite (hypothesis).

Every case calls the command line in-process (``regenctl.cli.main([...])``) or the reader
directly, under a watchdog (``signal.setitimer``: a case still running after ``HANG_S`` is a
hang and fails the test), and classifies the outcome:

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
#: Seconds a single case may take before it counts as a hang.
HANG_S = float(os.environ.get("REGENCTL_FUZZ_HANG_S", "20"))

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
    """A case ran longer than HANG_S."""


@contextlib.contextmanager
def watchdog(seconds: float = HANG_S) -> Iterator[None]:
    def fire(_signum, _frame):
        raise Hang(f"still running after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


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
