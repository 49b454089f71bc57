"""Controller comparison: best-fixed search, reproducibility, dwells and the plot set (short runs
on the simplified plant where physics is not the point)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from hal.sim.excitation import parse_scenario
from regenctl.runtime import app
from regenctl.runtime.config import load_config
from regenctl.studies.evaluation import compare, plots, report

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
SHORT_RANDOM = parse_scenario(compare.STANDARD_RANDOM_SCENARIO)


def _cfg(plant: str = "simplified", seed: int = compare.STANDARD_SEED):
    return app.with_overrides(load_config(None), plant=plant, seed=seed)


@pytest.fixture(scope="module")
def comparison() -> compare.Comparison:
    """One short comparison shared by several tests (12 s evaluated after 2 s)."""
    return compare.evaluate(
        _cfg(),
        SHORT_RANDOM,
        ["hinf", "fixed:0", "fixed:50", "best-fixed"],
        duration_s=12.0,
        settle_s=2.0,
    )


# --- best-fixed -----------------------------------------------------------------------------
def test_best_fixed_search_finds_an_interior_minimum_within_tolerance() -> None:
    calls: list[float] = []

    def f(re: float) -> float:
        calls.append(re)
        return (re - 17.3) ** 2 + 1.0

    b = compare.find_best_fixed(f, 0.0, 50.0)
    assert b.re_ohm == pytest.approx(17.3, abs=compare.CompareParams().best_fixed_xatol_ohm)
    assert len(calls) == len(set(calls)) == b.runs
    assert b.fw_rms == min(v for _, v in b.tried)


def test_best_fixed_search_keeps_a_bound_when_the_minimum_is_there() -> None:
    b = compare.find_best_fixed(lambda re: 10.0 - 0.1 * re, 0.0, 50.0)
    assert b.re_ohm == 50.0


def test_best_fixed_is_no_worse_than_any_resistance_it_tried(
    comparison: compare.Comparison,
) -> None:
    b = comparison.best_fixed
    assert b is not None
    grid = set(compare.CompareParams().best_fixed_grid_ohm)
    assert grid <= {re for re, _ in b.tried}
    assert all(b.fw_rms <= fw for _, fw in b.tried)
    best_run = comparison.runs["best-fixed"]
    assert best_run.metrics["fw_rms"] == pytest.approx(b.fw_rms, rel=1e-12)
    assert best_run.metrics["fw_rms"] <= comparison.runs["fixed:0"].metrics["fw_rms"]
    assert best_run.metrics["fw_rms"] <= comparison.runs["fixed:50"].metrics["fw_rms"]
    assert 0.0 <= b.re_ohm <= 50.0


# --- running ----------------------------------------------------------------------------------
def test_same_seed_gives_the_same_numbers_and_another_seed_does_not(
    comparison: compare.Comparison,
) -> None:
    again = compare.evaluate(  # without the plot traces (regenctl evaluate without --plots)
        _cfg(), SHORT_RANDOM, ["hinf", "fixed:0"], duration_s=12.0, settle_s=2.0, traces=False
    )
    for c in ("hinf", "fixed:0"):
        a, b = comparison.runs[c].metrics, again.runs[c].metrics
        assert {k: v for k, v in a.items() if k != "wall_s"} == {
            k: v for k, v in b.items() if k != "wall_s"
        }
        assert again.runs[c].traces is None and comparison.runs[c].traces is not None
        assert again.transmissibility[c].magnitude.tolist() == (
            comparison.transmissibility[c].magnitude.tolist()
        )
    other = compare.evaluate(
        _cfg(seed=compare.STANDARD_SEED + 1), SHORT_RANDOM, ["fixed:0"], 12.0, settle_s=2.0
    )
    assert other.floor["floor_fw_rms"] != comparison.floor["floor_fw_rms"]


def test_every_controller_sees_the_same_floor(comparison: compare.Comparison) -> None:
    floors = {r.metrics["floor_fw_rms"] for r in comparison.runs.values()}
    assert len(floors) == 1
    assert comparison.runs["fixed:0"].metrics["fw_rms"] != comparison.runs["hinf"].metrics["fw_rms"]


def test_runs_keep_decimated_traces_of_the_evaluated_window_only(
    comparison: compare.Comparison,
) -> None:
    p = compare.CompareParams()
    tr = comparison.runs["hinf"].traces
    assert tr is not None
    assert tr.t[0] >= 2.0 - 1e-9
    assert tr.t.size == pytest.approx(12.0 * p.plot_rate_hz, abs=2)
    assert comparison.runs["hinf"].metrics["duration_s"] == pytest.approx(12.0, abs=1e-9)
    # the suspension force in the traces is m zs'' (m = 80 kg)
    assert np.allclose(tr.force, 80.0 * tr.seat_acc)


def test_table3_and_table4_views_agree_with_the_runs(comparison: compare.Comparison) -> None:
    t3, t4 = comparison.table3(), comparison.table4()
    fw = {c: r.metrics["fw_rms"] for c, r in comparison.runs.items()}
    assert t3["fw_rms"] == fw
    assert set(t4["fw_rms"]) == {"fixed:0", "fixed:50", "best-fixed"}
    assert t4["fw_rms"]["fixed:0"] == pytest.approx(
        (fw["hinf"] - fw["fixed:0"]) / fw["fixed:0"] * 100
    )
    text = comparison.text()
    for label in report.TABLE3_ROWS.values():
        assert label in text
    json.loads(json.dumps(comparison.to_dict()))


def test_best_fixed_counts_agree_in_words_and_numbers(comparison: compare.Comparison) -> None:
    b = comparison.best_fixed
    assert b is not None
    assert sorted(b.reused_from) == ["fixed:0", "fixed:50"]  # both in the grid
    assert b.runs == b.search_simulations + len(b.reused_from)
    rerun = 0 if b.re_ohm in (0.0, 50.0) else 1
    assert b.simulations == b.search_simulations + rerun
    line = next(x for x in comparison.text().splitlines() if x.startswith("best-fixed:"))
    assert f"{b.runs} resistances tried, {b.search_simulations} of them simulated" in line
    assert "the other 2 reused from the requested fixed:0, fixed:50" in line
    assert f"{b.simulations} simulations in all" in line
    out = comparison.to_dict()["best_fixed"]
    assert (out["runs"], out["search_simulations"], out["simulations"]) == (
        b.runs,
        b.search_simulations,
        b.simulations,
    )


def test_one_controller_prints_no_table4() -> None:
    one = compare.evaluate(_cfg(), SHORT_RANDOM, ["fixed:0"], duration_s=3.0, settle_s=0.5)
    text = one.text()
    assert "Table 3" in text
    assert "Table 4" not in text
    assert text.rstrip() == text  # no blank header at the end


def test_bad_or_repeated_controllers_are_rejected_before_any_run() -> None:
    with pytest.raises(ValueError, match="bad controller"):
        compare.evaluate(_cfg(), SHORT_RANDOM, ["hinf", "pid"], 1.0)
    with pytest.raises(ValueError, match="repeat"):
        compare.evaluate(_cfg(), SHORT_RANDOM, ["fixed:0", "fixed:0"], 1.0)


def test_dwells_show_the_soft_seats_resonance_and_isolation_above_it() -> None:
    curves = compare.dwell_curves(_cfg(), {"fixed:50": "fixed:50"}, [1.2, 5.0])
    t = curves["fixed:50"].magnitude
    assert t[0] > 1.5
    assert t[1] < 0.7


# --- plots ----------------------------------------------------------------------------------
def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    return struct.unpack(">II", head[16:24])


def test_write_plots_writes_every_png(comparison: compare.Comparison, tmp_path: Path) -> None:
    files = plots.write_comparison_plots(comparison, tmp_path / "plots", "short random")
    names = {f.name for f in files}
    assert names == {
        "acceleration.png",
        "transmissibility.png",
        "resistance.png",
        "power.png",
        "force_displacement.png",
    }
    for f in files:
        assert f.stat().st_size > 10_000
        assert _png_size(f) == (1000, 600)
