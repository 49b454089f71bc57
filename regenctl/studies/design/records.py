"""Test records for identification: reading, writing, and generating them from the simulated seat.

Two kinds of CSV file, told apart by their header row (column order free, names as below):

- force-displacement test (an MTS test, the paper's Fig. 7-9): ``time_s, deflection_m,
  force_n, resistance_ohm``; one test per file (one resistance, an imposed periodic deflection,
  the force measured on the rig, i.e. -F_t + f_b of Eq. 9);
- rheostat step test: ``time_s, command_deg, angle_deg`` (the angle read back after step
  commands).

Lines starting with ``#`` are comments. Times must rise in equal steps (within 1 %); every cell
must be a finite number. Every problem is a :class:`RecordError` with a one-line message naming
the file (and the line).

:func:`generate` writes such files from the simulated seat: the force tests run the integrated
plant's own step physics along an imposed sine deflection (:func:`hal.sim.plant.
imposed_deflection`, the paper's Fig. 7 test), the step test commands the simulated rheostat
through :class:`hal.sim.seat.SimulatedSeat` and reads its angle sensor.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORCE_COLUMNS = ("time_s", "deflection_m", "force_n", "resistance_ohm")
STEP_COLUMNS = ("time_s", "command_deg", "angle_deg")
#: Fewest data rows of a force test and of a step test.
MIN_FORCE_ROWS = 100
MIN_STEP_ROWS = 20

#: The generator's tests, (resistance Ohm, amplitude m, frequency Hz): the paper's Fig. 7
#: resistances at 20 mm, 2 Hz (plus 20 Ohm), Fig. 8 frequencies and Fig. 9 amplitudes at 4 Ohm.
DEFAULT_TESTS: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.02, 2.0),
    (3.0, 0.02, 2.0),
    (5.0, 0.02, 2.0),
    (10.0, 0.02, 2.0),
    (20.0, 0.02, 2.0),
    (50.0, 0.02, 2.0),
    (4.0, 0.02, 1.0),
    (4.0, 0.02, 2.0),
    (4.0, 0.02, 3.0),
    (4.0, 0.01, 2.0),
    (4.0, 0.03, 2.0),
)


class RecordError(ValueError):
    """A record file is missing, unreadable or malformed (one-line message)."""


@dataclass(frozen=True)
class ForceRecord:
    """One force-displacement test: equal time steps, SI units."""

    path: str
    t: np.ndarray  # s
    h: np.ndarray  # imposed deflection, m
    force: np.ndarray  # measured force, N (Eq. 9)
    re_ohm: float  # external resistance, Ohm

    @property
    def name(self) -> str:
        return Path(self.path).stem

    @property
    def dt_s(self) -> float:
        return float((self.t[-1] - self.t[0]) / (len(self.t) - 1))


@dataclass(frozen=True)
class StepRecord:
    """One rheostat step test: commanded and measured angle over time."""

    path: str
    t: np.ndarray  # s
    command_deg: np.ndarray
    angle_deg: np.ndarray

    @property
    def name(self) -> str:
        return Path(self.path).stem


Record = ForceRecord | StepRecord


def _read_rows(path: str) -> tuple[list[str], list[tuple[int, list[str]]]]:
    try:
        with open(path, encoding="utf-8", newline="") as f:
            lines = [(n, line) for n, line in enumerate(f, start=1)]
    except IsADirectoryError:
        raise RecordError(f"{path}: is a directory, not a CSV file") from None
    except FileNotFoundError:
        raise RecordError(f"{path}: no such file") from None
    except UnicodeDecodeError as exc:
        raise RecordError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror}") from None
    body = [(n, line) for n, line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not body:
        raise RecordError(f"{path}: empty (expected a header row and data rows)")
    parsed = list(csv.reader([line for _, line in body]))
    header = [c.strip().lower() for c in parsed[0]]
    rows = [(body[j][0], parsed[j]) for j in range(1, len(parsed))]
    return header, rows


def _columns(path: str, header: list[str]) -> tuple[str, tuple[str, ...]]:
    for kind, names in (("force", FORCE_COLUMNS), ("step", STEP_COLUMNS)):
        if sorted(header) == sorted(names):
            return kind, names
    raise RecordError(
        f"{path}: header {','.join(header)!r} is neither a force test "
        f"({','.join(FORCE_COLUMNS)}) nor a rheostat step test ({','.join(STEP_COLUMNS)})"
    )


def read_record(path: str | os.PathLike[str]) -> Record:
    """Read one record file; raise RecordError (one line) on any problem."""
    path = os.fspath(path)
    header, rows = _read_rows(path)
    kind, names = _columns(path, header)
    index = [header.index(n) for n in names]
    data = np.empty((len(rows), len(names)))
    for r, (line_no, cells) in enumerate(rows):
        if len(cells) != len(header):
            raise RecordError(
                f"{path}: line {line_no}: {len(cells)} cells, expected {len(header)} "
                f"({','.join(header)})"
            )
        for j, col in enumerate(index):
            text = cells[col].strip()
            try:
                value = float(text)
            except ValueError:
                raise RecordError(
                    f"{path}: line {line_no}: {names[j]}: {text!r} is not a number"
                ) from None
            if not math.isfinite(value):
                raise RecordError(f"{path}: line {line_no}: {names[j]}: {text} is not finite")
            data[r, j] = value
    need = MIN_FORCE_ROWS if kind == "force" else MIN_STEP_ROWS
    if len(rows) < need:
        raise RecordError(f"{path}: {len(rows)} data rows; a {kind} test needs at least {need}")
    t = data[:, 0]
    dt = np.diff(t)
    if not np.all(dt > 0.0):
        k = int(np.argmax(~(dt > 0.0)))
        raise RecordError(f"{path}: line {rows[k + 1][0]}: time_s does not increase")
    mean_dt = float((t[-1] - t[0]) / (len(t) - 1))
    if np.max(np.abs(dt - mean_dt)) > 0.01 * mean_dt:
        k = int(np.argmax(np.abs(dt - mean_dt)))
        raise RecordError(
            f"{path}: line {rows[k + 1][0]}: uneven time step {dt[k]:.6g} s (mean "
            f"{mean_dt:.6g} s); resample to equal steps"
        )
    if kind == "step":
        return StepRecord(path, t, data[:, 1].copy(), data[:, 2].copy())
    re = data[:, 3]
    if re.min() < 0.0:
        raise RecordError(f"{path}: resistance_ohm is negative ({re.min():g})")
    if re.max() - re.min() > 0.01 + 1e-3 * re.max():
        raise RecordError(
            f"{path}: resistance_ohm changes within the test ({re.min():g} to {re.max():g} "
            "Ohm); one resistance per file"
        )
    return ForceRecord(path, t, data[:, 1].copy(), data[:, 2].copy(), float(np.median(re)))


def read_many(paths: list[str]) -> list[Record]:
    """Read every file given; a directory stands for its ``*.csv`` files (sorted)."""
    files: list[str] = []
    for p in paths:
        if os.path.isdir(p):
            found = sorted(str(x) for x in Path(p).glob("*.csv") if not x.is_dir())
            if not found:
                raise RecordError(f"{p}: a directory without *.csv files")
            files += found
        else:
            files.append(p)
    return [read_record(f) for f in files]


def write_force_csv(
    path: str | os.PathLike[str],
    t: np.ndarray,
    h: np.ndarray,
    force: np.ndarray,
    re_ohm: float,
    comment: str = "",
) -> None:
    """Write one force-displacement test (SI units, the columns of FORCE_COLUMNS)."""
    with open(path, "w", encoding="utf-8", newline="") as f:
        if comment:
            f.write(f"# {comment}\n")
        f.write(",".join(FORCE_COLUMNS) + "\n")
        for row in zip(t, h, force, strict=True):
            f.write(f"{row[0]:.6f},{row[1]:.8g},{row[2]:.8g},{re_ohm:g}\n")


def write_step_csv(
    path: str | os.PathLike[str], t: np.ndarray, command: np.ndarray, angle: np.ndarray
) -> None:
    """Write one rheostat step test (the columns of STEP_COLUMNS)."""
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write("# rheostat step test: commanded and measured angle\n")
        f.write(",".join(STEP_COLUMNS) + "\n")
        for row in zip(t, command, angle, strict=True):
            f.write(f"{row[0]:.6f},{row[1]:.6g},{row[2]:.6g}\n")


# --- the generator ------------------------------------------------------------------------------
def simulate_force_test(
    sim,
    re_ohm: float,
    amplitude_m: float,
    freq_hz: float,
    cycles: int = 5,
    sample_hz: float = 1000.0,
    force_noise_n: float = 0.0,
    deflection_noise_m: float = 0.0,
    rng: np.random.Generator | None = None,
    internal_dt_s: float = 1e-5,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One imposed-deflection test on the simulated integrated seat (``sim``: a
    :class:`hal.sim.params.SimSeatParams`), sampled at ``sample_hz``: (t, h, force), with the
    rig bias of Eq. 9 and optional Gaussian measurement noise."""
    from hal.sim.plant import imposed_deflection

    every = round(1.0 / (sample_hz * internal_dt_s))
    r = imposed_deflection(
        sim.integrated,
        re_ohm,
        amplitude_m=amplitude_m,
        freq_hz=freq_hz,
        cycles=cycles,
        dt_s=1.0 / (sample_hz * every),
        with_bias=True,
    )
    t, h, force = (
        r["t"][every - 1 :: every],
        r["h"][every - 1 :: every],
        r["force"][every - 1 :: every],
    )
    if rng is not None:
        h = h + rng.normal(0.0, deflection_noise_m, len(h)) if deflection_noise_m > 0 else h
        force = force + rng.normal(0.0, force_noise_n, len(force)) if force_noise_n > 0 else force
    return t, h, force


