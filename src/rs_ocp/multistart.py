"""Multi-start solves: K independent smoothed solves of one problem, the best returned (``solve(..., starts=K)``).

The starts differ by their noise streams only: start 0 runs with the solve's ``seed`` (so it is the single-start
solve), start k > 0 with ``start_seed(seed, k)``, a seed of numpy's SeedSequence(seed) spawned for index k; the
whole is reproducible from one seed, whatever runs the starts and in whatever order they end. The Result is
that of the best start: the lowest true cost among the starts that meet the problem's criterion, else the
lowest overall (ties: the lower start index). ``Result.extra["starts"]`` lists every start's outcome (start,
seed, success, cost, status, iterations, first_success, wall_time), ``extra["start"]`` the index returned;
``Result.wall_time`` is the whole multi-start's.

Where the starts run: ``workers=1`` in this process, one after another; ``workers=N > 1`` on a pool of N local
processes, or on ``executor`` (a concurrent.futures.Executor or a dask.distributed Client), through the run
engine of rs_ocp.workers (that of ``rs-ocp compare`` and the studies). A worker builds the problem again from
``Problem.origin``, the factory and parameters that made it (``problems.make`` records them), with the
solver defaults and backend of the problem given here, so a problem made by hand runs its starts here only.

``first_success=True`` ends the multi-start once a start meets the criterion (its polish done): in this
process the starts after it are not run; on a local pool the starts in flight stop at the end of their
iteration (status "stopped") and those not started are cancelled; on Dask the starts not started are
cancelled and those running are not waited for. Which start ends it then depends on timing on a pool: the
default (all starts, the best returned) is the reproducible mode.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import importlib
import time
from concurrent.futures import Executor
from typing import Callable

import numpy as np

from .problem import Problem, SolverDefaults
from .result import Result
from .validation import positive_int
from .workers import StudyInterrupted, execute, worker_cancel_event

STATUS_NOT_RUN = "not run"   # a start that first_success made unnecessary


def start_seed(seed: int | None, k: int) -> int | None:
    """The seed of start k: ``seed`` for k = 0, else the first 32-bit word of SeedSequence(seed) spawned for k
    (None, an unseeded solve: None for every start)."""
    if seed is None:
        return None
    if k == 0:
        return seed
    return int(np.random.SeedSequence(seed, spawn_key=(k,)).generate_state(1)[0])


def best_start(results: list[Result]) -> int:
    """The index of the start to return: the lowest true cost among those meeting the criterion, else the lowest
    overall (NaN last), ties to the lower index."""
    def key(k):
        r = results[k]
        cost = r.cost if np.isfinite(r.cost) else np.inf
        return (not r.success, cost, k)

    return min(range(len(results)), key=key)


def outcome(k: int, seed: int | None, result: Result | None) -> dict:
    """One start's entry in Result.extra["starts"]."""
    if result is None:
        return dict(start=k, seed=seed, status=STATUS_NOT_RUN)
    return dict(start=k, seed=seed, success=result.success, cost=result.cost, status=result.status,
                iterations=result.iterations, first_success=result.extra.get("first_success"),
                wall_time=result.wall_time)


@dataclasses.dataclass(frozen=True)
class Start:
    """One start of a multi-start on a worker: the problem rebuilt from ``origin`` (Problem.origin) with
    ``defaults`` on ``backend``, solved with ``seed`` and the solve's keyword arguments."""

    origin: tuple
    defaults: SolverDefaults
    backend: str
    index: int
    seed: int | None
    kwargs: dict

    @property
    def label(self) -> str:
        return f"{dict(self.origin[1]).get('name', self.origin[0])} start {self.index} (seed {self.seed})"

    def execute(self) -> Result:
        from .solvers import solve

        problem = dataclasses.replace(rebuilt(self.origin), defaults=self.defaults).on_backend(self.backend)
        return solve(problem, seed=self.seed, callback=_stop_when_cancelled(worker_cancel_event()), **self.kwargs)


def rebuilt(origin: tuple) -> Problem:
    """The problem of Problem.origin (factory, parameters): the factory ("package.module:function") called with
    the parameters (sorted (name, value) pairs), once per process."""
    return _rebuilt(*origin)


