"""Test records for identification: reading, writing, and generating them from the simulated seat.

Two kinds of CSV file, told apart by their header row (column order free, names as below):

- force-displacement test (an MTS test, the paper's Fig. 7-9): ``time_s, deflection_m,
  force_n, resistance_ohm``; one test per file (one resistance, an imposed periodic deflection,
  the force measured on the rig, i.e. -F_t + f_b of Eq. 9);
- rheostat step test: ``time_s, command_deg, angle_deg`` (the angle read back after step
  commands).

Lines starting with ``#`` are comments. Times must rise in equal steps (within 1 %) of 1 us to
0.1 s; every cell must be a finite number inside a plausible range (:data:`LIMITS`: a force of
1e308 N or a deflection of a kilometre is a broken file, not a test). A file is read only if it
is a regular file of at most :data:`MAX_RECORD_BYTES` (its size is checked before reading) and
at most :data:`MAX_RECORD_ROWS` data rows, read through the shared bounded reader
(:func:`hal.files.open_regular`) and parsed line by line into arrays (about 8 bytes a value).
Every problem is a :class:`RecordError` with a one-line message naming the file (and the line).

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

#: The paper's tests, (resistance Ohm, amplitude m, frequency Hz): the Fig. 7 resistances at
#: 20 mm, 2 Hz (plus 20 Ohm), Fig. 8 frequencies and Fig. 9 amplitudes at 4 Ohm.
PAPER_TESTS: tuple[tuple[float, float, float], ...] = (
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
#: Small strokes for the friction's pre-sliding (not in the paper): 0.5 to 5 mm at 2 Hz, and
#: 1 mm at 0.5 and 5 Hz (a rate-dependent bristle damping against a rate-independent Dahl
#: loop), all at 50 Ohm where the generator's force is smallest.
SMALL_STROKE_TESTS: tuple[tuple[float, float, float], ...] = (
    (50.0, 0.0005, 2.0),
    (50.0, 0.001, 2.0),
    (50.0, 0.002, 2.0),
    (50.0, 0.005, 2.0),
    (50.0, 0.001, 0.5),
    (50.0, 0.001, 5.0),
)
#: The generator's tests: the paper's and the small strokes.
DEFAULT_TESTS: tuple[tuple[float, float, float], ...] = PAPER_TESTS + SMALL_STROKE_TESTS

#: Largest record file read, bytes (checked on the open file before reading): 64 MB is about
#: 1.5 million rows of a force test, 25 minutes at 1 kHz.
MAX_RECORD_BYTES = 64 * 1024 * 1024
#: Most data rows of a record (4 columns of 8-byte floats each: 64 MB at most).
MAX_RECORD_ROWS = 2_000_000
#: Plausible range of each column (unit, lo, hi): a value outside is a broken file or a unit
#: error, refused with one line (a seat rig's load cell reads kilonewtons, its stroke is
#: centimetres, a rheostat turns 100 degrees).
LIMITS: dict[str, tuple[str, float, float]] = {
    "time_s": ("s", -1e7, 1e7),
    "deflection_m": ("m", -1.0, 1.0),
    "force_n": ("N", -1e6, 1e6),
    "resistance_ohm": ("Ohm", 0.0, 1e6),
    "command_deg": ("deg", -3600.0, 3600.0),
    "angle_deg": ("deg", -3600.0, 3600.0),
}
#: Time step of a record, s: shortest and longest accepted.
MIN_DT_S = 1e-6
MAX_DT_S = 0.1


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


def _lines(path: str):
    """(line number, text) of a record's lines: the file read through the shared bounded reader
    (:func:`hal.files.open_regular`: a regular file of at most MAX_RECORD_BYTES, its size
    checked before anything is read, a FIFO refused without blocking), decoded as UTF-8."""
    from hal.files import FileRefused, open_regular

    try:
        with open_regular(path, MAX_RECORD_BYTES, "record (split the test)") as raw:
            for n, line in enumerate(raw, start=1):
                try:
                    yield n, line.decode("utf-8")
                except UnicodeDecodeError as exc:
                    raise RecordError(
                        f"{path}: not UTF-8 text (line {n}, byte {exc.start})"
                    ) from None
    except FileRefused as exc:
        if exc.strerror == "not a regular file (a directory)":
            raise RecordError(f"{path}: is a directory, not a CSV file") from None
        raise RecordError(str(exc)) from None


def _parse(path: str) -> tuple[str, tuple[str, ...], list[int], np.ndarray]:
    """Read a record line by line: (kind, column names, line number of each row, values in
    the order of the names, one row each)."""
    import array

    header: list[str] | None = None
    kind, names, index = "", (), []
    cols: list[array.array] = []
    line_nos: list[int] = []
    try:
        for n, text in _lines(path):
            if not text.strip() or text.lstrip().startswith("#"):
                continue
            try:
                (cells,) = csv.reader([text])
            except csv.Error as exc:
                raise RecordError(f"{path}: line {n}: not CSV ({exc})") from None
            except ValueError:  # csv.reader of a line holding only a line break
                raise RecordError(f"{path}: line {n}: not CSV") from None
            if header is None:
                header = [c.strip().lower() for c in cells]
                kind, names = _columns(path, header)
                index = [header.index(name) for name in names]
                cols = [array.array("d") for _ in names]
                continue
            if len(cells) != len(header):
                raise RecordError(
                    f"{path}: line {n}: {len(cells)} cells, expected {len(header)} "
                    f"({','.join(header)})"
                )
            if len(line_nos) >= MAX_RECORD_ROWS:
                raise RecordError(f"{path}: more than {MAX_RECORD_ROWS} data rows; split the test")
            for j, col in enumerate(index):
                cols[j].append(_cell(path, n, names[j], cells[col]))
            line_nos.append(n)
    except OSError as exc:
        raise RecordError(f"{path}: cannot read: {exc.strerror}") from None
    if header is None:
        raise RecordError(f"{path}: empty (expected a header row and data rows)")
    data = (
        np.column_stack([np.frombuffer(c, dtype=np.float64) for c in cols])
        if line_nos
        else (np.empty((0, len(names))))
    )
    return kind, names, line_nos, data


def _cell(path: str, line_no: int, name: str, cell: str) -> float:
    """One cell as a finite number inside the column's plausible range."""
    text = cell.strip()
    try:
        value = float(text)
    except ValueError:
        shown = text if len(text) <= 40 else text[:40] + "..."
        raise RecordError(f"{path}: line {line_no}: {name}: {shown!r} is not a number") from None
    if not math.isfinite(value):
        raise RecordError(f"{path}: line {line_no}: {name}: {text} is not finite")
    unit, lo, hi = LIMITS[name]
    if not lo <= value <= hi:
        raise RecordError(
            f"{path}: line {line_no}: {name}: {value:g} {unit} is outside the plausible range "
            f"[{lo:g}, {hi:g}] {unit}"
        )
    return value


