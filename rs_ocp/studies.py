"""The paper's studies as functions: each runs what is missing, saves every Result beside its figure and
table (out/<variant>/seed<k>/), and redraws the figure from the saved Results, so a figure can be redrawn
without re-running and an interrupted study resumes where it stopped.

- ``samples``: RDDP with M in {1, 2, 4, 8, 16, 32} on a problem (default the cart-pole), success rate and
  true final cost over seeds (the paper's cart-pole figure).
- ``baselines``: Crocoddyl's DDP and FDDP next to our DDP and RDDP on the non-smooth problems.
- ``estimator``: first- vs zero-order estimator (success, cost, dynamics evaluations).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

import problems

from .result import Result, summarize
from .smoothing import Smoothing
from .solvers import solve


def _write_summary(out: Path, title: str, rows: list[dict], columns: list[tuple[str, str, str]]) -> list[str]:
    """summary.json (the rows) and summary.md (a table of ``columns``: (header, key, format)); returns the
    table's lines."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(rows, indent=1))
    lines = ["| " + " | ".join(h for h, _, _ in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(format(r[k], f) for _, k, f in columns) + " |" for r in rows]
    (out / "summary.md").write_text(f"# {title}\n\n" + "\n".join(lines) + "\n")
    return lines


def _run_or_load(directory: Path, run: Callable[[], Result]) -> Result:
    if (directory / "result.json").exists():
        return Result.load(directory)
    result = run()
    result.save(directory)
    return result


def samples_study(out: str | Path, problem_name: str = "cartpole-friction",
                  sample_counts: Sequence[int] = (1, 2, 4, 8, 16, 32), seeds: int = 10,
                  log: Callable[[str], None] = print) -> list[dict]:
    """RDDP (adaptive schedule, first-order estimator) for each M over ``seeds`` seeds. Writes
    out/M<m>/seed<k>/, summary.md, summary.json and samples.png (success rate and true final cost against M);
    returns one row per M."""
    out = Path(out)
    problem = problems.make(problem_name)
    rows = []
    for m in sample_counts:
        results = []
        for seed in range(seeds):
            res = _run_or_load(out / f"M{m}" / f"seed{seed}",
                               lambda: solve(problem, smoothing=Smoothing(samples=m), schedule="adaptive", seed=seed))
            results.append(res)
            log(f"  {problem_name} M={m:2d} seed={seed}: success={res.success!s:5s} cost={res.cost:.6g} "
                f"iterations={res.iterations} time={res.wall_time:.1f}s")
        costs = np.array([r.cost for r in results])
        rows.append(dict(samples=m, **summarize(results), q25_cost=float(np.quantile(costs, 0.25)),
                         q75_cost=float(np.quantile(costs, 0.75))))
    lines = _write_summary(out, f"Sample count study on {problem_name} ({seeds} seeds)", rows, [
        ("M", "samples", "d"), ("success", "success_rate", ".0%"), ("median cost", "median_cost", ".4g"),
        ("cost q25", "q25_cost", ".4g"), ("cost q75", "q75_cost", ".4g"),
        ("median iterations", "median_iterations", ".0f"), ("median dynamics evals", "median_dynamics_evals", ".3g"),
        ("median wall [s]", "median_wall_time", ".3g")])
    _plot_samples(rows, problem_name, out / "samples.png")
    log("\n".join(lines))
    return rows


def _plot_samples(rows: list[dict], problem_name: str, path: Path) -> None:
    from . import plotting

    plt = plotting.plt
    fig, (ax_s, ax_c) = plt.subplots(1, 2, figsize=(10, 3.8))
    ms = [r["samples"] for r in rows]
    ax_s.plot(ms, [r["success_rate"] for r in rows], "o-")
    ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_ylabel("success rate")
    med = np.array([r["median_cost"] for r in rows])
    lo, hi = med - np.array([r["q25_cost"] for r in rows]), np.array([r["q75_cost"] for r in rows]) - med
    ax_c.errorbar(ms, med, yerr=[lo, hi], fmt="o-", capsize=3)
    ax_c.set_yscale("log")
    ax_c.set_ylabel("true final cost (median, IQR)")
    for ax in (ax_s, ax_c):
        ax.set_xscale("log", base=2)
        ax.set_xticks(ms, [str(m) for m in ms])
        ax.set_xlabel("samples M")
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"{problem_name}: RDDP, adaptive noise, {rows[0]['seeds']} seeds per M")
    fig.tight_layout()
    plotting.close(plotting._save(fig, path))


