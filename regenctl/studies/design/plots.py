"""Plots of ``regenctl identify --plots DIR`` (matplotlib, the optional extra ``regenctl[plots]``).

- ``fig07_resistance.png``, ``fig08_frequency.png``, ``fig09_amplitude.png``: measured (solid)
  against fitted (dashed, the integrated model of Eq. 1-10) force-displacement loops, grouped as
  the paper's Fig. 7 (resistances at one amplitude and frequency), Fig. 8 (frequencies) and
  Fig. 9 (amplitudes), over the cycles the fit used;
- ``fig12_stiffness.png``, ``fig13_damping.png``: k_eq and c_eq per test against Re, with the
  fitted Eq. 11-12 curves over 0-50 Ohm (the paper's Fig. 12-13);
- ``rheostat_step.png``: the measured angle against time and the fitted rate.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from regenctl.studies.design.identify import Report, TestResult
from regenctl.studies.design.records import ForceRecord, Record, StepRecord


def _groups(tests: list[TestResult]) -> dict[str, list[TestResult]]:
    """The Fig. 7 / 8 / 9 groups: tests sharing two of (Re, amplitude, frequency)."""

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
