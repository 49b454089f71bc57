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


def _yaml_with_view(tmp_path, view: object) -> str:
    from pathlib import Path

    import yaml

    data = yaml.safe_load(Path(SIM_YAML).read_text())
    data["view"] = view
    path = tmp_path / "v.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return str(path)


def test_view_enabled_in_the_config_without_the_sdk_is_one_error_line_naming_file_and_key(
    calls, capsys, tmp_path, monkeypatch
):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "foxglove" else real(n, *a)
    )
    cfg = _yaml_with_view(tmp_path, {"enabled": True})
    argv = ["run", "--config", cfg, "--telemetry", str(tmp_path / "t.csv")]
    code, _, err = run_main(argv, capsys)
    assert code == 78 and not calls  # a bad config file (EX_CONFIG): restarting will not help
    assert one_error_line(err) == (
        f"error: {cfg}: view.enabled: the live view needs the Foxglove SDK: "
        "pip install 'regenctl[view]'"
    )


@pytest.mark.parametrize(
    ("view", "key", "what"),
    [
        ({"prot": 8765}, "view.prot", "unknown option (valid here: enabled, host, port"),
        ({"port": "eighty"}, "view.port", "expected a number, got string 'eighty'"),
        ({"port": 65536}, "view.port", "65536 is above the maximum 65535"),
        ({"enabled": "yes"}, "view.enabled", "expected true or false, got string 'yes'"),
        ({"decimation": 0.5}, "view.decimation", "expected a whole number"),
        ({"interval_s": 0}, "view.interval_s", "0.0 is below the minimum 0.001 s"),
        ({"host": "127.0.0.1 "}, "view: host", "expected an address or host name"),
        ("on", "view", "expected a mapping of options, got string 'on'"),
    ],
)
def test_a_bad_view_key_is_one_error_line_naming_file_and_key(
    calls, capsys, tmp_path, view, key, what
):
    cfg = _yaml_with_view(tmp_path, view)
    for argv in (["run", "--config", cfg, "--view"], ["check-config", cfg]):
        code, _, err = run_main(argv, capsys)
        assert code == 78 and not calls, argv  # EX_CONFIG, as every bad config key
        line = one_error_line(err)
        assert line.startswith(f"error: {cfg}: {key}: "), line
        assert what in line, line
