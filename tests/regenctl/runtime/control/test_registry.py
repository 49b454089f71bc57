"""The law registry (regenctl.runtime.control.laws): every law declared once, in its module, and
read from there by the config, the command line, the composition root and the tuner."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hal.params import ConfigError, iter_params, live_keys
from regenctl.runtime import app
from regenctl.runtime.config import Config, ControlConfig, load_config
from regenctl.runtime.control import laws
from regenctl.runtime.control.laws.base import LawKind, SpecKey

ROOT = Path(__file__).resolve().parents[4]


def test_every_law_module_is_found_with_its_forms():
    assert laws.names() == ("fixed", "hinf", "lq", "plan", "preview", "skyhook")
    assert "'hinf:<k1>,<k2>'" in laws.forms() and "skyhook:<c N s/m>" in laws.help_text()


def test_the_config_keys_are_the_laws_declarations():
    keys = {k for k, _v, _m in iter_params(Config())}
    for name in ("control.gains", "control.skyhook_c_ns_m", "control.fixed_ohm"):
        assert name in keys and name in live_keys(Config())
    assert "control.lq.q_defl" in keys and "control.lq.horizon" in keys
    law = next(f for f in dataclasses.fields(ControlConfig) if f.name == "law")
    assert law.metadata["choices"] == laws.names()


@pytest.mark.parametrize("name", ["fixed", "hinf", "lq", "plan", "preview", "skyhook"])
def test_a_form_made_from_values_parses_back_to_them(name):
    k = laws.kind(name)
    values = {key: v * 0.75 for key, v in k.values(k.params()).items()}
    spec = k.spec(values)
    found, params = laws.parse_spec(spec)
    assert found is k and k.values(params) == k.values(k.with_values(values))


@pytest.mark.parametrize(
    ("name", "values", "keys"),
    [
        ("hinf", {"k1": 1.0, "k2": -2.0}, {"control.law": "hinf", "control.gains": [1.0, -2.0]}),
        ("skyhook", {"c": 700.0}, {"control.law": "skyhook", "control.skyhook_c_ns_m": 700.0}),
        ("fixed", {"ohm": 7.5}, {"control.law": "fixed", "control.fixed_ohm": 7.5}),
        (
            "plan",
            {"q": 700.0, "horizon": 15.6},
            {"control.law": "plan", "control.lq.q_defl": 700.0, "control.lq.horizon": 16},
        ),
    ],
)
def test_config_keys_of_values(name, values, keys):
    assert laws.kind(name).config_keys(values) == keys


def test_a_law_from_the_config_and_from_its_form_are_the_same():
    cfg = Config()
    for spec, changes in (
        ("hinf:1000.0,-300.0", {"law": "hinf", "gains": (1000.0, -300.0)}),
        ("skyhook:900.0", {"law": "skyhook", "skyhook_c_ns_m": 900.0}),
        ("fixed:12.0", {"law": "fixed", "fixed_ohm": 12.0}),
    ):
        c = dataclasses.replace(cfg, control=dataclasses.replace(cfg.control, **changes))
        assert app.build_law(c) == app.build_law(cfg, spec)


def test_a_model_check_holds_for_the_config_and_the_form_alike(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("control:\n  model: {r_max: 40}\n  fixed_ohm: 45\n")
    with pytest.raises(ConfigError, match="fixed_ohm: 45 Ohm is outside the rheostat's range"):
        load_config(path)
    small = dataclasses.replace(Config().control.model, r_max=40.0)
    with pytest.raises(ValueError, match="'fixed:45': fixed_ohm: 45 Ohm is outside"):
        laws.from_spec("fixed:45", small, 0.01)


def test_registering_after_the_config_schema_was_made_is_refused():
    @dataclasses.dataclass(frozen=True)
    class P:
        late_c: float = 1.0

    late = LawKind(
        "late", "too late", ("late",), P, lambda p, m, t: None, (SpecKey("c", "late_c"),)
    )
    with pytest.raises(RuntimeError, match=r"before regenctl\.runtime\.config is imported"):
        laws.register(late)
    assert "late" not in laws.names()


def test_a_declaration_that_names_a_missing_field_is_refused():
    @dataclasses.dataclass(frozen=True)
    class P:
        c: float = 1.0

    with pytest.raises(ValueError, match="sets no field"):
        LawKind("x", "", ("x",), P, lambda p, m, t: None, (SpecKey("c", "nope"),))
    with pytest.raises(ValueError, match="not one of its keys"):
        LawKind(
            "x",
            "",
            ("x",),
            P,
            lambda p, m, t: None,
            (SpecKey("c", "c"),),
            space={"d": (0, 1, False)},
        )


# --- a law added in one module, handed to the registry before the config loads ---------------
EXAMPLE = '''
"""An example law in one module: a damper u = -c h' (what a passive damper of c N s/m gives)."""

from dataclasses import dataclass

from hal.params import param
from regenctl.runtime.control.laws.base import Law, LawKind, SpecKey


@dataclass(frozen=True)
class DamperParams:
    """The damper law's coefficient."""

    damper_c_ns_m: float = param(800.0, unit="N s/m", lo=0.0, hi=1e4, live=True, doc="u = -c h'")