def _columns(path: str, header: list[str]) -> tuple[str, tuple[str, ...]]:
    for kind, names in (("force", FORCE_COLUMNS), ("step", STEP_COLUMNS)):
        if sorted(header) == sorted(names):
            return kind, names
    shown = ",".join(header)
    shown = shown if len(shown) <= 120 else shown[:120] + "..."
    raise RecordError(
        f"{path}: header {shown!r} is neither a force test "
        f"({','.join(FORCE_COLUMNS)}) nor a rheostat step test ({','.join(STEP_COLUMNS)})"
    )


def read_record(path: str | os.PathLike[str]) -> Record:
    """Read one record file; raise RecordError (one line) on any problem."""
    path = os.fspath(path)
    kind, _, line_nos, data = _parse(path)
    need = MIN_FORCE_ROWS if kind == "force" else MIN_STEP_ROWS
    if len(line_nos) < need:
        raise RecordError(f"{path}: {len(line_nos)} data rows; a {kind} test needs at least {need}")
    t = data[:, 0]
    dt = np.diff(t)
    if not np.all(dt > 0.0):
        k = int(np.argmax(~(dt > 0.0)))
        raise RecordError(f"{path}: line {line_nos[k + 1]}: time_s does not increase")
    mean_dt = float((t[-1] - t[0]) / (len(t) - 1))
    if not MIN_DT_S <= mean_dt <= MAX_DT_S:
        raise RecordError(
            f"{path}: time step {mean_dt:.6g} s is outside [{MIN_DT_S:g}, {MAX_DT_S:g}] s "
            f"(a force or step test is sampled at 10 Hz to 1 MHz)"
        )
    if np.max(np.abs(dt - mean_dt)) > 0.01 * mean_dt:
        k = int(np.argmax(np.abs(dt - mean_dt)))
        raise RecordError(
            f"{path}: line {line_nos[k + 1]}: uneven time step {dt[k]:.6g} s (mean "
            f"{mean_dt:.6g} s); resample to equal steps"
        )
    if kind == "step":
        return StepRecord(path, t, data[:, 1].copy(), data[:, 2].copy())
    re = data[:, 3]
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
    settle_cycles: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One imposed-deflection test on the simulated integrated seat (``sim``: a
    :class:`hal.sim.params.SimSeatParams`, its friction model included), sampled at
    ``sample_hz``: (t, h, force), with the rig bias of Eq. 9 and optional Gaussian measurement
    noise. The rig runs ``settle_cycles`` before it records (default: none for Coulomb
    friction; for a bristle model enough for its start to be forgotten to 1e-4, 2.3 x_ps / A
    cycles, at least 1), so a record shows the repeating loop."""
    from hal.sim.plant import imposed_deflection

    if settle_cycles is None:
        settle_cycles = settle_cycles_for(sim.integrated, amplitude_m)
    every = round(1.0 / (sample_hz * internal_dt_s))
    r = imposed_deflection(
        sim.integrated,
        re_ohm,
        amplitude_m=amplitude_m,
        freq_hz=freq_hz,
        cycles=cycles,
        dt_s=1.0 / (sample_hz * every),
        with_bias=True,
        settle_cycles=settle_cycles,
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


def settle_cycles_for(ip, amplitude_m: float) -> int:
    """Cycles a rig runs before recording so that the friction's bristle state (decaying by
    e^(-4 A / x_ps) a cycle) has forgotten its start to 1e-4: 0 for Coulomb friction, else
    ceil(2.3 x_ps / A), at least 1 and at most 100 (``ip``: an IntegratedParams)."""
    fr = ip.friction
    if fr.model == "coulomb" or ip.f0_n <= 0.0:
        return 0
    zs = fr.presliding_m * max(1.0, fr.static_n / ip.f0_n if fr.stribeck else 1.0)
    return int(min(100, max(1, math.ceil(2.3 * zs / amplitude_m))))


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
    tests use its integrated plant (Table 1 by default) with its friction model
    (``hal.sim.integrated.friction``: a Dahl or LuGre seat gives Dahl or LuGre records), the
    step test its rheostat and angle sensor. Noise (seeded): ``force_noise_n`` on the load
    cell, ``deflection_noise_m`` on the rig's displacement transducer.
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
            comment=f"simulated MTS test: {amp * 1000:g} mm, {freq:g} Hz sine, Re {re_ohm:g} Ohm; "
            f"friction {sim.integrated.friction.describe(sim.integrated.f0_n)}",
        )
        written.append(str(name))
    t, cmd, angle = simulate_step_test(sim, sample_hz=sample_hz)
    name = out / "rheostat_step.csv"
    write_step_csv(name, t, cmd, angle)
    written.append(str(name))
    return written
