"""Multi-run jobs: ``compare`` (one problem, classical vs fixed vs adaptive noise) and the paper's studies.

Every run is saved as a Result under runs/<problem>/<variant>/seed<k>/ and, in the studies, loaded instead of
re-solved when it is already there: an interrupted study resumes where it stopped, a figure is redrawn from
the saved Results, and studies that need the same run (the adaptive RDDP with the problem's default M is in
the schedule, estimator and baselines studies) solve it once. A study called NAME writes NAME/summary.md,
NAME/summary.json and its figure next to runs/. Each job submits all its runs (every problem's) at once to
rs_ocp.runs.execute_runs, which runs them in this process, on ``workers`` local processes or on a Dask cluster
(``executor``); the tables are built from the saved Results afterwards, so they do not depend on which.

- ``samples``: RDDP with M in {1, 2, 4, 8, 16, 32} on a problem (default the cart-pole), success rate and
  true final cost over seeds (the paper's cart-pole figure).
- ``schedule``: no smoothing vs fixed vs adaptive noise on every non-smooth problem, true cost and
  ||Q_u||_inf against iterations (the paper's figure of cube / double pendulum / cart-pole).
- ``estimator``: first- vs zero-order estimator (success, cost, dynamics evaluations).
- ``baselines``: Crocoddyl's DDP and FDDP next to our DDP and RDDP on the non-smooth problems.
- ``sample-count``: RDDP with fixed M in {1, 4, 8, 16} against the variance-driven M (from the problem's M up to
  ``max_samples``, Smoothing.max_samples) on each problem: success, true cost, dynamics evaluations,
  iterations.

``seeds`` is a count K (seeds 0..K-1) or the seeds themselves (a range or a list: held-out seeds such as
range(10, 20), on which nothing was tuned).

Variant names: ``ddp-none`` (classical), ``ddp-fixed``, ``ddp-adaptive`` (the problem's default M, first-order
estimator), ``ddp-adaptive-M<m>`` (another M), ``ddp-adaptive-M<m>-<max>`` (a variance-driven M),
``ddp-adaptive-zero-order``, ``crocoddyl-ddp``, ``crocoddyl-fddp``; with ``ipopt`` in place of ``ddp`` for the
other backend.
"""

from __future__ import annotations

import json
import math
from concurrent.futures import Executor
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

import problems

from .result import Result, finite_or_null, summarize, write_text_atomic
from .runs import Run, execute_runs, owned_folder
from .solvers import SCHEDULES

NON_SMOOTH = ("pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift", "cube-slide")

Grouped = dict[str, dict[str, list[Result]]]   # problem -> variant -> Results in seed order
Seeds = int | Sequence[int]


def seed_list(seeds: Seeds) -> list[int]:
    """The seeds of a job: a count K gives 0..K-1; a sequence gives itself (distinct integers >= 0)."""
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1, got {seeds}")
        return list(range(int(seeds)))
    values = list(seeds)
    if not values or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0 for v in values) \
            or len(set(values)) != len(values):
        raise ValueError(f"seeds must be a count or distinct integers >= 0, got {seeds!r}")
    return [int(v) for v in values]


def variant_key(method: str, schedule: str, samples: int, default_samples: int,
                estimator: str = "first-order", max_samples: int | None = None, starts: int = 1) -> str:
    """The folder name of a variant (see the module docstring)."""
    key = f"{method}-{schedule}"
    if schedule != "none" and (samples != default_samples or max_samples is not None):
        key += f"-M{samples}" + (f"-{max_samples}" if max_samples is not None else "")
    if schedule != "none" and estimator != "first-order":
        key += f"-{estimator}"
    if starts > 1:
        key += f"-starts{starts}"
    return key


def _execute(root: Path, runs: list[Run], by_problem: bool, log, workers: int, executor,
             resume: bool = True, overwrite: bool = False) -> Grouped:
    """execute_runs on ``runs``, each in root/[<problem>/]<variant>/seed<k>/, with root owned by this job
    (runs.owned_folder: one job at a time, and no runs of other parameters unless ``overwrite``); the
    Results grouped."""
    jobs = [(run, (root / run.make_problem().name if by_problem else root) / run.variant / f"seed{run.seed}")
            for run in runs]
    grouped: Grouped = {}
    with owned_folder(root, {run.problem: dict(run.params) for run in runs}, overwrite):
        results = execute_runs(jobs, resume=resume, workers=workers, executor=executor, log=log)
    for run, result in zip(runs, results):
        grouped.setdefault(run.problem, {}).setdefault(run.variant, []).append(result)
    return grouped


