"""One entry point for every backend: ``solve(problem, method=...)``."""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from ..validation import naming_user_code, positive_int
from ..problem import Problem
from ..result import Result
from ..schedule import Schedule
from ..smoothing import Smoothing
from ._continuation import run_continuation
from .control_scaling import with_control_scaling
from .ddp import DDPOptions, DDPSolver
from .multiple_shooting import IpoptOptions, IpoptSolver
from .stop_release import with_stop_release
from .time_shift import with_time_shift

METHODS = ("ddp", "ipopt")
# the global steps after a smoothed DDP solve, in the order they run: (the DDPOptions field that asks for it and
# names its record in Result.extra, what a verbose solve calls it, the function that runs it and folds it into
# the Result)
GLOBAL_STEPS = (("time_shift", "the time-shift search", with_time_shift),
                ("control_scaling", "the control-scaling search", with_control_scaling),
                ("stop_release", "the stop-release polish", with_stop_release))
SCHEDULES = ("none", "fixed", "adaptive")


def global_step_summary(name: str, label: str, before: Result, after: Result) -> str:
    """One line on a global step (GLOBAL_STEPS) that turned the Result ``before`` into ``after``: its polish
    iterations and seconds, the true cost before and after it, and whether its trajectory was taken; or why it
    did not run (a step records no search where the controls are not finite, and its ``"skipped"`` reason
    where it had nothing to do)."""
    record = after.extra.get(name)
    if record is None:
        return f"{label}: not run (the controls are not finite)"
    if "skipped" in record:
        return f"{label}: not run ({record['skipped']})"
    kept = "its trajectory taken" if record["improved"] else "the solve's own trajectory kept"
    stopped = f", stopped by {record['interrupted']}" if record.get("interrupted") else ""
    return (f"{label}: {record['iterations']} iterations, {record['wall_time']:.1f} s{stopped}; true cost "
            f"{before.cost:.6g} -> {after.cost:.6g}, {kept}")


def make_schedule(problem: Problem, kind: str, method: str = "ddp") -> Schedule:
    """The problem's default schedule of a kind, "none", "fixed" or "adaptive", for a method
    (SolverDefaults.schedule_for; defaults derived where the problem has none)."""
    return problem.with_defaults().defaults.schedule_for(kind, method)


