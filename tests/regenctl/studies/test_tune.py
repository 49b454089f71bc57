"""regenctl tune: the search, its executors (same results on each), and --write."""

from __future__ import annotations

import functools
import os
import shutil
from pathlib import Path

import pytest
import yaml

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


_TEXT = """\
# a comment at the top
control:
  law: hinf                 # hinf | skyhook | fixed
  gains: [4600.0, -600.0]   # K
  rheostat:
    deg_per_ohm: 2.0
hal:
  backend: sim
"""


def test_set_yaml_key_replaces_a_value_and_keeps_its_comment() -> None:
    out = tune.set_yaml_key(_TEXT, "control.law", "lq")
    assert "  law: lq                 # hinf | skyhook | fixed\n" in out
    assert len(out.splitlines()) == len(_TEXT.splitlines())
    changed = [(a, b) for a, b in zip(_TEXT.splitlines(), out.splitlines(), strict=True) if a != b]
    assert len(changed) == 1
    out = tune.set_yaml_key(_TEXT, "control.gains", [1.0, -2.0])
    assert yaml.safe_load(out)["control"]["gains"] == [1.0, -2.0]
    assert "# K" in out


def test_set_yaml_key_adds_missing_keys_and_sections_in_place() -> None:
    out = tune.set_yaml_key(_TEXT, "control.lq.rho", 0.25)
    out = tune.set_yaml_key(out, "control.lq.q_defl", 300.0)
    out = tune.set_yaml_key(out, "control.rheostat.rate_limit_deg_s", 1500.0)
    data = yaml.safe_load(out)
    assert data["control"]["lq"] == {"rho": 0.25, "q_defl": 300.0}
    assert data["control"]["rheostat"] == {"deg_per_ohm": 2.0, "rate_limit_deg_s": 1500.0}
    assert data["hal"] == {"backend": "sim"}
    assert out.startswith("# a comment at the top\n")
    assert "law: hinf                 # hinf | skyhook | fixed" in out


def test_write_keys_on_the_shipped_config_keeps_it_loadable_and_commented(tmp_path) -> None:
    from regenctl.runtime.config import load_config

    path = tmp_path / "sim.yaml"
    shutil.copy(os.path.join(ROOT, "config", "sim.yaml"), path)
    before = path.read_text()
    keys = tune.config_keys_for("plan", {"q": 700.0, "rho": 0.045, "horizon": 16, "tau": 0.2})
    tune.write_keys(str(path), keys)
    cfg = load_config(path)
    assert cfg.control.law == "plan"
    assert cfg.control.lq.q_defl == 700.0
    assert cfg.control.lq.horizon == 16
    assert cfg.control.lq.floor_tau_s == 0.2
    after = path.read_text()
    comments = [ln for ln in before.splitlines() if ln.lstrip().startswith("#")]
    assert all(c in after for c in comments)


def test_write_keys_leaves_the_file_alone_when_the_result_would_not_load(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(_TEXT)
    with pytest.raises(Exception, match="law"):
        tune.write_keys(str(path), {"control.law": "no-such-law"})
    assert path.read_text() == _TEXT
    assert not (tmp_path / "c.yaml.tune-tmp").exists()


def test_tradeoff_ends_at_the_fixed_harvesting_resistance() -> None:
    cfg = _cfg()
    pts = tune.tradeoff(
        cfg, [_SCENARIO], {"q": 1000.0}, [0.0, 1.0], 2.0, 0.5, tune.LocalExecutor(1)
    )
    assert [p[0] for p in pts] == [0.0, 1.0]
    fixed = tune.run_job(tune.Job(cfg, _SCENARIO, "fixed:5.0", 2.0, 0.5))
    assert pts[1][1] == pytest.approx(fixed["fw_rms"], rel=1e-3)
    assert pts[1][2] == pytest.approx(fixed["mean_power_w"], rel=1e-3)
