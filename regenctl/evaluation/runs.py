"""Figures of one simulated run, from the seat's true record at the plant's internal rate."""

from __future__ import annotations

from typing import Any

import numpy as np

from regenctl.evaluation.iso2631 import ride_metrics, rms


def run_metrics(truth: dict[str, np.ndarray]) -> dict[str, float]:
    """Seat motion and harvested-energy figures of a run.

    ``truth`` is :meth:`hal.sim.seat.SimulatedSeat.truth_record` (SI units, internal rate).
    Returns rms_seat_acc (m/s^2), rms_floor_acc, max_abs_seat_acc, max_deflection_m (max |h|),
    max_seat_displacement_m (max |zs|), power_rms_w, power_max_w, energy_j (integral of the
    power at the load), current_rms_a, current_max_a (load current), mean_re_ohm.
    """
    t = truth["t"]
    if t.size < 2:
        raise ValueError("the run recorded fewer than two plant steps")
    dt = float(np.median(np.diff(t)))
    p = truth["power"]
    cur = truth["load_current"]
    return {
        "rms_seat_acc": round(rms(truth["zs_acc"]), 6),
        "rms_floor_acc": round(rms(truth["zv_acc"]), 6),
        "max_abs_seat_acc": round(float(np.max(np.abs(truth["zs_acc"]))), 6),
        "max_deflection_m": round(float(np.max(np.abs(truth["h"]))), 6),
        "max_seat_displacement_m": round(float(np.max(np.abs(truth["zs"]))), 6),
        "power_rms_w": round(rms(p), 6),
        "power_max_w": round(float(np.max(p)), 6),
        "energy_j": round(float(np.sum(p) * dt), 6),
        "current_rms_a": round(rms(cur), 6),
        "current_max_a": round(float(np.max(np.abs(cur))), 6),
        "mean_re_ohm": round(float(np.mean(truth["re_ohm"])), 4),
    }


def iso_metrics(truth: dict[str, np.ndarray]) -> dict[str, float]:
    """ISO 2631-1 figures (Wk, Eq. 25) of the true seat and floor accelerations, whole run."""
    fs = 1.0 / float(np.median(np.diff(truth["t"])))
    m = ride_metrics(truth["zs_acc"], truth["zv_acc"], fs)
    return {
        "fw_rms_seat_acc": round(m["fw_rms"], 6),
        "vdv_seat": round(m["vdv"], 6),
        "mtvv_seat": round(m["mtvv"], 6),
        "crest_factor": round(m["crest"], 4),
        "seat_ratio": round(m["seat"], 6),
        "vdv_ratio": round(m["vdv_ratio"], 6),
        "fw_rms_floor_acc": round(m["floor_fw_rms"], 6),
        "vdv_floor": round(m["floor_vdv"], 6),
    }


def simulation_summary(sim: Any) -> dict[str, Any]:
    """The ``regenctl simulate --json`` object: loop, seat, ISO 2631-1 and end-stop figures."""
    loop = sim.loop
    out: dict[str, Any] = {
        "controller": sim.law,
        "cycles": loop.cycles,
        "missed_deadlines": loop.missed_deadlines,
        "duration_s": round(loop.duration_s, 6),
        "real_time_factor": round(loop.real_time_factor, 1),
        "end_stop_hits": sim.end_stop_hits,
        "fail_safe_cycles": loop.fail_safe_cycles,
        "faults": loop.faults,
    }
    out.update(run_metrics(sim.truth))
    out.update(iso_metrics(sim.truth))
    out["compute_us"] = loop.timing.get("compute", {})
    if loop.telemetry_rows is not None:
        out["telemetry_rows"] = loop.telemetry_rows
        out["telemetry_rows_lost"] = loop.telemetry_rows_lost
    return out
