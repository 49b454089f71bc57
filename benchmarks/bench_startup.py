"""Start-up of each command: wall time from exec to its first line of output, beside Python's own.

    .venv/bin/python benchmarks/bench_startup.py [--runs 9] [--no-bytecode] [--json FILE]

Per command the process is started ``--runs`` times (after one warm-up run); the time is from
just before ``exec`` to the first complete line on standard output or standard error (what a
user or systemd first sees: the help text, the status client's answer or its error, the
check's first line, the daemon's first log line), then the process is stopped. Printed: the
median and the fastest run, and the median as a multiple of the baseline, ``python -c
"print()"`` started the same way: on a loaded machine the ratio is the figure to compare
(issue 13 asks for every command's first line within 0.5 s on a quiet machine).

Bytecode: the environment may set PYTHONDONTWRITEBYTECODE (this sandbox does), which makes
every import compile its module from source. An installed package has its bytecode (pip
compiles it), so by default the runs here are made without that variable and the warm-up run
writes ``__pycache__``; ``--no-bytecode`` keeps the environment as it is.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def regenctl() -> list[str]:
    """The console script next to this interpreter (what a user runs), else ``-m``."""
    script = Path(sys.executable).with_name("regenctl")
    return [str(script)] if script.exists() else [sys.executable, "-m", "regenctl.cli"]


def first_line_s(argv: list[str], env: dict[str, str], timeout_s: float = 120.0) -> float:
    """Seconds from just before exec to the first whole line on stdout or stderr."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        argv, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    sel = selectors.DefaultSelector()
    for stream in (proc.stdout, proc.stderr):
        sel.register(stream, selectors.EVENT_READ)
    seen = dict.fromkeys((proc.stdout, proc.stderr), b"")
    elapsed = None
    try:
        while elapsed is None and sel.get_map():
            events = sel.select(timeout=max(0.0, t0 + timeout_s - time.perf_counter()))
            if not events:
                raise TimeoutError(f"{argv}: no line within {timeout_s:g} s")
            for key, _ in events:
                data = os.read(key.fileobj.fileno(), 65536)
                if not data:
                    sel.unregister(key.fileobj)
                    continue
                seen[key.fileobj] += data
                if b"\n" in seen[key.fileobj]:
                    elapsed = time.perf_counter() - t0
                    break
        if elapsed is None:  # ended without a line
            elapsed = time.perf_counter() - t0
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        sel.close()
    return elapsed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=9, help="timed runs per command (default 9)")
    ap.add_argument(
        "--no-bytecode", action="store_true", help="keep PYTHONDONTWRITEBYTECODE if it is set"
    )
    ap.add_argument("--json", metavar="FILE", default=None, help="also write the figures here")
    args = ap.parse_args(argv)

    env = dict(os.environ)
    if not args.no_bytecode:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
    tmp = tempfile.mkdtemp(prefix="regenctl-startup-")
    cli = regenctl()
    cases: list[tuple[str, list[str]]] = [
        ("python -c print()  (baseline)", [sys.executable, "-c", "print()"]),
        ("regenctl --help", [*cli, "--help"]),
        ("regenctl status (no daemon)", [*cli, "status", "--socket", f"{tmp}/none.sock"]),
        ("regenctl check-config (CAN + serial)", [*cli, "check-config", "config/regenctl.yaml"]),
        ("regenctl check-config (sim)", [*cli, "check-config", "config/sim.yaml"]),
        ("regenctl run --help", [*cli, "run", "--help"]),
        (
            "regenctl run (sim, first log line)",
            [*cli, "run", "--config", "config/sim.yaml", "--telemetry", f"{tmp}/t.csv"],
        ),
    ]
    rows = []
    print(f"{args.runs} runs each after a warm-up; bytecode cache: "
          f"{'as the environment says' if args.no_bytecode else 'on'}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")  # fmt: skip
    print(f"{'command':<40} {'median s':>9} {'fastest s':>10} {'x baseline':>11}")
    base = None
    for name, cmd in cases:
        first_line_s(cmd, env)  # warm-up: page cache, bytecode
        times = [first_line_s(cmd, env) for _ in range(args.runs)]
        med = statistics.median(times)
        base = med if base is None else base
        rows.append({"command": name, "median_s": med, "fastest_s": min(times), "x": med / base})
        print(f"{name:<40} {med:9.3f} {min(times):10.3f} {med / base:11.1f}")
    shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