def simulate_step_test(
    sim, hold_s: float = 0.3, sample_hz: float = 1000.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step commands to the simulated rheostat (from its initial angle to 0, then to full
    travel), its angle read through the seat's angle sensor (noise, quantisation) at
    ``sample_hz``, the floor still: (t, command_deg, angle_deg)."""
    from hal.base import VirtualClock
    from hal.sim.excitation import Excitation
    from hal.sim.seat import SimulatedSeat

    class _StillFloor(Excitation):
        def __init__(self, dt_s: float) -> None:
            super().__init__("still", dt_s, None)

        def _generate(self, k0: int, m: int):
            z = np.zeros(m)
            return z, z.copy(), z.copy()

    clock = VirtualClock()
    seat = SimulatedSeat(sim, _StillFloor(sim.dt_s), clock)
    seat.open()
    start = sim.rheostat.initial_angle_deg
    plan = [(0.05, start), (hold_s, 0.0), (hold_s, sim.rheostat.angle_max_deg)]
    ts, cmds, angles = [], [], []
    period = 1.0 / sample_hz
    k = 0
    try:
        for length, command in plan:
            seat.command_angle(command)
            for _ in range(round(length * sample_hz)):
                k += 1
                clock.sleep_until(k * period)
                s = seat.read()
                ts.append(s.t_s - seat.t_open_s)
                cmds.append(command)
                angles.append(s.rheostat_angle_deg)
    finally:
        seat.close()
    return np.array(ts), np.array(cmds), np.array(angles)


def generate(
    directory: str | os.PathLike[str],
    sim,
    tests: tuple[tuple[float, float, float], ...] = DEFAULT_TESTS,
    seed: int = 0,
    cycles: int = 5,
    sample_hz: float = 1000.0,
    force_noise_n: float = 2.0,
    deflection_noise_m: float = 10e-6,
) -> list[str]:
    """Write the generator's records into ``directory`` (created if needed); return the paths.

    ``sim`` is the config's simulated seat (:class:`hal.sim.params.SimSeatParams`): the force
    tests use its integrated plant (Table 1 by default), the step test its rheostat and angle
    sensor. Noise (seeded): ``force_noise_n`` on the load cell, ``deflection_noise_m`` on the
    rig's displacement transducer.
    """
    out = Path(directory)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise RecordError(f"{out}: exists and is not a directory") from None
    except OSError as exc:
        raise RecordError(f"{out}: cannot create: {exc.strerror}") from None
    rng = np.random.default_rng(seed)
    written: list[str] = []
    for re_ohm, amp, freq in tests:
        t, h, force = simulate_force_test(
            sim, re_ohm, amp, freq, cycles, sample_hz, force_noise_n, deflection_noise_m, rng
        )
        name = out / f"force_re{re_ohm:g}_a{amp * 1000:g}mm_f{freq:g}hz.csv"
        write_force_csv(
            name,
            t,
            h,
            force,
            re_ohm,
            comment=f"simulated MTS test: {amp * 1000:g} mm, {freq:g} Hz sine, Re {re_ohm:g} Ohm",
        )
        written.append(str(name))
    t, cmd, angle = simulate_step_test(sim, sample_hz=sample_hz)
    name = out / "rheostat_step.csv"
    write_step_csv(name, t, cmd, angle)
    written.append(str(name))
    return written
