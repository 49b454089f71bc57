"""The telemetry row: its columns with their units, how each is written, its value limits, and
the codes of its ``fault`` column with their names.

One schema for everything that touches a row: the loop builds it in :data:`COLUMNS` order, the
writer formats it with :data:`ROW_FORMAT`, the reader checks it against :data:`COLUMN_LIMITS` and
:data:`INTEGER_COLUMNS`, and the analysis names faults with :data:`FAULT_NAMES` and reads the
``health`` column's control bits with :data:`CONTROL_MASK`.
"""

from __future__ import annotations

from hal.base import CHANNEL_INDEX, CHANNELS, PREVIEW

#: The columns in row order: (name, unit, description). Units are SI (degrees at the rheostat,
#: us for timing) and also end each name; "" for codes and counts. The loop builds its rows in
#: this order; the records (MDF4, MCAP) and the live view take their units and channel
#: descriptions from here.
COLUMN_SPECS: tuple[tuple[str, str, str], ...] = (
    ("t_s", "s", "cycle deadline on the loop's clock"),
    ("cycle", "", "cycle index on the time grid (skipped periods leave gaps)"),
    ("h_m", "m", "deflection h = zs - zv (x1)"),
    ("h_dot_mps", "m/s", "estimated deflection rate h'"),
    ("zs_dot_est_mps", "m/s", "estimated seat absolute velocity (x2)"),
    ("seat_acc_mps2", "m/s^2", "measured seat acceleration zs''"),
    ("base_acc_mps2", "m/s^2", "measured base acceleration zv''"),
    ("u_n", "N", "desired force u = K X (Eq. 18)"),
    ("u_lim2_n", "N", "force at 0 Ohm (Eq. 22)"),
    ("branch", "", "mapping branch (regenctl.runtime.control.mapping.Branch)"),
    ("re_cmd_ohm", "Ohm", "resistance wanted (Eq. 23-24)"),
    ("angle_cmd_deg", "deg", "rheostat angle commanded after the rate limit"),
    ("angle_meas_deg", "deg", "rheostat angle measured"),
    ("current_a", "A", "current through Re"),
    ("voltage_v", "V", "voltage across Re"),
    ("power_w", "W", "harvested power P = Ue Ie"),
    ("health", "", "bit mask of unhealthy channels (bit i = HEALTH_BITS[i]); 0 = all OK"),
    ("fault", "", "the first fault code that applied (FAULT_NAMES below); 0 none"),
    ("lateness_us", "us", "wake-up lateness against the deadline"),
    ("read_us", "us", "HAL read duration"),
    ("compute_us", "us", "estimate + law + map duration"),
    ("write_us", "us", "HAL write (rheostat command) duration"),
    ("missed", "", "periods skipped just before this cycle"),
    ("u_dev_n", "N", "force the device gives at the commanded angle (model, Eq. 24 right side)"),
)
#: The column names in row order.
COLUMNS: tuple[str, ...] = tuple(name for name, _, _ in COLUMN_SPECS)
#: Unit of each column ("" for codes and counts).
UNITS: dict[str, str] = {name: unit for name, unit, _ in COLUMN_SPECS}
#: What each column holds.
DESCRIPTIONS: dict[str, str] = {name: doc for name, _, doc in COLUMN_SPECS}

#: What each bit of the ``health`` column stands for: bit i is ``hal.base.CHANNELS[i]``, and the
#: bit after them the optional preview channel (set when a sample's preview is not OK; a sample
#: without a preview sets none).
HEALTH_BITS: tuple[str, ...] = (*CHANNELS, PREVIEW)
#: The preview channel's bit in the ``health`` column.
PREVIEW_BIT: int = 1 << HEALTH_BITS.index(PREVIEW)

#: Channels the control law needs: one of them unhealthy is an ``unhealthy_sample`` fault (the
#: controller decides what it means); any other channel unhealthy is an ``aux_channel`` fault.
CONTROL_CHANNELS: tuple[str, ...] = ("deflection", "seat_acc", "base_acc")
#: Bits of :data:`CONTROL_CHANNELS` in the ``health`` column (bit i = ``hal.base.CHANNELS[i]``).
CONTROL_MASK: int = sum(1 << CHANNEL_INDEX[c] for c in CONTROL_CHANNELS)

#: Columns that hold whole numbers (written with ``%d``).
INTEGER_COLUMN_NAMES: frozenset[str] = frozenset({"cycle", "branch", "health", "fault", "missed"})

#: printf-style format of ``t_s``: fixed to the microsecond, whatever the uptime. The loop's clock
#: is CLOCK_MONOTONIC (seconds since boot); 9 significant digits would leave 1 ms after 28 hours
#: of uptime and 10 ms after 11.6 days, no longer the 100 Hz grid. A float64 keeps the
#: microsecond up to 2**33 s (272 years).
T_FORMAT = "%.6f"
#: printf-style format of one row (whole numbers as ``%d``, ``t_s`` as :data:`T_FORMAT`, the
#: rest with 9 significant digits).
ROW_FORMAT = ",".join(
    "%d" if c in INTEGER_COLUMN_NAMES else T_FORMAT if c == "t_s" else "%.9g" for c in COLUMNS
)

#: Largest cycle number accepted (2**53: exact in a float64).
MAX_CYCLE = 2**53
#: Largest magnitude of each numeric column (SI): far beyond any real seat, these only catch
#: corrupt data whose figures would overflow (a^4 in the VDV) and print as inf or NaN.
#: NaN and infinities are allowed outside ``t_s`` and ``cycle`` (a missing channel is NaN);
#: the analysis counts them as unhealthy samples.
COLUMN_LIMITS: dict[str, float] = {
    c: 1e10 if c == "t_s" else 1e6 if c.endswith("acc_mps2") else 1e12 if c.endswith("_us") else 1e9
    for c in COLUMNS
    if c not in INTEGER_COLUMN_NAMES
}
#: Whole-number columns and their inclusive ranges.
INTEGER_COLUMNS: dict[str, tuple[int, int]] = {
    "cycle": (0, MAX_CYCLE),
    "branch": (-1000, 1000),
    "health": (0, 2**31 - 1),
    "fault": (0, 255),
    "missed": (0, MAX_CYCLE),
}

FAULT_NONE = 0
FAULT_READ = 1
FAULT_SAMPLE = 2
FAULT_WRITE = 3
FAULT_RHEOSTAT = 4
FAULT_OVERRUN = 5
FAULT_FROZEN = 6
FAULT_AUX = 7
FAULT_CONTROLLER = 8
#: The telemetry ``fault`` column's codes (a row holds the first that applied, in the order the
#: loop checks them; see :mod:`regenctl.runtime.loop`).
FAULT_NAMES: dict[int, str] = {
    FAULT_READ: "read_error",
    FAULT_SAMPLE: "unhealthy_sample",
    FAULT_WRITE: "write_error",
    FAULT_RHEOSTAT: "rheostat_tracking",
    FAULT_OVERRUN: "overrun_storm",
    FAULT_FROZEN: "frozen_sensor",
    FAULT_AUX: "aux_channel",
    FAULT_CONTROLLER: "controller_error",
}
