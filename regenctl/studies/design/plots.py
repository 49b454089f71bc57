"""Plots of ``regenctl identify --plots DIR`` (matplotlib, the optional extra ``regenctl[plots]``).

- ``fig07_resistance.png``, ``fig08_frequency.png``, ``fig09_amplitude.png``: measured (solid)
  against fitted (dashed, the integrated model of Eq. 1-10) force-displacement loops, grouped as
  the paper's Fig. 7 (resistances at one amplitude and frequency), Fig. 8 (frequencies) and
  Fig. 9 (amplitudes), over the cycles the fit used;
- ``fig12_stiffness.png``, ``fig13_damping.png``: k_eq and c_eq per test against Re, with the
  fitted Eq. 11-12 curves over 0-50 Ohm (the paper's Fig. 12-13);
- ``rheostat_step.png``: the measured angle against time and the fitted rate;
- ``friction_small_strokes.png``: one panel per test with a stroke under 10 mm (where the
  friction's pre-sliding shows), the measured loop against the fit of every friction model
  (the selected one dashed); ``friction_loops.png``: the friction part of each of those loops
  (measured force less the fitted model's spring, generator, rotor and bias), against h / A, the
  shape that tells Coulomb (a rectangle), Dahl (rounded corners over a few x_ps) and LuGre
  apart.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from regenctl.studies.design.identify import Report, TestResult
from regenctl.studies.design.records import ForceRecord, Record, StepRecord

#: Strokes below this are the small-stroke (pre-sliding) tests, plotted apart, m.
SMALL_STROKE_M = 0.01


def _groups(tests: list[TestResult]) -> dict[str, list[TestResult]]:
    """The Fig. 7 / 8 / 9 groups: tests sharing two of (Re, amplitude, frequency), among the
    paper's strokes (10 mm and more; the small strokes have their own figure)."""
    tests = [t for t in tests if t.amplitude_m >= SMALL_STROKE_M * 0.999]

    def key(r: TestResult, which: str) -> tuple[float, float]:
        a, f, re = round(r.amplitude_m, 4), round(r.freq_hz, 2), round(r.re_ohm, 3)
        return {"resistance": (a, f), "frequency": (re, a), "amplitude": (re, f)}[which]

    out: dict[str, list[TestResult]] = {}
    for which in ("resistance", "frequency", "amplitude"):
        buckets: dict[tuple[float, float], list[TestResult]] = {}
        for r in tests:
            buckets.setdefault(key(r, which), []).append(r)
        best = max(buckets.values(), key=len, default=[])
        if len(best) >= 2:
            out[which] = best
    return out


