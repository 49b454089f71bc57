"""HAL plugins on the command line: a broken one the config chooses is one ``error:`` line naming
it, exit 78, in ``check-config`` and in ``run``; a broken one nobody chooses changes nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.conftest import GOOD_PLUGIN
from tests.hal.test_registry import BROKEN

from .conftest import ROOT, SIM_YAML, one_error_line, run_main

_FACTORY_RAISES = (
    "bpf:P bpf:create",
    {
        "bpf": "from dataclasses import dataclass\n@dataclass(frozen=True)\nclass P:\n"
        "    x: float = 1.0\n"
        "def create(role, params, ctx):\n    raise ValueError('x must be 2')\n"
    },
    "building the sensors failed: ValueError: x must be 2",
)
CASES = {**BROKEN, "factory_raises_value_error": _FACTORY_RAISES}


def _config(tmp_path, backend: str) -> str:
    path = tmp_path / "c.yaml"
    path.write_text(
        f"hal:\n  sensors: {backend}\n  rheostat: {backend}\ntelemetry:\n  enabled: false\n"
    )
    return str(path)


@pytest.mark.parametrize("command", ["check-config", "run"])
@pytest.mark.parametrize("kind", sorted(CASES))
def test_a_broken_plugin_the_config_chooses_is_one_line_exit_78(
    hal_plugin, tmp_path, capsys, command, kind
) -> None:
    value, modules, what = CASES[kind]
    hal_plugin("broken", value, **modules)
    path = _config(tmp_path, "broken")
    argv = ["check-config", path]
    if command == "run":
        argv = ["run", "--config", path, "--duration", "0.05"]
    code, _, err = run_main(argv, capsys)
    if kind == "factory_raises_value_error" and command == "check-config":
        assert code == 0, err  # it imports; only building the device fails, which run does
        return
    assert code == 78, err
    line = one_error_line(err)
    assert "HAL plugin 'broken' (" in line and what in line, line
    assert "Traceback" not in err


def test_a_good_plugin_runs_and_a_broken_unused_one_changes_nothing(
    hal_plugin, tmp_path, capsys
) -> None:
    for kind in sorted(CASES):
        value, modules, _ = CASES[kind]
        hal_plugin(f"unused_{kind}", value, **modules)
    hal_plugin("still", "still_plugin:StillParams still_plugin:create", still_plugin=GOOD_PLUGIN)
    path = _config(tmp_path, "still")
    code, out, err = run_main(["check-config", path], capsys)
    assert code == 0, err
    assert "  still:  # StillParams" in out and "    angle_deg: 20.0  # [deg]" in out
    code, out, err = run_main(["run", "--config", path, "--duration", "0.1", "--json"], capsys)
    assert code == 0, err
    assert json.loads(out)["cycles"] >= 5
    code, _, err = run_main(["check-config", SIM_YAML], capsys)
    assert code == 0, err


def test_a_broken_plugin_in_a_real_process_is_one_line_and_exit_78(hal_plugin, tmp_path) -> None:
    value, modules, what = BROKEN["syntax_error"]
    site = hal_plugin("broken", value, **modules)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    proc = subprocess.run(
        [sys.executable, "-m", "regenctl.cli", "check-config", _config(tmp_path, "broken")],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 78, proc.stderr
    assert proc.stderr.count("\n") == 1 and what in proc.stderr and "bp_syntax:P" in proc.stderr
