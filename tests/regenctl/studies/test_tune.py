"""regenctl tune: the search, its executors (same results on each), and --write."""

from __future__ import annotations

import functools
import os
import shutil
from pathlib import Path

import pytest

from hal.sim.excitation import parse_scenario
from regenctl.runtime.config import Config
from regenctl.studies import tune

ROOT = str(Path(__file__).resolve().parents[3])

# short runs: 2 s evaluated after 0.5 s on the simplified plant (the search logic is what is
# tested here, not the comfort figures)
_SCENARIO = parse_scenario("sine:freq_hz=1.5")


def _cfg() -> Config:
    from regenctl.runtime import app

    return app.with_overrides(Config(), plant="simplified", seed=3)


def _search(executor: tune.Executor) -> tune.TuneResult:
    return tune.tune(
        _cfg(),
        [_SCENARIO],
        law="fixed",
        max_deflection_m=1.0,
        max_hits=1000,
        duration_s=2.0,
        settle_s=0.5,
        initial=4,
        rounds=1,
        per_round=2,
        search_seed=5,
        executor=executor,
    )


@functools.lru_cache(maxsize=1)
def _in_process() -> tune.TuneResult:
    """The search in this process (a pure computation: shared by two tests)."""
    return _search(tune.LocalExecutor(1))


def _figures(result: tune.TuneResult) -> list[tuple[str, float]]:
    return [(c.spec, c.objective) for c in result.candidates]


def test_search_is_the_same_in_one_process_in_a_pool_and_on_dask() -> None:
    from distributed import Client, LocalCluster

    one = _in_process()
    with tune.LocalExecutor(2) as pool:
        two = _search(pool)
    with (
        LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        dask = _search(tune.DaskExecutor(client))
    assert len(one.candidates) == 6
    assert _figures(one) == _figures(two) == _figures(dask)
    assert one.best is not None and dask.best is not None
    assert one.best.spec == dask.best.spec


def test_best_is_the_lowest_feasible_objective_and_refinement_narrows_around_it() -> None:
    r = _in_process()
    feasible = [c for c in r.candidates if c.feasible]
    assert r.best is min(feasible, key=lambda c: c.objective)
    first, refined = r.candidates[:4], r.candidates[4:]
    best0 = min(first, key=lambda c: c.objective).values["ohm"]
    # round 1 samples a box half as wide (25 Ohm) centred on the best of round 0
    assert all(abs(c.values["ohm"] - best0) <= 12.5 + 1e-9 for c in refined)


def test_a_stroke_bound_nobody_meets_leaves_no_best() -> None:
    r = tune.tune(
        _cfg(),
        [_SCENARIO],
        law="fixed",
        max_deflection_m=1e-6,
        duration_s=1.0,
        settle_s=0.2,
        initial=2,
        rounds=0,
        executor=tune.LocalExecutor(1),
    )
    assert r.best is None
    assert not any(c.feasible for c in r.candidates)


def test_unknown_law_metric_or_key_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown law"):
        tune.tune(_cfg(), [_SCENARIO], law="pid")
    with pytest.raises(ValueError, match="metric"):
        tune.tune(_cfg(), [_SCENARIO], law="fixed", metric="rms")
    with pytest.raises(ValueError, match="no parameter"):
        tune.tune(_cfg(), [_SCENARIO], law="lq", fixed={"k1": 1.0})


def test_law_specs_parse_back() -> None:
    from regenctl.runtime.control.laws import parse_controller

    spec = tune.law_spec("plan", {"q": 300.0, "rho": 0.1, "horizon": 12.4, "tau": 0.1})
    assert spec == "plan:q=300.0,rho=0.1,horizon=12,tau=0.1"
    assert parse_controller(spec).params.horizon == 12
    assert tune.law_spec("hinf", {"k1": 1.0, "k2": -2.0}) == "hinf:1.0,-2.0"


def test_the_best_law_written_to_the_shipped_config_loads_as_that_law(tmp_path) -> None:
    from regenctl.runtime import app
    from regenctl.runtime.config import load_config
    from regenctl.studies.configfile import write_keys

    path = tmp_path / "sim.yaml"
    shutil.copy(os.path.join(ROOT, "config", "sim.yaml"), path)
    before = path.read_text()
    values = {"q": 700.0, "rho": 0.045, "horizon": 16, "tau": 0.2}
    write_keys(path, tune.config_keys_for("plan", values))
    cfg = load_config(path)
    assert cfg.control.law == "plan"
    assert (cfg.control.lq.q_defl, cfg.control.lq.horizon, cfg.control.lq.floor_tau_s) == (
        700.0,
        16,
        0.2,
    )
    assert app.build_law(cfg) == app.build_law(load_config(path), tune.law_spec("plan", values))
    after = path.read_text()
    comments = [ln for ln in before.splitlines() if ln.lstrip().startswith("#")]
    assert all(c in after for c in comments)


def test_the_spaces_keys_and_forms_are_the_registrys() -> None:
    from regenctl.runtime.control import laws

    assert set(tune.spaces()) == {"fixed", "hinf", "lq", "plan", "preview", "skyhook"}
    assert tune.spaces()["hinf"] == dict(laws.kind("hinf").space)
    assert tune.law_keys("lq") == ("q", "rho", "energy", "harvest", "lead")
    assert tune.config_keys_for("skyhook", {"c": 700.0}) == {
        "control.law": "skyhook",
        "control.skyhook_c_ns_m": 700.0,
    }
    assert tune.config_values(_cfg(), "lq")["q"] == _cfg().control.lq.q_defl


def test_tradeoff_ends_at_the_fixed_harvesting_resistance() -> None:
    cfg = _cfg()
    pts = tune.tradeoff(
        cfg, [_SCENARIO], {"q": 1000.0}, [0.0, 1.0], 2.0, 0.5, tune.LocalExecutor(1)
    )
    assert [p[0] for p in pts] == [0.0, 1.0]
    fixed = tune.run_job(tune.Job(cfg, _SCENARIO, "fixed:5.0", 2.0, 0.5))
    assert pts[1][1] == pytest.approx(fixed["fw_rms"], rel=1e-3)
    assert pts[1][2] == pytest.approx(fixed["mean_power_w"], rel=1e-3)
