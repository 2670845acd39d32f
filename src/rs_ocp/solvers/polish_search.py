"""What the global steps on a smoothed solve's controls share (time_shift.py: the controls shifted in time;
control_scaling.py: one control's amplitude scaled): a family of transformed controls, each polished by
classical DDP on the true problem, the best kept. ``Polishes`` runs and counts the polishes of one search;
``fold_search`` puts a search's outcome into the solve's Result.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..problem import Problem
from ..result import Result
from .ddp import DDPOptions


def standing(problem: Problem, r: Result) -> tuple:
    """The order of two Results in a search (smaller first): meeting the task's criterion, then Problem.rank."""
    return (not r.success, problem.rank(r.cost, r.max_violation))


class Polishes:
    """Classical DDP on the true problem (``rs_ocp.solve(problem, "ddp", us_init=...)``) with ``options`` (their
    global steps turned off), counted over one search: the iterations done, those done when a polish's true
    rollout first met the task's criterion (None while none has), the dynamics and Jacobian evaluations and the
    wall seconds."""

    def __init__(self, problem: Problem, options: DDPOptions | None, threads: int | None):
        if options is not None and not isinstance(options, DDPOptions):
            raise TypeError(f"options must be a rs_ocp.DDPOptions or None, got {type(options).__name__}")
        self.problem, self.threads = problem, threads
        self.options = replace(options or problem.defaults.ddp.options or DDPOptions(), time_shift=False,
                               control_scaling=False)
        self.done, self.first_success = 0, None
        self.totals = dict(dynamics_evals=0, jacobian_evals=0, wall_time=0.0)

    def run(self, us_init: np.ndarray, budget: int) -> Result:
        """The polish of the controls us_init (N, nu) for at most ``budget`` iterations, counted."""
        from . import solve

        r = solve(self.problem, "ddp", us_init=us_init, max_iter=budget, options=self.options, threads=self.threads)
        if self.first_success is None and r.extra.get("first_success") is not None:
            self.first_success = self.done + r.extra["first_success"]
        self.done += r.iterations
        for k in self.totals:
            self.totals[k] += getattr(r, k)
        return r

    def record(self) -> dict:
        """iterations, first_success and the totals, for a search's record in Result.extra."""
        return dict(iterations=self.done, first_success=self.first_success, **self.totals)


def fold_search(problem: Problem, result: Result, polished: Result, name: str, chosen: str) -> Result:
    """A smoothed solve's Result followed by a search's best polished Result, whose ``extra[name]`` is the
    search's record (Polishes.record and the search's own keys); ``chosen``: what the polished candidate is
    (e.g. "controls shifted 12 nodes"). The polished trajectory, status and gains are taken where it ranks
    before the solve's own (``standing``); either way ``iterations``, ``dynamics_evals``, ``jacobian_evals`` and
    ``wall_time`` count the whole search, ``history`` is the solve's followed by the chosen polish's iterations
    (one level past the last: eps = 0; numbered on from the last record, the other candidates' polishes counted
    in ``iterations`` but not recorded), ``extra["first_success"]`` counts the search's iterations where the
    solve itself never met the criterion, and ``extra[name]`` is the search's record with "improved" (whether
    its trajectory was taken) and "cost_before"."""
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
    out.iterations = result.iterations + search["iterations"]
    out.dynamics_evals += search["dynamics_evals"]
    out.jacobian_evals += search["jacobian_evals"]
    out.wall_time += search["wall_time"]
    return out
