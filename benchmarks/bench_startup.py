"""Start-up of each command: wall time from exec to its first line of output, beside Python's own.

    .venv/bin/python benchmarks/bench_startup.py [--runs 9] [--no-bytecode] [--json FILE]

Per command the process is started ``--runs`` times (after one warm-up run); the time is from
just before ``exec`` to the first complete line on standard output or standard error (what a
user or systemd first sees: the help text, the status client's answer or its error, the
check's first line, the daemon's first log line), then the process is stopped. Printed: the
median and the fastest run, and the median as a multiple of the baseline, ``python -c
"print()"`` started the same way: on a loaded machine the ratio is the figure to compare
(issue 13 asks for every command's first line within 0.5 s on a quiet machine).

READY: ``regenctl run`` is also timed from exec to its ``READY=1`` on a notify socket of this
benchmark's own (``NOTIFY_SOCKET``, as systemd gives a ``Type=notify`` unit), sent after the first
good cycle: on the bench config (CAN + serial, the vehicle daemon's interfaces, with the plant
process ``regenctl plant`` on the other side, started once before these runs) and on the
simulated seat (numba's cache warm after the warm-up run). Issue 13: READY within 1.5 s (vehicle
interfaces) and 2 s (simulated seat) on a warm machine. ``--ready-only`` times only these.

Bytecode: the environment may set PYTHONDONTWRITEBYTECODE (this sandbox does), which makes
every import compile its module from source. An installed package has its bytecode (pip
compiles it), so by default the runs here are made without that variable and the warm-up run
writes ``__pycache__``; ``--no-bytecode`` keeps the environment as it is.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import selectors
import shutil
import signal
import socket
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


def cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used so far (``/proc/<pid>/stat``)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def ready_s(
    argv: list[str], env: dict[str, str], tmp: str, timeout_s: float = 120.0
) -> tuple[float, float]:
    """Seconds from just before exec to ``READY=1`` on a notify socket, and the CPU seconds the
    process had used by then (on a loaded machine the wall time waits for a CPU, the CPU time
    does not); then SIGTERM, wait."""
    path = os.path.join(tmp, f"notify-{time.monotonic_ns()}")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        argv, cwd=ROOT, env={**env, "NOTIFY_SOCKET": path}, stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        while True:
            left = t0 + timeout_s - time.perf_counter()
            if left <= 0 or proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace")[-1500:] if proc.stderr else ""
                raise TimeoutError(f"{argv}: no READY=1 (exit {proc.poll()}): {err}")
            sock.settimeout(min(left, 0.5))
            try:
                msg = sock.recv(4096)
            except TimeoutError:
                continue
            if b"READY=1" in msg.split(b"\n"):
                return time.perf_counter() - t0, cpu_s(proc.pid)
    finally:
        sock.close()
        os.unlink(path)
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def bench_config(tmp: str) -> str:
    """config/bench.yaml with this run's own pty path and multicast port (no other bench hit)."""
    rnd = random.Random(os.getpid())
    text = (ROOT / "config" / "bench.yaml").read_text()
    text = text.replace("/tmp/regenctl-bench/rheostat", f"{tmp}/rheostat")
    text = text.replace("239.74.163.9", f"239.74.163.{rnd.randint(100, 199)}")
    text = text.replace("port=43179", f"port={rnd.randint(43200, 43999)}")
    path = os.path.join(tmp, "bench.yaml")
    Path(path).write_text(text)
    return path


def start_plant(cli: list[str], cfg: str, tmp: str, env: dict[str, str]) -> subprocess.Popen:
    """``regenctl plant`` on ``cfg``, once its pty is linked at hal.serial.url."""
    log = open(os.path.join(tmp, "plant.log"), "wb")  # noqa: SIM115 (the plant's lifetime)
    proc = subprocess.Popen([*cli, "plant", "--config", cfg], cwd=ROOT, env=env,
                            stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    link = Path(tmp, "rheostat")
    end = time.monotonic() + 120
    while not link.is_symlink():
        if proc.poll() is not None or time.monotonic() > end:
            raise RuntimeError("the plant did not start: " + Path(tmp, "plant.log").read_text())
        time.sleep(0.05)
    return proc


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=9, help="timed runs per command (default 9)")
    ap.add_argument(
        "--no-bytecode", action="store_true", help="keep PYTHONDONTWRITEBYTECODE if it is set"
    )
    ap.add_argument("--json", metavar="FILE", default=None, help="also write the figures here")
    ap.add_argument("--ready-only", action="store_true", help="time only the runs to READY=1")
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
    if args.ready_only:
        cases = cases[:1]
    bench = bench_config(tmp)
    ready: list[tuple[str, list[str]]] = [
        ("regenctl run (bench: CAN + serial) READY", [*cli, "run", "--config", bench,
                                                       "--telemetry", f"{tmp}/b.csv"]),
        ("regenctl run (sim) READY", [*cli, "run", "--config", "config/sim.yaml",
                                      "--telemetry", f"{tmp}/s.csv"]),
    ]  # fmt: skip
    rows = []
    print(f"{args.runs} runs each after a warm-up; bytecode cache: "
          f"{'as the environment says' if args.no_bytecode else 'on'}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")  # fmt: skip
    print(f"{'command':<44} {'median s':>9} {'fastest s':>10} {'x baseline':>11}")
    base = None

    def report(name: str, times: list[float], cpu: list[float] | None = None) -> None:
        nonlocal base
        med = statistics.median(times)
        base = med if base is None else base
        row = {"command": name, "median_s": med, "fastest_s": min(times), "x": med / base}
        line = f"{name:<44} {med:9.3f} {min(times):10.3f} {med / base:11.1f}"
        if cpu:
            row["cpu_median_s"] = statistics.median(cpu)
            line += f"   CPU {row['cpu_median_s']:.3f} s"
        rows.append(row)
        print(line, flush=True)

    for name, cmd in cases:
        first_line_s(cmd, env)  # warm-up: page cache, bytecode
        report(name, [first_line_s(cmd, env) for _ in range(args.runs)])
    plant = start_plant(cli, bench, tmp, env)
    try:
        for name, cmd in ready:
            ready_s(cmd, env, tmp)  # warm-up: page cache, bytecode, numba's cache
            runs = [ready_s(cmd, env, tmp) for _ in range(args.runs)]
            report(name, [w for w, _ in runs], [c for _, c in runs])
    finally:
        stop(plant)
    shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
