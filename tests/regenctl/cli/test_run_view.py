"""``regenctl run --view``: the live view for this run as an override (the config stays as
loaded, so a SIGHUP reload does not see a changed ``view.enabled``), refused up front, in one
line, where the Foxglove SDK is missing."""

from __future__ import annotations

import pytest

from regenctl.runtime import app
from regenctl.runtime.loop import LoopResult
from tests.regenctl.cli.conftest import SIM_YAML, one_error_line, run_main


@pytest.fixture
def calls(monkeypatch):
    made: list[tuple[tuple, dict]] = []

    def run_realtime(*args, **kwargs):
        made.append((args, kwargs))
        return LoopResult(cycles=3, periods=3, telemetry_rows=3, telemetry_rows_lost=0)

    monkeypatch.setattr(app, "run_realtime", run_realtime)
    return made


@pytest.mark.parametrize("view", [False, True])
def test_view_is_passed_to_the_run_and_the_config_is_left_as_loaded(calls, capsys, tmp_path, view):
    argv = ["run", "--config", SIM_YAML, "--telemetry", str(tmp_path / "t.csv")]
    code, _, err = run_main([*argv, "--view"] if view else argv, capsys)
    assert code == 0, err
    ((args, kwargs),) = calls
    assert kwargs["view"] is view
    assert args[0].view.enabled is False  # config/sim.yaml has no view section


def test_view_without_the_sdk_is_one_error_line_and_nothing_runs(
    calls, capsys, tmp_path, monkeypatch
):
    monkeypatch.setattr("regenctl.runtime.view.sdk_installed", lambda: False)
    argv = ["run", "--config", SIM_YAML, "--telemetry", str(tmp_path / "t.csv"), "--view"]
    code, _, err = run_main(argv, capsys)
    assert code == 2 and not calls
    assert one_error_line(err) == (
        "error: --view: the live view needs the Foxglove SDK: pip install 'regenctl[view]'"
    )
