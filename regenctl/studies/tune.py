"""``regenctl tune``: search a law's parameters for the best ride comfort, on many cores.

The objective is the mean of the seat's ISO 2631-1 Wk a_w (``--metric fw_rms``, default) or VDV
(``--metric vdv``) over the chosen scenarios (each a :func:`hal.sim.excitation.parse_scenario`
string), subject to a bound on the largest deflection and on the end-stop hits in every
scenario; a candidate that breaks a bound is infeasible and never chosen.

Search (deterministic for a given ``--search-seed``): a scrambled Sobol batch over the
parameter box (log-scaled where the range spans decades), then ``rounds`` batches in a box
half as wide around the best so far. Every candidate x scenario is one simulation
(:func:`regenctl.studies.evaluation.compare.simulate_run`), a pure function of its inputs: the road
and the sensor noise are seeded, so a simulation gives the same figures on any worker.

Executors (:class:`Executor`): local processes (``concurrent.futures.ProcessPoolExecutor``, all
cores by default) or a Dask distributed cluster (``--scheduler ADDR``; the ``distributed``
package). Results come back in submission order whichever ran them, so the same search gives
the same best, seed for seed.

The laws, their boxes, keys, forms and config keys are the law registry's
(:mod:`regenctl.runtime.control.laws`: each law declares them in its own module). ``--write
FILE`` stores the best law in a config file: ``control.law`` and the law's keys
(:func:`config_keys_for`: ``control.lq.*``, ``control.gains``, ...), through the one config
writer (:func:`regenctl.studies.configfile.write_keys`: comments and layout kept, atomic).

``--tradeoff`` sweeps the LQ law's energy knob (lambda in [0, 1]) instead and prints (and with
``--plot PNG`` draws) a_w against the mean harvested power.

This module is the computation; the command line is :mod:`regenctl.cli.tune`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

Progress = Callable[[int, int, Any], None] | None


def _kind(law: str) -> Any:
    """The registry's declaration of ``law`` (:mod:`regenctl.runtime.control.laws`): its
    tuning box, its keys, its command-line form and config keys."""
    from regenctl.runtime.control import laws

    k = laws.kinds().get(law)
    if k is None or not k.space:
        raise ValueError(f"unknown law {law!r}; expected one of {sorted(spaces())}")
    return k


def spaces() -> dict[str, dict[str, tuple[float, float, bool]]]:
    """The laws ``tune`` knows, with their default boxes: spec key -> (lo, hi, log scale), as
    each law declares them."""
    from regenctl.runtime.control import laws

    return {name: dict(k.space) for name, k in laws.kinds().items() if k.space}


def law_keys(law: str) -> tuple[str, ...]:
    """Every key ``tune`` may search or hold (``--set``) for ``law``."""
    return _kind(law).tunable


def law_spec(law: str, values: dict[str, float]) -> str:
    """The :func:`regenctl.runtime.control.laws.parse_controller` form of ``law`` with
    ``values`` (whole-number keys rounded)."""
    return _kind(law).spec(values)


def config_keys_for(law: str, values: dict[str, float]) -> dict[str, Any]:
    """The config keys that select ``law`` with ``values`` (for ``--write``): ``control.law``
    and the keys the values stand for, as the law declares them."""
    return _kind(law).config_keys(values)


def config_values(cfg: Any, law: str) -> dict[str, float]:
    """``law``'s spec values as ``cfg`` sets them (the ``--tradeoff`` base)."""
    k = _kind(law)
    return dict(k.values(k.params_of(cfg.control)))


@dataclass(frozen=True)
class Job:
    """One simulation: a config, a floor motion and a law, evaluated after ``settle_s``."""

    cfg: Any
    excitation: Any
    spec: str
    duration_s: float
    settle_s: float


def run_job(job: Job) -> dict[str, float]:
    """Simulate ``job`` and return its figures (a pure function: same job, same figures)."""
    from regenctl.studies.evaluation import compare

    r = compare.simulate_run(
        job.cfg,
        job.excitation,
        job.spec,
        job.spec,
        job.duration_s,
        job.settle_s,
        keep_traces=False,
    )
    m = r.metrics
    keys = ("fw_rms", "vdv", "max_deflection_m", "end_stop_hits", "power_rms_w", "energy_j")
    out = {k: float(m[k]) for k in keys}
    out["mean_power_w"] = out["energy_j"] / job.duration_s
    return out