NON_SMOOTH = ("pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift", "cube-slide")


def baselines_study(out: str | Path, problem_names: Sequence[str] = NON_SMOOTH, seeds: int = 3,
                    log: Callable[[str], None] = print) -> list[dict]:
    """Crocoddyl's SolverDDP and SolverFDDP (unsmoothed, through the action-model adapter) next to our
    classical DDP and RDDP (adaptive, ``seeds`` seeds) on each problem, all from zero controls. Writes
    out/<problem>/<variant>/seed<k>/, summary.md and summary.json."""
    from .baselines import solve_crocoddyl

    out = Path(out)
    rows = []
    for name in problem_names:
        problem = problems.make(name)
        variants = [("crocoddyl-ddp", 1, lambda s: solve_crocoddyl(problem, "ddp")),
                    ("crocoddyl-fddp", 1, lambda s: solve_crocoddyl(problem, "fddp")),
                    ("ddp", 1, lambda s: solve(problem)),
                    ("rddp-adaptive", seeds, lambda s: solve(problem, smoothing=Smoothing(problem.defaults.samples),
                                                             seed=s))]
        for variant, n, run in variants:
            results = [_run_or_load(out / name / variant / f"seed{s}", lambda s=s: run(s)) for s in range(n)]
            row = dict(problem=name, variant=variant, **summarize(results))
            rows.append(row)
            log(f"  {name:26s} {variant:15s} success={row['success_rate']:.0%} cost={row['median_cost']:.4g} "
                f"iterations={row['median_iterations']:.0f}")
    _write_summary(out, "Crocoddyl DDP / FDDP baselines", rows, [
        ("problem", "problem", "s"), ("solver", "variant", "s"), ("seeds", "seeds", "d"),
        ("success", "success_rate", ".0%"), ("median true cost", "median_cost", ".4g"),
        ("median iterations", "median_iterations", ".0f"), ("median wall [s]", "median_wall_time", ".3g")])
    return rows


def estimator_study(out: str | Path, problem_names: Sequence[str] = ("pendulum",) + NON_SMOOTH, seeds: int = 3,
                    log: Callable[[str], None] = print) -> list[dict]:
    """RDDP (adaptive, the problem's default M) with the first-order and with the zero-order estimator on each
    problem over ``seeds`` seeds: success, true final cost, dynamics and Jacobian evaluations. Writes
    out/<problem>/<estimator>/seed<k>/, summary.md and summary.json."""
    out = Path(out)
    rows = []
    for name in problem_names:
        problem = problems.make(name)
        for estimator in ("first-order", "zero-order"):
            smoothing = Smoothing(problem.defaults.samples, estimator)
            results = [_run_or_load(out / name / estimator / f"seed{s}",
                                    lambda s=s: solve(problem, smoothing=smoothing, seed=s)) for s in range(seeds)]
            row = dict(problem=name, estimator=estimator, **summarize(results))
            rows.append(row)
            log(f"  {name:26s} {estimator:12s} success={row['success_rate']:.0%} cost={row['median_cost']:.4g} "
                f"evals={row['median_dynamics_evals']:.3g}")
    _write_summary(out, "First- vs zero-order estimator", rows, [
        ("problem", "problem", "s"), ("estimator", "estimator", "s"), ("seeds", "seeds", "d"),
        ("success", "success_rate", ".0%"), ("median true cost", "median_cost", ".4g"),
        ("median iterations", "median_iterations", ".0f"), ("median dynamics evals", "median_dynamics_evals", ".3g"),
        ("median Jacobian evals", "median_jacobian_evals", ".3g"), ("median wall [s]", "median_wall_time", ".3g")])
    return rows


STUDIES = {"samples": samples_study, "baselines": baselines_study, "estimator": estimator_study}