def _schedule_runs(name: str, params: dict | None, methods: Sequence[str], schedules: Sequence[str], seeds: Seeds,
                   samples: int | None = None, max_samples: int | None = None, starts: int = 1) -> list[Run]:
    """For each method and schedule, its runs: one for the classical solver (deterministic, seed 0), one per
    seed for the smoothed ones, with M = ``samples`` (default: the problem's for that method),
    ``max_samples`` and ``starts`` (each smoothed run a multi-start of that many)."""
    defaults = Run.of(name, "", 0, params).make_problem().defaults
    runs = []
    for method in methods:
        default = defaults.for_method(method).samples
        m = samples if samples is not None else default
        runs += [Run.of(name, variant_key(method, kind, m, default, max_samples=max_samples,
                                          starts=1 if kind == "none" else starts), seed, params,
                        method=method, schedule=kind, samples=m, max_samples=max_samples,
                        starts=1 if kind == "none" else starts)
                 for kind in schedules for seed in ([0] if kind == "none" else seed_list(seeds))]
    return runs


def compare(problem_name: str, out: str | Path, seeds: Seeds, samples: int | None = None, methods=("ddp",),
            params: dict | None = None, log: Callable[[str], None] | None = None,
            variants: Sequence[str] = SCHEDULES, resume: bool = False, workers: int = 1,
            executor: Executor | None = None, overwrite: bool = False, starts: int = 1) -> list[dict]:
    """For each method: the classical solver vs smoothing with fixed and with adaptive noise, all from the
    problem's initial guess under its default schedules, the smoothed variants over ``seeds`` seeds (each a
    multi-start of ``starts`` solves).

    Writes every Result under out/<variant>/seed<k>/, summary.md, summary.json, convergence.png and
    convergence_time.png (seed 0 of each variant: true cost and ||Q_u|| against iterations and against wall
    time) and trajectories.png; returns the summary rows. ``resume`` loads the Results already saved there
    instead of solving again. ``workers`` / ``executor``: where the runs execute (rs_ocp.runs.execute_runs);
    ``log``: the progress lines' destination (default stdout). The folder is owned by the job
    (rs_ocp.runs.owned_folder): a folder in use by another job, or holding runs of the problem made with other
    parameters, is refused (the latter unless ``overwrite``)."""
    from . import plotting

    out = Path(out)
    runs = _schedule_runs(problem_name, params, methods, variants, seeds, samples, starts=starts)
    problem = runs[0].make_problem()
    grouped = _execute(out, runs, False, log, workers, executor, resume, overwrite)[runs[0].problem]
    rows = []
    for results in grouped.values():
        rows.append(dict(variant=plotting.label_of(results[0]), smoothing=results[0].smoothing, **summarize(results),
                         first_qu_inf=results[0].history[0].qu_inf if results[0].history else float("nan")))
        if problem.constraints:   # on the true rollouts: what a constrained problem's success also asks
            rows[-1]["median_violation"] = float(np.median([r.max_violation for r in results]))
    headers = list(rows[0])
    table = format_table(headers, [[row[h] for h in headers] for row in rows])
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "summary.md", f"# {problem.name}: success = {problem.success_description}\n\n"
                                    f"```\n{table}\n```\n")
    write_text_atomic(out / "summary.json", json.dumps(finite_or_null(rows), indent=1))
    first = [results[0] for results in grouped.values()]
    first_seed = seed_list(seeds)[0]
    plotting.close(
        plotting.convergence(first, path=out / "convergence.png", title=f"{problem_name} (seed {first_seed})"),
        plotting.convergence(first, path=out / "convergence_time.png", x_axis="time",
                             title=f"{problem_name} (seed {first_seed})"),
        plotting.trajectories(first, problem.dt, path=out / "trajectories.png", state_names=problem.state_names,
                              control_names=problem.control_names))
    (log or print)(table)
    return rows