class Executor:
    """Runs a function over items, results in submission order; reports each completion."""

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress = None
    ) -> list:
        raise NotImplementedError

    def close(self) -> None:
        """Release workers."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalExecutor(Executor):
    """Local worker processes (``workers`` default: every core; 1 runs in this process)."""

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        self._pool: Any = None

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress = None
    ) -> list:
        items = list(items)
        out: list[Any] = [None] * len(items)
        if self.workers <= 1:
            for i, item in enumerate(items):
                out[i] = fn(item)
                if progress:
                    progress(i + 1, len(items), out[i])
            return out
        from concurrent.futures import ProcessPoolExecutor, as_completed

        if self._pool is None:
            self._pool = ProcessPoolExecutor(self.workers)
        futures = {self._pool.submit(fn, item): i for i, item in enumerate(items)}
        for done, fut in enumerate(as_completed(futures), 1):
            out[futures[fut]] = fut.result()
            if progress:
                progress(done, len(items), out[futures[fut]])
        return out

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None


class DaskExecutor(Executor):
    """A Dask distributed cluster: ``address`` of its scheduler, or a ``distributed.Client``."""

    def __init__(self, address: Any) -> None:
        from distributed import Client

        self._own = not isinstance(address, Client)
        self.client = Client(address) if self._own else address

    def map(
        self, fn: Callable[[Any], Any], items: Sequence[Any], progress: Progress = None
    ) -> list:
        from distributed import as_completed

        items = list(items)
        # pure=False: every item is its own task even when two are equal
        futures = [self.client.submit(fn, item, pure=False) for item in items]
        index = {f.key: i for i, f in enumerate(futures)}
        out: list[Any] = [None] * len(items)
        for done, fut in enumerate(as_completed(futures), 1):
            out[index[fut.key]] = fut.result()
            if progress:
                progress(done, len(items), out[index[fut.key]])
        return out

    def close(self) -> None:
        if self._own:
            self.client.close()


def make_executor(scheduler: str | None = None, workers: int | None = None) -> Executor:
    """Dask when a scheduler address is given, else local processes."""
    return DaskExecutor(scheduler) if scheduler else LocalExecutor(workers)


@dataclass
class Candidate:
    """One parameter set and its figures over the scenarios."""

    values: dict[str, float]
    spec: str
    per_scenario: list[dict[str, float]] = field(default_factory=list)
    objective: float = math.inf
    feasible: bool = False

    def line(self, metric: str) -> str:
        worst_h = max(r["max_deflection_m"] for r in self.per_scenario)
        hits = sum(int(r["end_stop_hits"]) for r in self.per_scenario)
        power = sum(r["mean_power_w"] for r in self.per_scenario) / len(self.per_scenario)
        tag = "" if self.feasible else "  (infeasible)"
        return (
            f"{self.spec}: mean {metric} {self.objective:.4f}, max deflection "
            f"{1000 * worst_h:.1f} mm, end-stop hits {hits}, mean power {power:.2f} W{tag}"
        )


@dataclass
class TuneResult:
    """Every candidate tried (in order) and the best feasible one (None if none was)."""

    law: str
    metric: str
    candidates: list[Candidate]
    best: Candidate | None


def _sobol(n: int, dims: int, seed: int) -> Any:
    from scipy.stats import qmc

    m = max(1, math.ceil(math.log2(max(n, 1))))
    pts = qmc.Sobol(d=dims, scramble=True, seed=seed).random_base2(m)
    return pts[:n]


def _scale(u: float, lo: float, hi: float, log: bool) -> float:
    if log:
        return math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
    return lo + u * (hi - lo)


def _unscale(x: float, lo: float, hi: float, log: bool) -> float:
    if hi == lo:
        return 0.5
    if log:
        return (math.log(x) - math.log(lo)) / (math.log(hi) - math.log(lo))
    return (x - lo) / (hi - lo)


def tune(
    cfg: Any,
    scenarios: Sequence[Any],
    law: str = "lq",
    space: dict[str, tuple[float, float, bool]] | None = None,
    fixed: dict[str, float] | None = None,
    metric: str = "fw_rms",
    max_deflection_m: float = 0.055,
    max_hits: int = 0,
    duration_s: float = 60.0,
    settle_s: float = 5.0,
    initial: int = 16,
    rounds: int = 2,
    per_round: int = 8,
    search_seed: int = 0,
    executor: Executor | None = None,
    progress: Callable[[str], None] | None = None,
) -> TuneResult:
    """Search ``law``'s parameters (module docstring). ``scenarios``: ExcitationParams.

    Raises:
        ValueError: an unknown law, metric or key, or an empty box.
    """
    kind = _kind(law)
    if metric not in ("fw_rms", "vdv"):
        raise ValueError(f"metric must be fw_rms or vdv, got {metric!r}")
    fixed = dict(fixed or {})
    box = dict(kind.space if space is None else space)
    for k in list(box) + list(fixed):
        if k not in kind.tunable:
            raise ValueError(f"{law} has no parameter {k!r}; it has {list(kind.tunable)}")
    for k in fixed:
        box.pop(k, None)
    for k, (lo, hi, log) in box.items():
        if not lo <= hi or (log and lo <= 0):
            raise ValueError(f"bad range for {k}: [{lo}, {hi}]{' log' if log else ''}")
    if not scenarios:
        raise ValueError("no scenarios")
    keys = list(box)
    ex = executor or LocalExecutor()
    candidates: list[Candidate] = []

    def evaluate(points: Iterable[dict[str, float]], stage: str) -> None:
        batch = [
            Candidate(values={**p, **fixed}, spec=law_spec(law, {**p, **fixed})) for p in points
        ]
        jobs = [Job(cfg, exc, c.spec, duration_s, settle_s) for c in batch for exc in scenarios]

        def said(done: int, total: int, _r: Any) -> None:
            if progress:
                progress(f"[{stage}] {done}/{total} simulations")

        results = ex.map(run_job, jobs, said)
        ns = len(scenarios)
        for i, c in enumerate(batch):
            c.per_scenario = results[i * ns : (i + 1) * ns]
            c.objective = sum(r[metric] for r in c.per_scenario) / ns
            c.feasible = all(
                r["max_deflection_m"] <= max_deflection_m and r["end_stop_hits"] <= max_hits
                for r in c.per_scenario
            )
            candidates.append(c)
            if progress:
                progress(f"[{stage}] {c.line(metric)}")

    def best() -> Candidate | None:
        ok = [c for c in candidates if c.feasible]
        return min(ok, key=lambda c: c.objective) if ok else None

    if not keys:
        evaluate([{}], "fixed")
        return TuneResult(law, metric, candidates, best())
    centre = [0.5] * len(keys)
    width = 1.0
    for r in range(rounds + 1):
        n = initial if r == 0 else per_round
        pts = _sobol(n, len(keys), search_seed + r)
        points = []
        for row in pts:
            p = {}
            for j, k in enumerate(keys):
                lo, hi, log = box[k]
                u = min(max(centre[j] + (row[j] - 0.5) * width, 0.0), 1.0)
                x = float(f"{_scale(u, lo, hi, log):.4g}")
                p[k] = round(x) if kind.is_integer(k) else x
            points.append(p)
        evaluate(points, f"round {r}")
        b = best()
        if b is None:
            break
        centre = [_unscale(b.values[k], *box[k]) for k in keys]
        width *= 0.5
    return TuneResult(law, metric, candidates, best())


def tradeoff(
    cfg: Any,
    scenarios: Sequence[Any],
    base: dict[str, float],
    energies: Sequence[float],
    duration_s: float = 60.0,
    settle_s: float = 5.0,
    executor: Executor | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[tuple[float, float, float]]:
    """(lambda, mean a_w, mean harvested power W) of the LQ law for each energy blend."""
    ex = executor or LocalExecutor()
    specs = [law_spec("lq", {**base, "energy": float(e)}) for e in energies]
    jobs = [Job(cfg, exc, s, duration_s, settle_s) for s in specs for exc in scenarios]

    def said(done: int, total: int, _r: Any) -> None:
        if progress:
            progress(f"[tradeoff] {done}/{total} simulations")

    res = ex.map(run_job, jobs, said)
    ns = len(scenarios)
    out = []
    for i, e in enumerate(energies):
        rs = res[i * ns : (i + 1) * ns]
        out.append(
            (
                float(e),
                sum(r["fw_rms"] for r in rs) / ns,
                sum(r["mean_power_w"] for r in rs) / ns,
            )
        )
    return out


def plot_tradeoff(points: Sequence[tuple[float, float, float]], path: str, title: str) -> None:
    """PNG of a_w against mean harvested power, each point labelled with its lambda."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    p = [x[2] for x in points]
    a = [x[1] for x in points]
    ax.plot(p, a, "o-", color="tab:blue")
    for lam, aw, pw in points:
        ax.annotate(f"{lam:g}", (pw, aw), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("mean harvested power (W)")
    ax.set_ylabel("seat a_w, Wk (m/s^2)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