def solve(problem: Problem, method: str = "ddp", smoothing: Smoothing | None = None,
          schedule: Schedule | str | None = None, *, seed: int | None = 0, us_init=None,
          max_iter: int | None = None, max_iter_per_level: int | None = None,
          callback: Callable | None = None, verbose: bool = False, options=None, backend: str = "auto",
          starts: int = 1, workers: int = 1, executor=None, first_success: bool = False, xs_init=None,
          init: Result | None = None, threads: int | None = None) -> Result:
    """Solve ``problem`` with a backend under a noise schedule.

    Parameters
    ----------
    method : "ddp" (randomized DDP) or "ipopt" (multiple shooting, CasADi / Ipopt).
    smoothing : samples and estimator; None means no smoothing (classical solver) unless ``schedule``
        smooths, in which case the problem's default sample count (Ipopt's own where it has one) and the
        first-order estimator are used; ``Smoothing()`` (samples None) smooths with that sample count.
    schedule : a Schedule, or "none" / "fixed" / "adaptive" built from ``problem.defaults`` (derived when the
        problem has none, Problem.with_defaults); default
        "adaptive" when smoothing is given, else "none".
    seed : seeds the numpy Generator that draws every sample; same seed, same result.
    us_init : initial controls (N, nu); zeros when None.
    xs_init : initial states (N+1, nx) of the multiple-shooting NLP (method "ipopt"; its first sub-problem's
        shooting states, x0 first); None: the problem's ``xs_init`` where neither us_init nor init is given,
        else the rollout of the initial controls. DDP, a single-shooting method
        whose iterates are rollouts of their controls, refuses it.
    init : a Result to start from (an earlier solve, of either method, of a problem of the same dimensions):
        its controls, for Ipopt its states, and the multipliers it has (Ipopt's of the dynamics, bounds and
        constraints; either method's of the constraints); us_init and xs_init, when also given, take
        precedence.
    max_iter, max_iter_per_level : the iteration budgets of the whole solve and of one sub-problem (problem
        defaults, Ipopt's own for method "ipopt"; a schedule of a single sub-problem gets all of max_iter).
    callback : called with each IterationRecord; returning True stops the solve (status "stopped").
    verbose : print the per-iteration table and a line as each global step after RDDP starts and ends; with
        starts > 1, a line for each start as it ends instead.
    options : the method's options (DDPOptions for "ddp", IpoptOptions for "ipopt"); by default the problem's
        (``problem.defaults.ddp.options`` / ``.ipopt.options``), else the method's defaults.
    backend : "auto" (the backend the problem's dynamics were built on), "reference", "compiled" or "casadi"
        (rs_ocp.backends); the problem itself is not changed. The Result records it (``Result.backend``, and
        what ran each pass in ``Result.extra["backend"]``).
    starts : K > 1 runs a multi-start: K smoothed solves with independent noise streams from ``seed``, the best
        by true cost among those meeting the problem's criterion returned, every start's outcome in
        ``Result.extra["starts"]`` (rs_ocp.multistart).
    workers, executor : where the starts run: 1 in this process, N > 1 on a pool of N local processes, or a
        concurrent.futures.Executor / dask.distributed Client (the problem must come from problems.make).
    first_success : end the multi-start once a start meets the criterion (faster; on workers, which start
        that is depends on timing).
    threads : the threads of the compiled backend's smoothed sample loop (a node's samples split over them)
        and of the searches after RDDP (their candidates polished concurrently, one a thread); the Result is
        bit-identical for any count; None: the cores this process may run on, but 1 within a
        task of a multi-run job or a multi-start on workers (rs_ocp.workers.default_threads), and 1 on the
        reference and casadi backends, which refuse more.

    Returns
    -------
    Result
        Also for a solve that fails: its status says why.

    Raises
    ------
    ValueError, TypeError
        On bad input, naming the argument.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a rs_ocp.Problem, got {type(problem).__name__}")
    problem.validate()
    problem = problem.on_backend(backend).with_defaults()
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if smoothing is not None and not isinstance(smoothing, Smoothing):
        raise TypeError(f"smoothing must be a rs_ocp.Smoothing or None, got {type(smoothing).__name__}")
    if schedule is None:
        schedule = "adaptive" if smoothing is not None else "none"
    if isinstance(schedule, str):
        schedule = make_schedule(problem, schedule, method)
    if not isinstance(schedule, Schedule):
        raise TypeError(f"schedule must be a Schedule or a string, got {type(schedule).__name__}")
    d = problem.defaults.for_method(method)
    if smoothing is None:
        smoothing = Smoothing(samples=d.samples) if schedule.smoothed else Smoothing(samples=1)
    elif smoothing.samples is None:
        smoothing = dataclasses.replace(smoothing, samples=d.samples)
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be a function of an IterationRecord (or None), got {type(callback).__name__}")
    if init is not None and not isinstance(init, Result):
        raise TypeError(f"init must be a rs_ocp.Result (Result.load(folder)), got {type(init).__name__}")
    if us_init is None and init is not None:
        us_init = problem.check_controls(init.us, "init.us")
    us = problem.initial_controls() if us_init is None else problem.check_controls(us_init, "us_init")
    if xs_init is not None:
        if method != "ipopt":
            raise ValueError("xs_init: method 'ddp' is single shooting, its iterates are the rollouts of their "
                             "controls; give us_init (or init=result), or method='ipopt'")
        xs_init = problem.check_states(xs_init, "xs_init")
    elif init is not None and method == "ipopt" and np.shape(init.xs) == (problem.horizon + 1, problem.nx) and \
            np.all(np.isfinite(init.xs)) and np.allclose(init.xs[0], problem.x0):
        xs_init = np.array(init.xs, float)   # a Result from another start state: its controls only
    elif method == "ipopt" and init is None and us_init is None and problem.xs_init is not None:
        xs_init = problem.xs_init
    max_iter = positive_int("max_iter", d.max_iter if max_iter is None else max_iter)
    if max_iter_per_level is None:  # a single sub-problem (fixed noise, none) gets the whole budget
        max_iter_per_level = d.max_iter_per_level if len(list(schedule)) > 1 else max_iter
    max_iter_per_level = positive_int("max_iter_per_level", max_iter_per_level)
    if seed is not None:
        seed = positive_int("seed", seed, minimum=0)
    kind = DDPOptions if method == "ddp" else IpoptOptions
    options = options if options is not None else d.options if d.options is not None else kind()
    if not isinstance(options, kind):
        raise TypeError(f"options for method {method!r} must be {kind.__name__} (the argument, or the problem's "
                        f"defaults.{method}.options), got {type(options).__name__}")
    if method == "ipopt" and smoothing.variance_driven:
        raise ValueError("smoothing.max_samples (a variance-driven sample count) is implemented by the DDP "
                         "backend only; give method='ddp' or a fixed M (max_samples=None)")
    from ..workers import default_threads   # (rs_ocp.workers imports the solvers)

    if threads is not None:
        problem.dynamics.backend.set_threads(positive_int("threads", threads))
    elif problem.dynamics.backend.can_thread:
        problem.dynamics.backend.set_threads(default_threads())
    starts, workers = positive_int("starts", starts), positive_int("workers", workers)
    if starts > 1 or workers > 1 or executor is not None or first_success:
        if starts == 1:
            raise ValueError("workers, executor, first_success: they apply to a multi-start; give starts > 1")
        if not schedule.smoothed:
            raise ValueError(f"starts={starts}: the starts differ by their noise streams only, and schedule "
                             f"{schedule.name!r} does not smooth; give smoothing or a smoothing schedule")
        from ..multistart import solve_starts

        kwargs = dict(method=method, smoothing=smoothing, schedule=schedule, us_init=us, max_iter=max_iter,
                      max_iter_per_level=max_iter_per_level, verbose=False, options=options)
        for key, value in (("callback", callback), ("xs_init", xs_init), ("init", init), ("threads", threads)):
            if value is not None:
                kwargs[key] = value
        return solve_starts(problem, starts, seed, kwargs, workers=workers, executor=executor,
                            first_success=first_success, progress=print if verbose else None)
    backend = problem.dynamics.backend
    counts_before = backend.contact_counts()
    with naming_user_code(f"in a solve of problem {problem.name!r}"):
        solver = (IpoptSolver(problem, options, estimator=smoothing.estimator) if method == "ipopt"
                  else DDPSolver(problem, options))
        if method == "ipopt" and (xs_init is not None or init is not None):
            solver.warm_start(init.sensitivities if init is not None else {}, xs_init)
        elif init is not None:
            solver.warm_start(init.sensitivities)
        result = run_continuation(problem, schedule, solver, us, method=method, smoothing=smoothing, seed=seed,
                                  max_iter=max_iter, max_iter_per_level=max_iter_per_level, callback=callback,
                                  verbose=verbose)
        if method == "ddp" and schedule.smoothed:   # the global steps, in order, unless a Ctrl-C stopped the solve
            for name, label, global_step in GLOBAL_STEPS:
                if getattr(options, name) and result.status != "stopped":
                    if verbose:
                        print(f"{label}: classical DDP polishes on the true problem, from true cost "
                              f"{result.cost:.6g} ...", flush=True)
                    before, result = result, global_step(problem, result, options, threads=backend.threads)
                    if verbose:
                        print(global_step_summary(name, label, before, result), flush=True)
    result.extra["threads"] = backend.threads
    if counts_before is not None:   # this problem's, and those of the searches' polishes on copies of it
        counts = backend.contact_counts()
        result.extra["contact_solve"] = {k: int(getattr(counts, k) - getattr(counts_before, k))
                                         for k in counts._fields}
        for name, _, _ in GLOBAL_STEPS:
            for k, n in ((result.extra.get(name) or {}).get("contact_solve_on_copies") or {}).items():
                result.extra["contact_solve"][k] += n
    return result
