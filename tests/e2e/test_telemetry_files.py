"""``regenctl run`` and its telemetry files as processes: another user's link at the telemetry
path is refused with one line and its target left alone, a restart keeps the run before, and a
run killed mid-write leaves whole rows that the next start rotates aside.

Runs end on ``--duration`` of a second or on a signal sent once the first rows are on disk:
the checks are about files and counts, never durations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from regenctl.runtime.telemetry.reader import read_telemetry

ROOT = Path(__file__).resolve().parents[2]
SIM_YAML = ROOT / "config" / "sim.yaml"
OTHER = 4242
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="plants another user's link (chown)")


def _config(tmp_path: Path) -> Path:
    text = SIM_YAML.read_text()
    path = tmp_path / "c.yaml"
    path.write_text(text.replace("loop:\n", "loop:\n  lock_memory: false\n", 1))
    return path


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "regenctl.cli", *args],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=cwd,
    )


def _ident(p: Path) -> tuple:
    s = p.stat()
    return s.st_ino, s.st_size, s.st_mtime_ns, s.st_nlink


def _shared_dir(tmp_path: Path) -> Path:
    d = tmp_path / "shared"
    d.mkdir()
    d.chmod(0o1777)  # like /tmp
    return d


@needs_root
@pytest.mark.parametrize("name", ["run.csv", "run.csv.lock", "run.1.csv"])
def test_another_users_link_at_the_telemetry_path_is_refused_and_its_target_untouched(
    tmp_path, name
):
    cfg = _config(tmp_path)
    victim = tmp_path / "victim.conf"
    victim.write_text("root's own file\n")
    before = _ident(victim)
    d = _shared_dir(tmp_path)
    if name == "run.1.csv":  # only touched when a run before must be rotated aside
        (d / "run.csv").write_text("t_s\n1\n")
    link = d / name
    link.symlink_to(victim)
    os.lchown(link, OTHER, OTHER)
    proc = _run("run", "--config", str(cfg), "--duration", "1", "--telemetry", str(d / "run.csv"),
                cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines[-1].startswith("error: ") and str(link) in lines[-1], lines
    assert "symbolic link" in lines[-1]
    assert _ident(victim) == before and victim.read_text() == "root's own file\n"
    assert os.path.islink(link)  # not removed either


def test_a_restart_keeps_the_run_before(tmp_path):
    cfg = _config(tmp_path)
    tel = tmp_path / "run.csv"
    first = _run("run", "--config", str(cfg), "--duration", "1", "--telemetry", str(tel),
                 "--json", cwd=tmp_path)  # fmt: skip
    assert first.returncode == 0, first.stderr
    rows_first = json.loads(first.stdout)["telemetry_rows"]
    second = _run("run", "--config", str(cfg), "--duration", "1", "--telemetry", str(tel),
                  "--json", cwd=tmp_path)  # fmt: skip
    assert second.returncode == 0, second.stderr
    rows_second = json.loads(second.stdout)["telemetry_rows"]
    assert len(read_telemetry(tmp_path / "run.1.csv")["cycle"]) == rows_first > 0
    assert len(read_telemetry(tel)["cycle"]) == rows_second > 0
    opened = [json.loads(line) for line in second.stderr.splitlines() if "telemetry_opened" in line]
    assert [(e["path"], e["previous_run"]) for e in opened] == [
        (str(tel), str(tmp_path / "run.1.csv"))
    ]  # the journal says where the run before went


def test_a_run_killed_mid_write_leaves_whole_rows_that_the_restart_keeps(tmp_path):
    cfg = _config(tmp_path)
    tel = tmp_path / "run.csv"
    proc = subprocess.Popen(
        [sys.executable, "-m", "regenctl.cli", "run", "--config", str(cfg), "--telemetry",
         str(tel)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        cwd=tmp_path,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # wait for a few batches on disk
            if tel.exists() and tel.stat().st_size > 20_000:
                break
            time.sleep(0.05)
        else:
            pytest.fail("no rows reached the file")
        proc.send_signal(signal.SIGKILL)  # the watchdog's way: no flush, no close
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    size_at_kill = tel.stat().st_size
    warnings: list[str] = []
    rows_killed = len(read_telemetry(tel, warn=warnings.append)["cycle"])
    assert not warnings  # every batch went out whole
    restart = _run("run", "--config", str(cfg), "--duration", "1", "--telemetry", str(tel),
                   "--json", cwd=tmp_path)  # fmt: skip
    assert restart.returncode == 0, restart.stderr
    kept = tmp_path / "run.1.csv"
    assert kept.stat().st_size == size_at_kill
    assert len(read_telemetry(kept)["cycle"]) == rows_killed
    assert len(read_telemetry(tel)["cycle"]) == json.loads(restart.stdout)["telemetry_rows"]