def format_table(headers: list[str], rows: list[list]) -> str:
    """A plain-text table with right-aligned columns."""
    def cell(v):
        if isinstance(v, float):
            return f"{v:.6g}"
        return str(v)

    cells = [[cell(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in cells]
    return "\n".join(lines)


def _known(problem_names: Sequence[str]) -> Sequence[str]:
    """The names, after checking that each is a registered problem (before any run starts)."""
    for name in problem_names:
        problems.describe(name)
    return problem_names


def _write_summary(out: Path, title: str, rows: list[dict], columns: list[tuple[str, str, str]]) -> list[str]:
    """summary.json (the rows) and summary.md (a table of ``columns``: (header, key, format)); returns the
    table's lines."""
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "summary.json", json.dumps(finite_or_null(rows), indent=1))
    lines = ["| " + " | ".join(h for h, _, _ in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(format(r[k], f) for _, k, f in columns) + " |" for r in rows]
    write_text_atomic(out / "summary.md", f"# {title}\n\n" + "\n".join(lines) + "\n")
    return lines


_COMMON_COLUMNS = [("seeds", "seeds", "d"), ("success", "success_rate", ".0%"),
                   ("median true cost", "median_cost", ".4g"), ("median iterations", "median_iterations", ".0f")]


def samples_study(out: str | Path, problem_name: str = "cartpole-friction",
                  sample_counts: Sequence[int] = (1, 2, 4, 8, 16, 32), seeds: Seeds = 10,
                  log: Callable[[str], None] | None = None, workers: int = 1,
                  executor: Executor | None = None) -> list[dict]:
    """RDDP (adaptive schedule, first-order estimator) for each M over ``seeds`` seeds. Writes
    out/samples/{summary.md, summary.json, samples.png} (success rate and true final cost against M);
    returns one row per M. ``workers`` / ``executor``: where the runs execute (rs_ocp.runs.execute_runs)."""
    out = Path(out)
    runs = [run for m in sample_counts for run in _schedule_runs(problem_name, None, ["ddp"], ["adaptive"], seeds, m)]
    grouped = _execute(out / "runs", runs, True, log, workers, executor)[runs[0].problem]
    rows = []
    for m, results in zip(sample_counts, grouped.values()):
        costs = np.array([r.cost for r in results])
        rows.append(dict(samples=m, **summarize(results), q25_cost=float(np.quantile(costs, 0.25)),
                         q75_cost=float(np.quantile(costs, 0.75))))
    title = f"Sample count study on {problem_name} ({len(seed_list(seeds))} seeds)"
    lines = _write_summary(out / "samples", title, rows, [
        ("M", "samples", "d"), ("success", "success_rate", ".0%"), ("median cost", "median_cost", ".4g"),
        ("cost q25", "q25_cost", ".4g"), ("cost q75", "q75_cost", ".4g"),
        ("median iterations", "median_iterations", ".0f"), ("median dynamics evals", "median_dynamics_evals", ".3g"),
        ("median wall [s]", "median_wall_time", ".3g")])
    _plot_samples(rows, problem_name, out / "samples" / "samples.png")
    (log or print)("\n".join(lines))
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


def _plot_bars(rows: list[dict], variant_key: str, metrics: list[tuple[str, str, bool]], path: Path,
               title: str) -> None:
    """Grouped bars: one group per problem, one bar per variant, one panel per (key, label, log scale)."""
    from . import plotting

    plt = plotting.plt
    names = list(dict.fromkeys(r["problem"] for r in rows))
    variants = list(dict.fromkeys(r[variant_key] for r in rows))
    width = 0.8 / len(variants)
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 4.2), squeeze=False)
    for ax, (key, label, log) in zip(axes[0], metrics):
        for j, variant in enumerate(variants):
            values = [next((r[key] for r in rows if r["problem"] == n and r[variant_key] == variant), np.nan)
                      for n in names]
            ax.bar(np.arange(len(names)) + (j - (len(variants) - 1) / 2) * width, values, width, label=variant)
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylabel(label)
        if log:
            ax.set_yscale("log")
        ax.grid(True, axis="y", alpha=0.3)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(variants), fontsize=8)   # below, over no bar
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    plotting.close(plotting._save(fig, path))


def schedule_study(out: str | Path, problem_names: Sequence[str] = NON_SMOOTH, seeds: Seeds = 10,
                   log: Callable[[str], None] | None = None, workers: int = 1,
                   executor: Executor | None = None) -> list[dict]:
    """Classical DDP vs RDDP with fixed noise (eps0) vs RDDP with adaptive noise on each problem, the smoothed
    variants over ``seeds`` seeds. Writes out/schedule/{summary.md, summary.json, schedule.png} (one row of
    true cost and ||Q_u||_inf against iterations per problem, seed 0)."""
    from . import plotting

    out, problem_names = Path(out), _known(problem_names)
    runs = [run for name in problem_names for run in _schedule_runs(name, None, ["ddp"], SCHEDULES, seeds)]
    grouped = _execute(out / "runs", runs, True, log, workers, executor)
    rows = [dict(problem=name, variant=variant, **summarize(results),
                 median_final_qu_inf=float(np.median([r.history[-1].qu_inf for r in results])))
            for name, by_variant in grouped.items() for variant, results in by_variant.items()]
    panels = [(name, [results[0] for results in by_variant.values()]) for name, by_variant in grouped.items()]
    title = f"Noise schedule: none vs fixed vs adaptive ({len(seed_list(seeds))} seeds)"
    lines = _write_summary(out / "schedule", title, rows, [
        ("problem", "problem", "s"), ("variant", "variant", "s"), *_COMMON_COLUMNS,
        ("median final ||Q_u||", "median_final_qu_inf", ".2g"), ("median wall [s]", "median_wall_time", ".3g")])
    plotting.close(plotting.convergence_grid(panels, out / "schedule" / "schedule.png",
                                             title="Classical DDP vs RDDP with fixed and adaptive noise (seed 0)"))
    (log or print)("\n".join(lines))
    return rows


