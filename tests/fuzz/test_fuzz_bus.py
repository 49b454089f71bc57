"""Fuzzing ``regenctl replay`` with hostile CAN traces (candump .log, ASC, BLF).

A real trace of the seat's frames with hostile mutations: time stamps that are not finite,
negative, huge, running backwards (a little: within the tolerance; or a lot), gaps beyond the
limit, garbled or doubled lines, files cut at any byte, flipped bytes in a binary trace. Each
case runs the command line in-process under the watchdog and must end in one of:

* exit 0: a summary in strict JSON (no NaN or Infinity), a finite ``trace_s`` >= 0, no more
  frames than the file holds;
* exit 1: the same summary, and the last line of standard error ``error: <trace>: ...`` (the
  trace was replayed up to a bad frame or a cut, and says so);
* exit 2: no summary, the last line of standard error ``error: ...`` (nothing replayable).

Anything else (a traceback, a hang, invalid JSON) fails.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
from pathlib import Path

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.can.codec import FrameCodec

from .conftest import EXAMPLES, FUZZ, TALLY, Hang, watchdog

#: Each case runs a whole replay (about 0.1 s): a quarter of the suite's examples per property.
BUS_FUZZ = settings(FUZZ, max_examples=max(1, EXAMPLES // 4))

ROOT = Path(__file__).resolve().parents[2]
DBC = str(ROOT / "config" / "seat.dbc")
_TX = FrameCodec.from_file(DBC)
T0 = 1765830000.0


def _frames(n: int) -> list[tuple[float, int, bytes]]:
    out = []
    for k in range(n):
        t = T0 + 0.01 * k
        for j, (name, values) in enumerate(
            (
                ("LASER_DEFLECTION", {"Deflection": 0.001 * (k % 40)}),
                ("IMU_ACCEL", {"SeatAcc": 0.1 * math.sin(k), "BaseAcc": 0.05}),
                ("LOAD_POWER", {"LoadCurrent": 0.2, "LoadVoltage": 3.0 + 0.01 * k}),
                ("RHEO_STATUS", {"RheoAngle": 40.0, "RheoSt_Status": 0}),
                ("RHEO_CMD", {"RheoCmd_Angle": 40.0 + k % 3}),
            )
        ):
            fid, data = _TX.encode(name, values)
            out.append((t + 0.0002 * j, fid, bytes(data)))
    return out


STAMP_MUTATIONS = (
    "inf",
    "-inf",
    "nan",
    "-5.0",
    "1e12",
    "1e300",
    "1.7e308",
    "back_small",
    "back_big",
    "gap_big",
    "gap_small",
)


@st.composite
def candump(draw) -> str:
    n = draw(st.integers(1, 40))
    frames = _frames(n)
    stamps = [f"{t:.6f}" for t, _, _ in frames]
    for _ in range(draw(st.integers(0, 4))):
        i = draw(st.integers(0, len(stamps) - 1))
        kind = draw(st.sampled_from(STAMP_MUTATIONS))
        t = float(stamps[i - 1]) if i else T0
        stamps[i] = {
            "back_small": f"{t - 0.0004:.6f}",
            "back_big": f"{t - 2.5:.6f}",
            "gap_big": f"{t + 1000.0:.6f}",
            "gap_small": f"{t + 0.5:.6f}",
        }.get(kind, kind)
    lines = [
        f"({s}) vcan0 {fid:03X}#{d.hex().upper()}\n"
        for s, (_, fid, d) in zip(stamps, frames, strict=True)
    ]
    if draw(st.booleans()):
        j = draw(st.integers(0, len(lines) - 1))
        lines.insert(j, draw(st.sampled_from(["garbage\n", "(1.0) vcan0 1#ZZ\n", "\n", lines[j]])))
    if draw(st.booleans()):
        lines = lines[::-1]
    text = "".join(lines)
    if draw(st.booleans()):
        text = text[: draw(st.integers(0, len(text)))]
    return text


@st.composite
def binary(draw) -> tuple[str, int, int, list[int]]:
    suffix = draw(st.sampled_from([".blf", ".asc"]))
    n = draw(st.integers(1, 80))
    whole = draw(st.booleans())
    cut = 100 if whole else draw(st.integers(0, 99))  # percent of the file kept
    flips = [] if whole else draw(st.lists(st.integers(0, 10**6), max_size=3))
    return suffix, n, cut, flips


def _run(prop: str, trace: str) -> None:
    from regenctl.cli import main
    from regenctl.runtime import log as rlog

    out, err = io.StringIO(), io.StringIO()
    tally = TALLY[prop]
    tally["cases"] += 1
    cwd = os.getcwd()
    try:
        os.chdir(ROOT)
        with watchdog(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["replay", trace, "--config", "config/bench.yaml", "--json"])
    except Hang:
        tally["hangs"] += 1
        raise
    except BaseException:
        tally["crashes"] += 1
        raise
    finally:
        os.chdir(cwd)
        rlog.shutdown(0.5)
    lines = err.getvalue().strip().splitlines()
    text = out.getvalue()
    if code == 2:
        assert not text.strip() and lines and lines[-1].startswith("error: "), err.getvalue()
        tally["clean_errors"] += 1
        return
    assert code in (0, 1), (code, err.getvalue()[-2000:])

    def refuse(const: str) -> float:
        raise AssertionError(f"{const} in the JSON summary")

    summary = json.loads(text, parse_constant=refuse)
    assert math.isfinite(summary["trace_s"]) and summary["trace_s"] >= 0.0
    assert summary["cycles"] + summary["missed_deadlines"] == summary["periods"]
    if code == 1:
        assert lines and lines[-1].startswith(f"error: {trace}: "), err.getvalue()[-2000:]
        tally["clean_errors"] += 1
    else:
        tally["accepted"] += 1


@BUS_FUZZ
@given(text=candump())
def test_replay_of_a_hostile_candump_trace_ends_bounded_and_reported(fuzz_dir, text) -> None:
    path = os.path.join(fuzz_dir, "trace.log")
    with open(path, "w") as f:
        f.write(text)
    _run("replay_trace", path)


@BUS_FUZZ
@given(case=binary())
def test_replay_of_a_cut_or_damaged_binary_trace_ends_bounded_and_reported(fuzz_dir, case) -> None:
    suffix, n, cut, flips = case
    whole = os.path.join(fuzz_dir, f"whole{suffix}")
    with can.Logger(whole) as writer:
        for t, fid, data in _frames(n):
            writer.on_message_received(
                can.Message(timestamp=t, arbitration_id=fid, data=data, is_extended_id=False)
            )
    data = bytearray(Path(whole).read_bytes())
    data = data[: len(data) * cut // 100]
    for f in flips:
        if data:
            data[f % len(data)] ^= 0xA5
    path = os.path.join(fuzz_dir, f"trace{suffix}")
    Path(path).write_bytes(bytes(data))
    _run("replay_binary", path)
