"""What the global steps on a smoothed solve's controls share (time_shift.py: the controls shifted in time;
control_scaling.py: one control's amplitude scaled): a family of transformed controls, each polished by
classical DDP on the true problem, the best kept. ``Polishes`` runs and counts the polishes of one search;
``fold_search`` puts a search's outcome into the solve's Result.
"""

from __future__ import annotations

import queue
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from ..problem import Problem
from ..result import Result
from ._continuation import sigint_stops
from .ddp import DDPOptions


def standing(problem: Problem, r: Result) -> tuple:
    """The order of two Results in a search (smaller first): meeting the task's criterion, then Problem.rank."""
    return (not r.success, problem.rank(r.cost, r.max_violation))


class SearchStopped(Exception):
    """Raised by Polishes.check once a Ctrl-C has stopped the search (its polishes so far are kept)."""


class Polishes:
    """Classical DDP on the true problem (``rs_ocp.solve(problem, "ddp", us_init=...)``) with ``options`` (their
    global steps turned off), counted over one search: the iterations done, those done when a polish's true
    rollout first met the task's criterion (None while none has), the dynamics and Jacobian evaluations, the
    wall seconds, and the contact solves of the polishes run on copies of the problem (below) or on other
    problems (``run``'s problem) (ContactCounts' fields, None where none ran there: ``solve`` adds them to the
    problem's own).

    A context manager: within it a first Ctrl-C (SIGINT, or SIGTERM within a job) stops the polish in flight
    (all of a concurrent batch's) at the end of its iteration, and no polish starts after it (``interrupted``
    names the signal; ``check`` raises SearchStopped), so that the search returns the best of what it has
    polished; a second raises KeyboardInterrupt.

    ``threads``: the threads the search may use (None: as ``solve`` chooses, rs_ocp.workers.default_threads on
    a backend that threads). Where a batch of polishes (``run_all``) has more than one and so has the search,
    they run concurrently, one polish a thread, on independent copies of the problem (Problem.independent_copy;
    the compiled core releases the GIL): the polishes of a batch are independent of one another, so the
    Results are those of one after another on one thread, to the bit."""

    def __init__(self, problem: Problem, options: DDPOptions | None, threads: int | None):
        from ..workers import default_threads

        if options is not None and not isinstance(options, DDPOptions):
            raise TypeError(f"options must be a rs_ocp.DDPOptions or None, got {type(options).__name__}")
        self.problem = problem
        can_thread = problem.dynamics.backend.can_thread
        self.threads = threads if threads is not None else default_threads() if can_thread else 1
        self.concurrent = can_thread and self.threads > 1
        self.options = replace(options or problem.defaults.ddp.options or DDPOptions(), time_shift=False,
                               control_scaling=False)
        self.done, self.first_success = 0, None
        self.totals = dict(dynamics_evals=0, jacobian_evals=0)
        self.copies: list[Problem] = []   # the independent copies of the problem that concurrent polishes run on
        self.others: list[Problem] = []   # other problems polished on (``run``'s problem), counted as the copies
        self.started = time.perf_counter()
        self._stops = sigint_stops()
        self.interrupt = None

    def __enter__(self) -> "Polishes":
        self.interrupt = self._stops.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._stops.__exit__(*exc)

    @property
    def interrupted(self) -> str | None:
        """The signal that stopped the search ("SIGINT", "SIGTERM"), or None."""
        return (self.interrupt.signal_name or "SIGINT") if self.interrupt.requested else None

    def check(self) -> None:
        """Raise SearchStopped if a signal has stopped the search."""
        if self.interrupted:
            raise SearchStopped(self.interrupted)

    def run(self, us_init: np.ndarray, budget: int, problem: Problem | None = None) -> Result:
        """The polish of the controls us_init (N, nu) for at most ``budget`` iterations, counted; on ``problem``
        where given (another problem of the same dimensions, e.g. rs_ocp.solvers.stop_release's, whose
        successes first_success leaves out), else on the search's."""
        if problem is None or problem is self.problem:
            return self.run_all([us_init], budget)[0]
        if self.interrupt is None:
            raise RuntimeError("Polishes.run runs within `with Polishes(...) as polishes:`")
        if all(p is not problem for p in self.others):
            self.others.append(problem)
        result = self._one(problem, us_init, budget)
        self._count(result, judged=False)
        return result

    def run_all(self, starts: list[np.ndarray], budget: int) -> list[Result]:
        """The polishes of the controls starts[k] (N, nu), each for at most ``budget`` iterations, counted in
        the order given; concurrently where the search has threads (see the class docstring). After a Ctrl-C
        (``interrupted``), the polishes of the batch that had not started are left out: the list is shorter,
        never empty."""
        if self.interrupt is None:
            raise RuntimeError("Polishes.run_all runs within `with Polishes(...) as polishes:`")
        workers = min(len(starts), self.threads) if self.concurrent else 1
        if workers < 2:
            results = []
            for us in starts:
                results.append(self._one(self.problem, us, budget))
                if self.interrupted:
                    break
        else:
            results = self._concurrently(starts, budget, workers)
        for r in results:
            self._count(r)
        return results

    def _one(self, problem: Problem, us: np.ndarray, budget: int) -> Result:
        """One polish on this thread, the search stopped where the polish's own handler took a signal."""
        result = self._polish(problem, us, budget, self.threads)
        if result.extra.get("interrupted"):
            self.interrupt.requested, self.interrupt.signal_name = True, result.extra["interrupted"]
        return result

    def _polish(self, problem: Problem, us: np.ndarray, budget: int, threads: int) -> Result:
        """One polish of us (N, nu) on ``problem`` (this search's or a copy of it), stopped at the end of an
        iteration once the search is stopped."""
        from . import solve

        return solve(problem, "ddp", us_init=us, max_iter=budget, options=self.options, threads=threads,
                     callback=lambda record: self.interrupt.requested)

    def _concurrently(self, starts: list[np.ndarray], budget: int, workers: int) -> list[Result]:
        """run_all's polishes on ``workers`` threads, each polish on a copy of the problem that no other polish
        uses meanwhile, on threads // workers threads of its own."""
        self.copies += [self.problem.independent_copy() for _ in range(workers - len(self.copies))]
        free = queue.SimpleQueue()
        for problem in self.copies[:workers]:
            free.put(problem)

        def polish(k: int, us: np.ndarray) -> Result | None:
            if k and self.interrupt.requested:   # stopped before it started (the first always runs: never empty)
                return None
            problem = free.get()
            try:
                return self._polish(problem, us, budget, self.threads // workers)
            finally:
                free.put(problem)

        with ThreadPoolExecutor(workers) as pool:
            futures = [pool.submit(polish, k, us) for k, us in enumerate(starts)]
            try:
                results = [f.result() for f in futures]
            except BaseException:   # a second Ctrl-C, or a polish that raised: the others stop too
                self.interrupt.requested = True
                raise
        return [r for r in results if r is not None]

    def _count(self, r: Result, judged: bool = True) -> None:
        """Add a polish's counts; ``judged``: it ran on the search's problem, whose criterion first_success is."""
        if judged and self.first_success is None and r.extra.get("first_success") is not None:
            self.first_success = self.done + r.extra["first_success"]
        self.done += r.iterations
        for k in self.totals:
            self.totals[k] += getattr(r, k)

    def record(self) -> dict:
        """iterations, first_success, the totals, wall_time (seconds since the search began) and
        contact_solve_on_copies, for a search's record in Result.extra."""
        counts = [c for c in (p.dynamics.backend.contact_counts() for p in self.copies + self.others)
                  if c is not None]
        on_copies = {k: int(sum(getattr(c, k) for c in counts)) for k in counts[0]._fields} if counts else None
        return dict(iterations=self.done, first_success=self.first_success, **self.totals,
                    wall_time=time.perf_counter() - self.started, contact_solve_on_copies=on_copies,
                    interrupted=self.interrupted)


def fold_search(problem: Problem, result: Result, polished: Result, name: str, chosen: str) -> Result:
    """A smoothed solve's Result followed by a search's best polished Result, whose ``extra[name]`` is the
    search's record (Polishes.record and the search's own keys); ``chosen``: what the polished candidate is
    (e.g. "controls shifted 12 nodes"). The polished trajectory, status and gains are taken where it ranks
    before the solve's own (``standing``); either way ``iterations``, ``dynamics_evals``, ``jacobian_evals`` and
    ``wall_time`` count the whole search, ``history`` is the solve's followed by
    the chosen polish's iterations (one level past the last: eps = 0; numbered on from the last record, the other
    candidates' polishes counted in ``iterations`` but not recorded), ``extra["first_success"]`` counts the
    search's iterations where the solve itself never met the criterion, and ``extra[name]`` is the search's
    record with "improved" (whether its trajectory was taken) and "cost_before". A search that a Ctrl-C
    stopped makes the status "stopped" and ``extra["interrupted"]`` its signal."""
    search = polished.extra[name]
    improved = standing(problem, polished) < standing(problem, result)
    out = replace(result, extra=dict(result.extra), history=list(result.history))
    out.extra[name] = dict(search, improved=improved, cost_before=float(result.cost))
    if out.extra.get("first_success") is None and search["first_success"] is not None:
        out.extra["first_success"] = result.iterations + search["first_success"]
    label = name.replace("_", "-")
    if improved:   # the chosen polish's records numbered on from the last record (the other candidates' are
        # not recorded), placed at the end of the search in time and evaluations (cumulative)
        level = 1 + max((r.level for r in result.history), default=-1)
        first = 1 + result.history[-1].iteration if result.history else result.iterations
        time0 = result.wall_time + search["wall_time"] - polished.wall_time
        evals0 = result.dynamics_evals + search["dynamics_evals"] - polished.dynamics_evals
        out.history += [replace(r, iteration=first + k, level=level, time=time0 + r.time,
                                dynamics_evals=evals0 + r.dynamics_evals)
                        for k, r in enumerate(polished.history)]
        out.us, out.xs, out.cost, out.success = polished.us, polished.xs, polished.cost, polished.success
        out.max_violation, out.status = polished.max_violation, polished.status
        out.sensitivities = dict(polished.sensitivities)
        out.extra["returned"] = f"the {label} polish ({chosen})"
        out.message = f"{result.message}; {label} polish: {chosen}, true cost {result.cost:.6g} -> {polished.cost:.6g}"
    else:
        out.message = f"{result.message}; {label} polish: no candidate ranks before the solve's own trajectory"
    if search["interrupted"]:
        out.status, out.extra["interrupted"] = "stopped", search["interrupted"]
        out.message += f" (the search interrupted by {search['interrupted']}: the best of its polishes so far)"
    out.iterations = result.iterations + search["iterations"]
    out.dynamics_evals += search["dynamics_evals"]
    out.jacobian_evals += search["jacobian_evals"]
    out.wall_time += search["wall_time"]
    return out