def baselines_study(out: str | Path, problem_names: Sequence[str] = NON_SMOOTH, seeds: Seeds = 10,
                    log: Callable[[str], None] | None = None, workers: int = 1,
                    executor: Executor | None = None) -> list[dict]:
    """Crocoddyl's SolverDDP and SolverFDDP (unsmoothed, through the action-model adapter) next to our
    classical DDP and RDDP (adaptive, ``seeds`` seeds) on each problem, all from its initial guess. Writes
    out/baselines/{summary.md, summary.json, baselines.png}."""
    out, problem_names = Path(out), _known(problem_names)
    runs = [run for name in problem_names for run in
            [Run.of(name, method, 0, method=method) for method in ("crocoddyl-ddp", "crocoddyl-fddp")]
            + _schedule_runs(name, None, ["ddp"], ["none", "adaptive"], seeds)]
    grouped = _execute(out / "runs", runs, True, log, workers, executor)
    rows = [dict(problem=name, variant=variant, **summarize(results))
            for name, by_variant in grouped.items() for variant, results in by_variant.items()]
    lines = _write_summary(out / "baselines", "Crocoddyl DDP / FDDP baselines", rows, [
        ("problem", "problem", "s"), ("solver", "variant", "s"), *_COMMON_COLUMNS,
        ("median wall [s]", "median_wall_time", ".3g")])
    _plot_bars(rows, "variant", [("success_rate", "success rate", False), ("median_cost", "median true cost", True)],
               out / "baselines" / "baselines.png", "Crocoddyl DDP / FDDP vs our DDP and RDDP, from the initial guess")
    (log or print)("\n".join(lines))
    return rows


def estimator_study(out: str | Path, problem_names: Sequence[str] = ("pendulum",) + NON_SMOOTH, seeds: Seeds = 10,
                    log: Callable[[str], None] | None = None, workers: int = 1,
                    executor: Executor | None = None) -> list[dict]:
    """RDDP (adaptive, the problem's default M) with the first-order and with the zero-order estimator on each
    problem over ``seeds`` seeds: success, true final cost, dynamics and Jacobian evaluations. Writes
    out/estimator/{summary.md, summary.json, estimator.png}."""
    out, problem_names = Path(out), _known(problem_names)
    estimators = ("first-order", "zero-order")
    runs = [Run.of(name, variant_key("ddp", "adaptive", 0, 0, estimator), seed, estimator=estimator)
            for name in problem_names for estimator in estimators for seed in seed_list(seeds)]
    grouped = _execute(out / "runs", runs, True, log, workers, executor)
    rows = [dict(problem=name, estimator=estimator, **summarize(results))
            for name, by_variant in grouped.items() for estimator, results in zip(estimators, by_variant.values())]
    lines = _write_summary(out / "estimator", "First- vs zero-order estimator", rows, [
        ("problem", "problem", "s"), ("estimator", "estimator", "s"), *_COMMON_COLUMNS,
        ("median dynamics evals", "median_dynamics_evals", ".3g"),
        ("median Jacobian evals", "median_jacobian_evals", ".3g"), ("median wall [s]", "median_wall_time", ".3g")])
    _plot_bars(rows, "estimator", [("success_rate", "success rate", False), ("median_cost", "median true cost", True),
                                   ("median_dynamics_evals", "median dynamics evaluations", True)],
               out / "estimator" / "estimator.png",
               f"RDDP adaptive: first- vs zero-order estimator ({len(seed_list(seeds))} seeds)")
    (log or print)("\n".join(lines))
    return rows