@functools.lru_cache(maxsize=8)
def _rebuilt(factory: str, params: tuple) -> Problem:
    module, _, function = factory.partition(":")
    return getattr(importlib.import_module(module), function)(**dict(params))


def _stop_when_cancelled(cancel):
    """A solve callback that stops the solve once the job's cancel Event (a pool worker's) is set."""
    if cancel is None:
        return None
    return lambda record: cancel.is_set()


class _Enough(Exception):
    """A start met the criterion and first_success was asked: the others are stopped."""


def start_line(k: int, seed: int | None, result: Result, done: int, starts: int, elapsed: float) -> str:
    """The line a verbose multi-start prints as start k ends (``done`` of ``starts`` ended, ``elapsed`` s)."""
    return (f"start {k} (seed {seed}): success={result.success} true cost={result.cost:.6g} "
            f"iterations={result.iterations} status={result.status} ({result.wall_time:.1f} s); {done} of {starts} "
            f"starts done, {elapsed:.0f} s elapsed")


def solve_starts(problem: Problem, starts: int, seed: int | None, kwargs: dict, *, workers: int = 1,
                 executor: Executor | None = None, first_success: bool = False,
                 progress: Callable[[str], None] | None = None) -> Result:
    """Run ``starts`` solves of ``problem`` (already with its defaults and backend) with the seeds
    start_seed(seed, k) and the solve keywords ``kwargs``; the best start's Result (see the module docstring).
    ``progress``: called with a line (``start_line``) as each start ends, in the order they end."""
    starts = positive_int("starts", starts)
    workers = positive_int("workers", workers)
    seeds = [start_seed(seed, k) for k in range(starts)]
    results: list[Result | None] = [None] * starts
    begin = time.perf_counter()

    def ended(k: int, result: Result) -> None:
        results[k] = result
        if progress is not None:
            done = sum(r is not None for r in results)
            progress(start_line(k, seeds[k], result, done, starts, time.perf_counter() - begin))

    interrupted = None
    if workers == 1 and executor is None:
        from .solvers import solve

        for k in range(starts):
            ended(k, solve(problem, seed=seeds[k], **kwargs))
            interrupted = results[k].extra.get("interrupted")
            if interrupted or (first_success and results[k].success):
                break
    else:
        interrupted = _on_workers(problem, seeds, kwargs, results, ended, workers, executor, first_success)
    done = [k for k in range(starts) if results[k] is not None]
    if not done:
        raise RuntimeError("multi-start: no start came back")
    chosen = done[best_start([results[k] for k in done])]
    result = copy.copy(results[chosen])
    result.extra = dict(result.extra, start=chosen, starts=[outcome(k, seeds[k], results[k]) for k in range(starts)],
                        first_success_mode=first_success)
    if interrupted:
        result.extra["interrupted"] = interrupted
        result.status = "stopped"
    result.seed = seed
    result.wall_time = time.perf_counter() - begin
    return result


def _on_workers(problem: Problem, seeds: list, kwargs: dict, results: list, ended: Callable[[int, Result], None],
                workers: int, executor, first_success: bool) -> str | None:
    """The starts on a local pool of ``workers`` processes or on ``executor``; ``ended(k, result)`` fills
    ``results`` (read here) as each comes back. The signal's name if a Ctrl-C or a SIGTERM ended it, else None."""
    if problem.origin is None:
        raise ValueError("starts on workers: the problem must be made by problems.make(name, ...) (a registered "
                         "problem or a factory file.py:function), so that a worker can build it again; solve this "
                         "one with workers=1")
    if kwargs.get("callback") is not None:
        raise ValueError("callback: a callback runs in this process only; give workers=1 with a callback")
    tasks = [Start(problem.origin, problem.defaults, problem.backend, k, s, kwargs) for k, s in enumerate(seeds)]

    def keep(index: int, result: Result) -> None:
        already = any(r is not None and r.success for r in results)
        ended(index, result)
        if first_success and result.success and not already:
            raise _Enough

    try:
        execute(tasks, keep, workers=workers, executor=executor, log=lambda line: None)
    except _Enough:
        pass
    except StudyInterrupted as exc:
        return "SIGTERM" if exc.returncode == 143 else "SIGINT"
    return None
