"""Telemetry writer cost, without the loop: the control thread's ``record`` per row and the whole
process's CPU per row (record + the writer thread's format and write), flooding the writer.

Prints figures, asserts nothing. Flooding is the writer's worst case: at 100 Hz each batch of 10
rows is written alone while the control thread sleeps; here both threads run at once, so
``record`` also pays for the GIL hand-overs, and CPU time is the steadier figure on a loaded
machine. ``benchmarks/bench_loop.py`` gives the figures inside the loop.

Usage: .venv/bin/python benchmarks/bench_telemetry.py [--rows N] [--repeat R]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from regenctl.runtime.telemetry.schema import COLUMNS, INTEGER_COLUMN_NAMES
from regenctl.runtime.telemetry.writer import TelemetryConfig, TelemetryWriter


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n = args.rows
    rows = [
        tuple(
            i if c == "cycle" else 0 if c in INTEGER_COLUMN_NAMES else 0.001 * i + 0.123456789
            for c in COLUMNS
        )
        for i in range(n)
    ]
    rec_ns, cpu_us, size = [], [], 0
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "t.csv")
            w = TelemetryWriter(TelemetryConfig(batch_rows=10, rotate_mb=1000.0), path)
            w.max_queued_rows = 10 * n  # shed nothing: the cost of every row
            w.open()
            c0, t0 = time.process_time(), time.perf_counter()
            record = w.record
            for r in rows:
                record(r)
            t1 = time.perf_counter()
            w.close()
            c1 = time.process_time()
            if w.rows_written != n:
                raise SystemExit(f"rows_written {w.rows_written} of {n}: {w.error}")
            size = os.path.getsize(path)
            rec_ns.append((t1 - t0) / n * 1e9)
            cpu_us.append((c1 - c0) / n * 1e6)
    print(f"{n} rows of {len(COLUMNS)} columns, {size / n:.0f} bytes a row, best of {args.repeat}:")
    print(f"  record (control thread, wall)           {min(rec_ns):7.0f} ns a row")
    print(f"  process CPU (record + format + write)   {min(cpu_us):7.2f} us a row")


if __name__ == "__main__":
    main()