def write_identify_plots(report: Report, records: list[Record], directory: str) -> list[Path]:
    """Write the PNGs into ``directory`` (created); return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(directory, exist_ok=True)
    out_dir = Path(directory)
    by_name = {r.name: r for r in records if isinstance(r, ForceRecord)}
    files: list[Path] = []
    titles = {
        "resistance": ("fig07_resistance.png", "Fig. 7: resistance", "Re {re:g} Ohm"),
        "frequency": ("fig08_frequency.png", "Fig. 8: frequency", "{f:g} Hz"),
        "amplitude": ("fig09_amplitude.png", "Fig. 9: amplitude", "{a:g} mm"),
    }
    fitted = report.integrated.fitted if report.integrated else {}
    for which, group in _groups(report.tests).items():
        name, title, label = titles[which]
        fig, ax = plt.subplots(figsize=(7, 5))
        for j, t in enumerate(sorted(group, key=lambda r: (r.re_ohm, r.freq_hz, r.amplitude_m))):
            rec = by_name[t.name]
            colour = f"C{j % 10}"
            mask = rec.t >= t.t0_s
            text = label.format(re=t.re_ohm, f=round(t.freq_hz, 2), a=round(t.amplitude_m * 1e3, 1))
            ax.plot(
                rec.h[mask] * 1e3,
                rec.force[mask],
                color=colour,
                lw=1.0,
                alpha=0.55,
                label=text,
            )
            if t.name in fitted:
                m, f_model = fitted[t.name]
                ax.plot(
                    rec.h[m] * 1e3,
                    f_model[m],
                    color="k",
                    lw=0.8,
                    ls="--",
                    zorder=3,
                    label="integrated model" if j == 0 else None,
                )
        first = group[0]
        ax.set_title(
            f"{title} (measured colour, integrated model black dashed); "
            + {
                "resistance": f"{first.amplitude_m * 1e3:.3g} mm, {first.freq_hz:.3g} Hz",
                "frequency": f"Re {first.re_ohm:g} Ohm, {first.amplitude_m * 1e3:.3g} mm",
                "amplitude": f"Re {first.re_ohm:g} Ohm, {first.freq_hz:.3g} Hz",
            }[which],
            fontsize=9,
        )
        ax.set_xlabel("deflection h (mm)")
        ax.set_ylabel("force F (N)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    if report.table2:
        t2 = report.table2
        grid = np.linspace(0.0, 50.0, 201)
        same = [
            t
            for t in report.tests
            if round(t.amplitude_m, 4) == t2.amplitude_m and round(t.freq_hz, 2) == t2.freq_hz
        ]
        for name, attr, curve, unit, fig_no in (
            ("fig12_stiffness.png", "k_eq", t2.stiffness, "N/m", 12),
            ("fig13_damping.png", "c_eq", t2.damping, "N s/m", 13),
        ):
            fig, ax = plt.subplots(figsize=(6, 4))
            ax.plot([t.re_ohm for t in same], [getattr(t, attr) for t in same], "ko", label="tests")
            ax.plot(grid, curve(grid), "C3-", label="Eq. 11-12 fit")
            ax.set_xlabel("external resistance Re (Ohm)")
            ax.set_ylabel(f"{'stiffness' if attr == 'k_eq' else 'damping'} ({unit})")
            ax.set_title(
                f"Fig. {fig_no}: {t2.amplitude_m * 1e3:.3g} mm, {t2.freq_hz:.3g} Hz", fontsize=9
            )
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
            path = out_dir / name
            fig.tight_layout()
            fig.savefig(path, dpi=110)
            plt.close(fig)
            files.append(path)
    files += _small_stroke_plots(report, by_name, out_dir, plt)
    steps = [r for r in records if isinstance(r, StepRecord)]
    for rec, rate in zip(steps, report.rates, strict=True):
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(rec.t, rec.command_deg, "k:", label="command")
        ax.plot(rec.t, rec.angle_deg, "C0-", label="measured")
        for s in rate.steps:
            t0 = s.t_command_s + s.dead_time_s
            dur = abs(s.to_deg - s.from_deg) / s.rate_deg_s
            ax.plot([t0, t0 + dur], [s.from_deg, s.to_deg], "C3--", lw=1.2)
        ax.set_title(f"rheostat step test: {rate.rate_deg_s:.1f} deg/s (fit dashed)", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("angle (deg)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
        path = out_dir / f"{rec.name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)
    return files


def _small_stroke_plots(report: Report, by_name: dict, out_dir: Path, plt: Any) -> list[Path]:
    """``friction_small_strokes.png`` and ``friction_loops.png`` (see the module docstring)."""
    small = sorted(
        (t for t in report.tests if t.amplitude_m < SMALL_STROKE_M * 0.999 and t.name in by_name),
        key=lambda t: (t.freq_hz, t.amplitude_m),
    )
    if not small or not report.friction_fits:
        return []
    files: list[Path] = []
    cols = min(3, len(small))
    rows = -(-len(small) // cols)
    styles = {"coulomb": ("C3", ":"), "dahl": ("k", "-."), "lugre": ("C2", "--")}
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, t in zip(axes.flat, small, strict=False):
        rec = by_name[t.name]
        mask = rec.t >= t.t0_s
        ax.plot(rec.h[mask] * 1e3, rec.force[mask], color="C0", lw=1.0, alpha=0.6, label="measured")
        for m, fit in report.friction_fits.items():
            if t.name not in fit.fitted:
                continue
            fm, f_model = fit.fitted[t.name]
            colour, ls = styles.get(m, ("C1", "--"))
            ax.plot(
                rec.h[fm] * 1e3,
                f_model[fm],
                color=colour,
                ls="--" if fit.selected else ls,
                lw=1.2 if fit.selected else 0.8,
                label=f"{m}{' (selected)' if fit.selected else ''}",
            )
        ax.set_title(
            f"{t.amplitude_m * 1e3:.2g} mm, {t.freq_hz:.2g} Hz, Re {t.re_ohm:g} Ohm", fontsize=9
        )
        ax.set_xlabel("deflection h (mm)", fontsize=8)
        ax.set_ylabel("force F (N)", fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(small) :]:
        ax.set_visible(False)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("small strokes: measured loops and each friction model's fit", fontsize=10)
    fig.tight_layout()
    path = out_dir / "friction_small_strokes.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    # the friction part of each loop: the measured force less the selected fit's other terms
    fit = report.integrated
    if fit is None or not all(t.name in fit.fitted for t in small):
        return files
    fig, ax = plt.subplots(figsize=(7, 5))
    f0 = fit.values["f0_n"]
    for j, t in enumerate(small):
        rec = by_name[t.name]
        fm, f_model = fit.fitted[t.name]
        fr_fit = fit.friction_force[t.name]
        measured = rec.force[fm] - (f_model[fm] - fr_fit[fm])
        x = (rec.h[fm] - t.offset_m) / t.amplitude_m
        colour = f"C{j % 10}"
        ax.plot(x, measured / f0, color=colour, lw=0.8, alpha=0.5)
        ax.plot(
            x,
            fr_fit[fm] / f0,
            color=colour,
            lw=1.2,
            ls="--",
            label=f"{t.amplitude_m * 1e3:.2g} mm, {t.freq_hz:.2g} Hz",
        )
    ax.set_xlabel("h / A")
    ax.set_ylabel("friction force / f0")
    ax.set_title(
        f"friction part of the small-stroke loops: measured (thin), {fit.friction} fit (dashed)",
        fontsize=9,
    )
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out_dir / "friction_loops.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    return files
