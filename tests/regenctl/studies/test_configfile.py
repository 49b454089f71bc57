"""The one config writer (regenctl.studies.configfile): dotted keys set with comments and layout
kept, checked with the daemon's loader, replaced atomically with the file's mode; never through
a link, never a temporary file left behind."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from regenctl.runtime import app
from regenctl.runtime.config import load_config, to_plain
from regenctl.runtime.control import laws
from regenctl.studies import configfile
from regenctl.studies.configfile import ConfigWriteError, edited, write_keys

ROOT = Path(__file__).resolve().parents[3]
SIM_YAML = ROOT / "config" / "sim.yaml"

TEXT = """\
# a comment at the top
control:
  law: hinf                 # hinf | skyhook | fixed
  gains: [4600.0, -600.0]   # K
  rheostat:
    deg_per_ohm: 2.0
telemetry:
  enabled: false
"""


def test_a_value_replaced_keeps_its_comment_and_nothing_else_changes() -> None:
    out = edited(TEXT, {"control.law": "lq"})
    changed = [(a, b) for a, b in zip(TEXT.splitlines(), out.splitlines(), strict=True) if a != b]
    ((old, new),) = changed
    assert new.startswith("  law: lq ") and new.index("#") == old.index("#")  # comment in place
    assert new[new.index("#") :] == old[old.index("#") :]
    out = edited(TEXT, {"control.gains": [1.0, -2.0]})
    assert "  gains: [1.0, -2.0]        # K\n" in out  # the comment keeps its column


def test_missing_keys_and_sections_go_where_the_schema_puts_them() -> None:
    out = edited(TEXT, {"control.lq.rho": 0.25, "control.lq.q_defl": 300.0})
    out = edited(out, {"control.rheostat.rate_limit_deg_s": 1500.0, "control.fixed_ohm": 12.0})
    data = yaml.safe_load(out)
    assert data["control"]["lq"] == {"rho": 0.25, "q_defl": 300.0}
    assert data["control"]["rheostat"] == {"deg_per_ohm": 2.0, "rate_limit_deg_s": 1500.0}
    assert list(data["control"]) == ["law", "fixed_ohm", "gains", "lq", "rheostat"]  # schema order
    assert out.startswith("# a comment at the top\n")
    assert "law: hinf                 # hinf | skyhook | fixed" in out
    out = edited("loop:\n  rate_hz: 100\n", {"control.gains": [1.0, 2.0]})
    assert list(yaml.safe_load(out)) == ["loop", "control"]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("- 1\n- 2\n", "top level is not a mapping"),
        ("control: 3\n", "control is not a mapping"),
        ("control: [\n", "invalid YAML"),
    ],
)
def test_a_text_of_the_wrong_shape_is_refused(text: str, match: str) -> None:
    with pytest.raises(ConfigWriteError, match=match):
        edited(text, {"control.gains": [1.0, 2.0]})


def test_the_shipped_config_keeps_comments_mode_and_every_other_value(tmp_path) -> None:
    path = tmp_path / "sim.yaml"
    shutil.copy(SIM_YAML, path)
    os.chmod(path, 0o640)
    before = path.read_text()
    write_keys(path, {"control.law": "skyhook", "control.skyhook_c_ns_m": 900.0})
    after = path.read_text()
    assert [ln for ln in before.splitlines() if "#" in ln and "law:" not in ln] == [
        ln for ln in after.splitlines() if "#" in ln and "law:" not in ln
    ]
    plain_before, plain_after = to_plain(load_config(SIM_YAML)), to_plain(load_config(path))
    for p in (plain_before, plain_after):
        p["control"].pop("law")
        p["control"].pop("skyhook_c_ns_m")
    assert plain_after == plain_before
    assert os.stat(path).st_mode & 0o777 == 0o640
    assert sorted(os.listdir(tmp_path)) == ["sim.yaml"]


def test_a_result_that_would_not_load_leaves_the_file_and_nothing_beside_it(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(TEXT)
    with pytest.raises(ConfigWriteError, match=r"would not load after the edit: control\.law"):
        write_keys(path, {"control.law": "no-such-law"})
    assert path.read_text() == TEXT
    assert os.listdir(tmp_path) == ["c.yaml"]


def test_an_interrupted_write_leaves_the_file_and_nothing_beside_it(tmp_path, monkeypatch) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(TEXT)

    def interrupted(_path):
        raise KeyboardInterrupt

    monkeypatch.setattr("regenctl.runtime.config.load_config", interrupted)
    with pytest.raises(KeyboardInterrupt):
        write_keys(path, {"control.law": "lq"})
    assert path.read_text() == TEXT and os.listdir(tmp_path) == ["c.yaml"]


def test_a_link_at_the_name_is_refused_not_followed(tmp_path) -> None:
    target = tmp_path / "real.yaml"
    target.write_text(TEXT)
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    with pytest.raises(ConfigWriteError, match=r"link\.yaml: is a symbolic link"):
        write_keys(link, {"control.law": "lq"})
    assert link.is_symlink() and target.read_text() == TEXT
    assert sorted(os.listdir(tmp_path)) == ["link.yaml", "real.yaml"]


def test_a_fifo_a_hard_link_a_directory_or_a_missing_file_is_refused(tmp_path) -> None:
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigWriteError, match=r"fifo\.yaml: is a FIFO"):
        write_keys(fifo, {"control.law": "lq"})  # without blocking on it
    one = tmp_path / "one.yaml"
    one.write_text(TEXT)
    os.link(one, tmp_path / "two.yaml")
    with pytest.raises(ConfigWriteError, match="2 hard links"):
        write_keys(one, {"control.law": "lq"})
    (tmp_path / "dir").mkdir()
    with pytest.raises(ConfigWriteError, match="is a directory"):
        write_keys(tmp_path / "dir", {"control.law": "lq"})
    with pytest.raises(ConfigWriteError, match="no such file"):
        write_keys(tmp_path / "missing.yaml", {"control.law": "lq"})
    assert one.read_text() == TEXT


def test_a_directory_others_may_write_is_refused(tmp_path) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    (shared / "c.yaml").write_text(TEXT)
    os.chmod(shared, 0o777)
    with pytest.raises(ConfigWriteError, match="writable by group and others"):
        write_keys(shared / "c.yaml", {"control.law": "lq"})
    assert (shared / "c.yaml").read_text() == TEXT


def test_a_file_that_is_not_utf8_is_refused(tmp_path) -> None:
    path = tmp_path / "c.yaml"
    path.write_bytes(b"control:\n  law: \xff\n")
    with pytest.raises(ConfigWriteError, match="not UTF-8"):
        write_keys(path, {"control.law": "lq"})


@st.composite
def tuned(draw):
    """A law with values inside its tuning box (what ``tune --write`` writes)."""
    name = draw(st.sampled_from(sorted(n for n, k in laws.kinds().items() if k.space)))
    k = laws.kind(name)
    values = {
        key: float(f"{draw(st.floats(lo, hi, allow_nan=False)):.4g}")
        for key, (lo, hi, _log) in k.space.items()
    }
    return name, values


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(case=tuned())
def test_whatever_a_law_declares_is_written_and_runs_as_its_form(tmp_path, case) -> None:
    """``tune --write`` then ``regenctl run``: the law the file loads as is the law of the form."""
    name, values = case
    path = tmp_path / "sim.yaml"
    shutil.copy(SIM_YAML, path)
    k = laws.kind(name)
    write_keys(path, k.config_keys(values))
    cfg = load_config(path)
    assert cfg.control.law == name
    assert app.build_law(cfg) == app.build_law(cfg, k.spec(values))
    assert os.listdir(tmp_path) == ["sim.yaml"]


def test_the_writer_is_the_only_one() -> None:
    """design --write and tune --write both come here (no second editor in the tree)."""
    import regenctl.studies.design.configfile as design_file
    import regenctl.studies.tune as tune

    assert design_file.write_keys is configfile.write_keys
    assert not hasattr(tune, "set_yaml_key") and not hasattr(tune, "write_keys")
