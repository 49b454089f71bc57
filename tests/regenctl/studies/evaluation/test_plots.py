"""Smoke tests of the comparison plots: one PNG each, of the promised size, colours stable."""

from __future__ import annotations

import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from regenctl.studies.evaluation import plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
WIDTH_PX, HEIGHT_PX = (round(v * plots.DPI) for v in plots.FIGSIZE_IN)


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC
    assert head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def _runs() -> dict[str, dict[str, tuple[np.ndarray, ...]]]:
    t = np.arange(0, 20, 0.01)
    rng = np.random.default_rng(2)
    out: dict[str, dict[str, tuple[np.ndarray, ...]]] = {
        "acc": {},
        "tr": {},
        "re": {},
        "pw": {},
        "fd": {},
    }
    f = np.logspace(-0.3, 1, 80)
    for k, name in enumerate(("0 Ohm", "50 Ohm", "H-infinity")):
        acc = (1 + k) * np.sin(2 * np.pi * 1.5 * t) + 0.1 * rng.standard_normal(t.size)
        out["acc"][name] = (t, acc)
        out["tr"][name] = (f, 1 / np.abs(1 - (f / 1.6) ** 2 + 0.3j * (k + 1) * f / 1.6))
        out["re"][name] = (t, np.clip(25 + 25 * np.sin(t * (k + 1)), 0, 50))
        current = 0.5 * np.sin(2 * np.pi * 1.5 * t)
        out["pw"][name] = (t, current, current**2 * 20)
        h = 0.02 * np.sin(2 * np.pi * 1.5 * t)
        out["fd"][name] = (h, 3000 * h + 100 * (k + 1) * np.cos(2 * np.pi * 1.5 * t))
    return out


def test_every_plot_writes_one_png_of_the_promised_size(tmp_path: Path) -> None:
    runs = _runs()
    written = [
        plots.plot_acceleration(runs["acc"], tmp_path / "a" / "acc.png", "Sine 1.5 Hz"),
        plots.plot_acceleration(
            runs["acc"], tmp_path / "acc_zoom.png", "Sine 1.5 Hz", zoom=(2.0, 4.0)
        ),
        plots.plot_transmissibility(runs["tr"], tmp_path / "tr.png", "Random, 80 kg"),
        plots.plot_resistance(runs["re"], tmp_path / "re.png", "Random, 80 kg"),
        plots.plot_power(runs["pw"], tmp_path / "pw.png", "Random, 80 kg"),
        plots.plot_force_displacement(runs["fd"], tmp_path / "fd.png", "Sine 1.5 Hz"),
    ]
    for path in written:
        assert isinstance(path, Path) and path.is_file()
        assert path.stat().st_size > 10_000
        assert _png_size(path) == (WIDTH_PX, HEIGHT_PX)
    assert sorted(p.name for p in tmp_path.rglob("*.png")) == sorted(p.name for p in written)


def test_a_controller_keeps_its_colour_across_spellings_and_plots() -> None:
    assert plots.controller_color("0 Ohm") == plots.controller_color("fixed_0")
    assert plots.controller_color("H-infinity") == plots.controller_color("hinf")
    known = {plots.controller_color(n) for n in ("0 Ohm", "50 Ohm", "passive", "H-infinity")}
    assert len(known) == 4
    first = plots.controller_color("my new law")
    other = plots.controller_color("another law")
    assert first != other and first not in known
    assert plots.controller_color("My New Law") == first


def test_every_two_controller_colours_are_clearly_apart() -> None:
    from matplotlib.colors import to_rgb

    colours = [*plots._KNOWN_COLORS, plots.BEST_FIXED_COLOR, *plots._SPARE_COLORS]
    assert len(set(colours)) == len(colours)
    for i, a in enumerate(colours):
        for b in colours[i + 1 :]:
            assert np.linalg.norm(np.subtract(to_rgb(a), to_rgb(b))) > 0.25, (a, b)


@pytest.mark.parametrize("name", ["best 48.9 Ohm", "best 50.0 Ohm", "best-fixed", "Best fixed"])
def test_best_fixed_has_its_own_colour_and_a_dashed_line(name: str) -> None:
    style = plots.controller_style(name)
    assert style["color"] == plots.BEST_FIXED_COLOR == plots.controller_color(name)
    assert style["linestyle"] == "--"
    others = ("H-infinity", "0 Ohm", "50 Ohm", "skyhook", "passive", "floor", "my law")
    for other in others:
        assert plots.controller_color(other) != plots.BEST_FIXED_COLOR
        assert plots.controller_style(other)["linestyle"] == "-"
        assert plots.controller_style(other)["zorder"] < style["zorder"]


def test_every_plot_draws_each_controller_in_its_style(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # best-fixed = 50 Ohm gives identical traces: the dashed best-fixed line lies on top.
    runs = _runs()
    for kind in runs.values():
        kind["best 50.0 Ohm"] = kind["50 Ohm"]
    figures = []
    real_save = plots._save
    monkeypatch.setattr(
        plots, "_save", lambda fig, path: figures.append(fig) or real_save(fig, path)
    )
    plots.plot_acceleration(runs["acc"], tmp_path / "acc.png", "t")
    plots.plot_transmissibility(runs["tr"], tmp_path / "tr.png", "t")
    plots.plot_resistance(runs["re"], tmp_path / "re.png", "t")
    plots.plot_power(runs["pw"], tmp_path / "pw.png", "t")
    plots.plot_force_displacement(runs["fd"], tmp_path / "fd.png", "t")
    assert len(figures) == 5
    for fig in figures:
        ax = fig.axes[0]
        seen = set()
        for line in ax.get_lines():
            name = next((n for n in runs["acc"] if line.get_label().startswith(n)), None)
            if name is None:
                continue
            seen.add(name)
            style = plots.controller_style(name)
            assert line.get_color() == style["color"]
            assert line.get_linestyle() == style["linestyle"]
            assert line.get_zorder() == style["zorder"]
        assert seen == set(runs["acc"])


def test_empty_input_and_bad_zoom_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no transmissibility"):
        plots.plot_transmissibility({}, tmp_path / "x.png", "nothing")
    t = np.arange(10.0)
    with pytest.raises(ValueError, match="zoom window"):
        plots.plot_acceleration({"a": (t, t)}, tmp_path / "x.png", "bad", zoom=(3.0, 1.0))
    with pytest.raises(ValueError, match="equal length"):
        plots.plot_resistance({"a": (t, t[:5])}, tmp_path / "x.png", "bad")


def test_evaluation_metrics_import_neither_matplotlib_nor_the_daemon() -> None:
    code = (
        "import sys; import regenctl.studies.evaluation, regenctl.studies.evaluation.iso2631, "
        "regenctl.studies.evaluation.transmissibility, regenctl.studies.evaluation.plots; "
        "bad = [m for m in sys.modules if m.startswith('matplotlib') or "
        "(m.startswith('regenctl') and not m.startswith('regenctl.studies.evaluation') "
        "and m not in ('regenctl', 'regenctl.studies', 'regenctl.runtime', "
        "'regenctl.runtime.control', 'regenctl.runtime.control.weighting'))]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[4],
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
