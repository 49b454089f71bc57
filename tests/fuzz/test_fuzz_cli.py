"""Fuzzing command-line values: the same bounds as the config, one-line errors, exit 2.

``run``, ``simulate`` and ``evaluate`` get hostile durations, controller specs, seeds,
scenarios, plants, telemetry paths and dwell lists. What they would start is replaced by a stub
that records its arguments and stops (so a valid 30-day duration is not run): a case either
ends in one clean ``error:`` line, or reaches the stub with values inside the config's bounds.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hal.params import ConfigError, check
from regenctl.cli import common
from regenctl.runtime import app
from regenctl.runtime.config import Config

from .conftest import FUZZ, TALLY, run_cli

ACCEPTED = "error: accepted (stub)"
SIM_YAML = str(Path(__file__).resolve().parents[2] / "config" / "sim.yaml")


class _Stub:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple, dict]] = []

    def make(self, name: str):
        def stub(*args, **kwargs):
            self.calls.append((name, args, kwargs))
            raise common.UsageError("accepted (stub)")

        return stub


@pytest.fixture
def stub(monkeypatch, fuzz_dir):
    from regenctl.studies.evaluation import compare

    monkeypatch.chdir(fuzz_dir)
    s = _Stub()
    monkeypatch.setattr(app, "simulate", s.make("simulate"))
    monkeypatch.setattr(app, "run_realtime", s.make("run_realtime"))
    monkeypatch.setattr(compare, "evaluate", s.make("evaluate"))
    return s


_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**30), 10**30).map(str),
    st.sampled_from(
        [
            "0",
            "-0",
            "1e-9",
            "0.001",
            "0.05",
            "1",
            "60",
            "3600",
            "2.6e6",
            "1e7",
            "1e400",
            "nan",
            "inf",
            "-inf",
            "0x10",
            "1_000",
            "",
            " ",
            "1,5",
            "abc",
            "--1",
            "1e",
            "٣",
        ]
    ),
)
_SMALL = st.floats(-1e3, 1e3, allow_nan=False).map(lambda v: f"{v:g}")


@st.composite
def controller_specs(draw) -> str:
    kind = draw(st.sampled_from(["hinf", "hinf:", "skyhook", "skyhook:", "fixed:", "lq", "junk"]))
    if kind in ("hinf", "skyhook", "lq"):
        return kind
    if kind == "hinf:":
        return f"hinf:{draw(st.one_of(_NUMBERS, _SMALL))},{draw(st.one_of(_NUMBERS, _SMALL))}"
    if kind in ("skyhook:", "fixed:"):
        return kind + draw(st.one_of(_NUMBERS, _SMALL))
    return draw(st.text(max_size=20))


@st.composite
def scenarios(draw) -> str:
    from hal.sim.excitation import KINDS

    kind = draw(st.sampled_from([*KINDS, "nope"]))
    if kind == "replay":
        return "replay:" + draw(st.sampled_from(["", "/", "/dev/zero", "nofile.csv", "/etc"]))
    pairs = []
    for _ in range(draw(st.integers(0, 2))):
        key = draw(st.sampled_from(["freq_hz", "amplitude_m", "duration_s", "speed_kmh", "x"]))
        pairs.append(f"{key}={draw(st.one_of(_NUMBERS, _SMALL))}")
    return kind + (":" + ",".join(pairs) if pairs else "")


_PATHS = st.sampled_from(
    [
        "",
        "t.csv",
        "sub/dir/t.csv",
        "/",
        ".",
        "/proc/version",
        "/dev/null",
        "/etc/passwd/x.csv",
        "a" * 300,
        "t.csv/",
        "~/x.csv",
    ]
)


@st.composite
def argvs(draw) -> list[str]:
    cmd = draw(st.sampled_from(["run", "simulate", "evaluate"]))
    argv = [cmd]
    if draw(st.booleans()):
        argv += ["--duration", draw(_NUMBERS)]
    if cmd == "evaluate":
        if draw(st.booleans()):
            specs = draw(st.lists(controller_specs(), min_size=0, max_size=3))
            argv += ["--controllers", ",".join(specs)]
        if draw(st.booleans()):
            argv += ["--dwells", ",".join(draw(st.lists(_NUMBERS, max_size=3)))]
    elif draw(st.booleans()):
        argv += ["--controller", draw(controller_specs())]
    if cmd != "run":
        if draw(st.booleans()):
            argv += ["--seed", draw(_NUMBERS)]
        if draw(st.booleans()):
            argv += ["--scenario", draw(scenarios())]
        if draw(st.booleans()):
            argv += ["--plant", draw(st.sampled_from(["integrated", "simplified", "x", ""]))]
    if cmd != "evaluate" and draw(st.booleans()):
        argv += ["--telemetry", draw(_PATHS)]
    if draw(st.booleans()):
        argv += [draw(st.sampled_from(["--bogus", "extra", "--json", "--duration"]))]
    return argv


def _law_in_bounds(spec: str | None) -> None:
    """What reached the stub obeys the config's bounds."""
    if not spec:
        return
    cfg = Config()
    law = app.build_law(cfg, spec)
    gains = getattr(law, "gains", None)
    if gains is not None and spec.startswith("hinf"):
        check(Config().control.__class__(gains=tuple(gains)), "control")
    c = getattr(law, "c_sky_ns_m", None)
    if c is not None:
        assert 0 <= c <= 1e5
    if law.fixed_re_ohm is not None:
        assert 0 <= law.fixed_re_ohm <= 50


@FUZZ
@given(argv=argvs())
def test_command_line_values_obey_the_config_bounds_or_give_one_error_line(stub, argv):
    stub.calls.clear()
    res = run_cli("cli", [*argv, "--config", SIM_YAML])
    if res.code == 0:
        return
    assert res.code == 2, res.err  # the config is good: every error is the command line's
    if res.err.strip().splitlines()[-1] != ACCEPTED:
        return  # one clean error line (run_cli checked the form)
    TALLY["cli"]["clean_errors"] -= 1
    TALLY["cli"]["accepted"] += 1
    assert stub.calls, argv
    name, args, kwargs = stub.calls[-1]
    if name in ("simulate", "run_realtime"):
        duration = kwargs.get("duration_s", args[2] if len(args) > 2 else None)
        if duration is not None:
            assert 0 < duration <= common.MAX_DURATION_S and math.isfinite(duration)
        spec = kwargs.get("controller_spec", args[4] if len(args) > 4 else None)
        try:
            _law_in_bounds(spec)
        except ConfigError as exc:
            raise AssertionError(f"{argv}: out-of-bounds law reached the run: {exc}") from None
    telemetry = kwargs.get("telemetry_path", args[3] if name == "run_realtime" else None)
    if name == "run_realtime" and telemetry:
        assert not os.path.isdir(telemetry), argv