class DamperLaw(Law):
    __slots__ = ("c",)

    def __init__(self, c):
        object.__setattr__(self, "c", float(c))

    def force(self, x1_m, x2_mps, h_dot_mps):
        return -self.c * h_dot_mps

    def spec(self):
        return f"damper:{self.c!r}"


LAW = LawKind(
    name="damper",
    doc="u = -c h' (an example)",
    forms=("damper", "damper:<c N s/m>"),
    params=DamperParams,
    build=lambda p, model, period_s: DamperLaw(p.damper_c_ns_m),
    keys=(SpecKey("c", "damper_c_ns_m"),),
    space={"c": (0.0, 3000.0, False)},
)
'''

CHECKS = """
import contextlib, io, json, sys
import example_law  # one module: the law and its declaration
from regenctl.runtime.control import laws

laws.register(example_law.LAW)  # before the config is loaded, as a plug-in does
from hal.params import ConfigError, live_keys, render
from regenctl.runtime import app
from regenctl.runtime.config import load_config

out = {"names": list(laws.names()), "help": laws.help_text()}
cfg = load_config(sys.argv[1])
out["config_c"] = cfg.control.damper_c_ns_m
out["live"] = "control.damper_c_ns_m" in live_keys(cfg)
out["rendered"] = "damper_c_ns_m: 900.0" in render(cfg)
try:
    load_config(sys.argv[2])
except ConfigError as exc:
    out["bad_config"] = str(exc)
out["from_config"] = app.build_law(cfg).spec()
out["from_spec"] = app.build_law(cfg, "damper:500").spec()
try:
    app.build_law(cfg, "damper:1e9")
except ValueError as exc:
    out["bad_spec"] = str(exc)
k = laws.kind("damper")
out["spec_of_values"] = k.spec({"c": 700.0})
out["config_keys"] = k.config_keys({"c": 700.0})
sim = app.simulate(cfg, duration_s=0.3)
out["simulated"] = [sim.law, sim.loop.cycles]
from regenctl.studies import tune

out["tune"] = [tune.spaces()["damper"], tune.law_spec("damper", {"c": 700.0})]
out["tune_keys"] = tune.config_keys_for("damper", {"c": 700.0})
from regenctl.cli import build_parser, main

sub = build_parser(["simulate"])._subparsers._group_actions[0].choices["simulate"]
out["simulate_help"] = sub.format_help()
out["tune_law"] = build_parser(["tune"]).parse_args(["tune", "--law", "damper"]).law
out["cli"] = []
for extra in ([], ["--controller", "damper:500"]):  # the command line, end to end
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = main(["simulate", "--config", sys.argv[1], *extra, "--duration", "0.2", "--json"])
    out["cli"].append([code, json.loads(printed.getvalue())["controller"]])
print(json.dumps(out))
"""


def test_a_law_added_in_one_module_reaches_config_forms_app_and_simulation(tmp_path):
    (tmp_path / "example_law.py").write_text(textwrap.dedent(EXAMPLE))
    good = tmp_path / "good.yaml"
    good.write_text("control:\n  law: damper\n  damper_c_ns_m: 900\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("control:\n  damper_c_ns_m: 1e9\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    res = subprocess.run(
        [sys.executable, "-c", CHECKS, str(good), str(bad)],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert "damper" in out["names"] and "damper:<c N s/m>" in out["help"]
    assert out["config_c"] == 900.0 and out["live"] and out["rendered"]
    assert out["bad_config"].endswith(
        "control.damper_c_ns_m: 1000000000.0 is above the maximum 10000.0 N s/m"
    )
    assert out["from_config"] == "damper:900.0" and out["from_spec"] == "damper:500.0"
    assert out["bad_spec"].startswith("'damper:1e9': control.damper_c_ns_m: 1000000000.0 is above")
    assert out["spec_of_values"] == "damper:700.0"
    assert out["config_keys"] == {"control.law": "damper", "control.damper_c_ns_m": 700.0}
    assert out["simulated"] == ["damper:900.0", 30]
    assert out["tune"] == [{"c": [0.0, 3000.0, False]}, "damper:700.0"]
    assert out["tune_keys"] == {"control.law": "damper", "control.damper_c_ns_m": 700.0}
    assert "damper:<c N s/m>" in " ".join(out["simulate_help"].split())
    assert out["tune_law"] == "damper"
    assert out["cli"] == [[0, "damper:900.0"], [0, "damper:500.0"]]


def test_a_law_cannot_take_a_key_of_the_controller_itself_or_another_laws():
    from regenctl.runtime.control.laws.base import LawKind as Kind

    @dataclasses.dataclass(frozen=True)
    class P:
        fail_safe_ohm: float = 1.0

    sneaky = Kind(
        "sneaky", "", ("sneaky",), P, lambda p, m, t: None, (SpecKey("c", "fail_safe_ohm"),)
    )
    saved = dict(laws.kinds())
    try:
        laws._kinds = {**saved, "sneaky": sneaky}
        with pytest.raises(ValueError, match=r"control\.fail_safe_ohm, a key of the controller"):
            laws.config_fields(reserved=frozenset({"fail_safe_ohm"}))
        twin = dataclasses.replace(laws.kind("hinf"), name="twin")
        laws._kinds = {**saved, "twin": twin}
        with pytest.raises(ValueError, match=r"both declare control\.gains"):
            laws.config_fields()
    finally:
        laws._kinds = saved