def sample_count_study(out: str | Path, problem_names: Sequence[str] = NON_SMOOTH,
                       sample_counts: Sequence[int] = (1, 4, 8, 16), max_samples: int = 32, seeds: Seeds = 10,
                       log: Callable[[str], None] | None = None, workers: int = 1,
                       executor: Executor | None = None) -> list[dict]:
    """RDDP (adaptive schedule, first-order estimator) with each fixed M against the variance-driven M (from the
    problem's default M up to ``max_samples``) on each problem. Writes out/sample-count/{summary.md,
    summary.json, sample-count.png} (success, median true cost, dynamics evaluations and iterations per
    variant)."""
    out, problem_names = Path(out), _known(problem_names)
    runs = [run for name in problem_names
            for run in [r for m in sample_counts for r in _schedule_runs(name, None, ["ddp"], ["adaptive"], seeds, m)]
            + _schedule_runs(name, None, ["ddp"], ["adaptive"], seeds, max_samples=max_samples)]
    grouped = _execute(out / "runs", runs, True, log, workers, executor)
    rows = []
    for name, by_variant in grouped.items():
        for results in by_variant.values():
            first = results[0]
            variance_driven = first.extra.get("max_samples") is not None
            label = f"M={first.samples}..{first.extra['max_samples']}" if variance_driven else f"M={first.samples}"
            final = [max((h.samples for h in r.history), default=0) for r in results]
            rows.append(dict(problem=name, samples=label, **summarize(results),
                             median_largest_m=float(np.median(final))))
    title = f"Fixed vs variance-driven sample count ({len(seed_list(seeds))} seeds)"
    lines = _write_summary(out / "sample-count", title, rows, [
        ("problem", "problem", "s"), ("M", "samples", "s"), *_COMMON_COLUMNS,
        ("median dynamics evals", "median_dynamics_evals", ".3g"), ("median largest M", "median_largest_m", ".0f"),
        ("median wall [s]", "median_wall_time", ".3g")])
    _plot_bars(rows, "samples", [("success_rate", "success rate", False), ("median_cost", "median true cost", True),
                                 ("median_dynamics_evals", "median dynamics evaluations", True),
                                 ("median_iterations", "median iterations", False)],
               out / "sample-count" / "sample-count.png",
               f"RDDP adaptive: fixed M vs variance-driven M ({len(seed_list(seeds))} seeds)")
    (log or print)("\n".join(lines))
    return rows


def starts_study(out: str | Path, problem_names: Sequence[str] = NON_SMOOTH, starts: int = 4, seeds: Seeds = 10,
                 log: Callable[[str], None] | None = None, workers: int = 1,
                 executor: Executor | None = None) -> list[dict]:
    """RDDP (adaptive, the problem's defaults) as a multi-start of ``starts`` solves per seed against one start
    (the multi-start's start 0, which is the single solve of that seed) on each problem: success, median true
    cost and its gap to problems.BEST_KNOWN, median iterations to the first success, median wall time. Writes
    out/starts/{summary.md, summary.json}."""
    out, problem_names = Path(out), _known(problem_names)
    runs = [run for name in problem_names for run in _schedule_runs(name, None, ["ddp"], ["adaptive"], seeds,
                                                                     starts=starts)]
    grouped = _execute(out / "runs", runs, True, log, workers, executor)
    rows = []
    for name, by_variant in grouped.items():
        results = next(iter(by_variant.values()))
        best = problems.BEST_KNOWN.get(name, (math.nan, ""))[0]
        first = [r.extra["starts"][0] for r in results]
        single = dict(success_rate=float(np.mean([s["success"] for s in first])),
                      median_cost=float(np.median([s["cost"] for s in first])),
                      median_first_success=float(np.median([math.inf if s["first_success"] is None
                                                             else s["first_success"] for s in first])),
                      median_wall_time=float(np.median([s["wall_time"] for s in first])))
        multi = summarize(results)
        for label, row in (("1 start", single), (f"best of {starts}", multi)):
            rows.append(dict(problem=name, starts=label, seeds=len(results), best_known=best,
                             gap=row["median_cost"] / best - 1, **{k: row[k] for k in single}))
    lines = _write_summary(out / "starts", f"One start vs a multi-start of {starts} ({len(seed_list(seeds))} seeds)",
                           rows, [("problem", "problem", "s"), ("starts", "starts", "s"), ("seeds", "seeds", "d"),
                                  ("success", "success_rate", ".0%"), ("median true cost", "median_cost", ".4g"),
                                  ("gap to best known", "gap", "+.1%"),
                                  ("median iterations to success", "median_first_success", ".0f"),
                                  ("median wall [s]", "median_wall_time", ".3g")])
    (log or print)("\n".join(lines))
    return rows


STUDIES = {"samples": samples_study, "schedule": schedule_study, "estimator": estimator_study,
           "baselines": baselines_study, "sample-count": sample_count_study, "starts": starts_study}
