"""Noise schedules and the outer loop that walks them."""

import numpy as np
import pytest

from rs_ocp import AdaptiveSchedule, FixedSchedule, NoSmoothing
from rs_ocp.solvers._continuation import LevelOutcome, run_continuation
from tests.conftest import lq_problem


def test_adaptive_sequence_follows_algorithm_1():
    levels = list(AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.1, alpha_min=2e-3, rho=2.0, gamma=2.0))
    # stops once eps < 0.1 and alpha < 2e-3: after (0.125, 1.25e-3) comes (0.0625, 6.25e-4)
    assert levels == [(1.0, 1e-2), (0.5, 5e-3), (0.25, 2.5e-3), (0.125, 1.25e-3)]


def test_adaptive_needs_both_targets():
    # eps reaches its target long before alpha does: the loop goes on until alpha does too
    levels = list(AdaptiveSchedule(eps0=1.0, alpha0=1.0, eps_min=0.5, alpha_min=0.01, rho=4.0, gamma=2.0))
    assert [a for _, a in levels] == [1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625]
    assert levels[-1][0] == 4.0 ** -6


def test_fixed_and_none():
    assert list(FixedSchedule(0.3, 1e-4)) == [(0.3, 1e-4)]
    assert list(NoSmoothing(1e-6)) == [(0.0, 1e-6)]
    assert not NoSmoothing(1e-6).smoothed and FixedSchedule(0.3, 1e-4).smoothed


@pytest.mark.parametrize("kwargs,name", [
    (dict(eps0=-1.0, alpha0=1.0, eps_min=0.1, alpha_min=0.1), "eps0"),
    (dict(eps0=1.0, alpha0=0.0, eps_min=0.1, alpha_min=0.1), "alpha0"),
    (dict(eps0=1.0, alpha0=1.0, eps_min=0.1, alpha_min=0.1, rho=1.0), "rho"),
    (dict(eps0=1.0, alpha0=1.0, eps_min=0.1, alpha_min=0.1, gamma=0.5), "gamma"),
    (dict(eps0=float("nan"), alpha0=1.0, eps_min=0.1, alpha_min=0.1), "eps0"),
])
def test_bad_schedule_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        AdaptiveSchedule(**kwargs)


def test_negative_fixed_noise_rejected():
    with pytest.raises(ValueError, match="eps"):
        FixedSchedule(-0.1, 1e-3)


class ScriptedSolver:
    """Stands in for a backend: records the sub-problems it is asked to solve, takes `iters[k]` iterations."""

    def __init__(self, iters, statuses):
        self.iters, self.statuses, self.calls = iters, statuses, []
        self.dynamics_evals = self.jacobian_evals = 0

    def solve_level(self, level, eps, alpha, us, budget, min_iter, log):
        self.calls.append((level, eps, alpha, budget, min_iter))
        n = min(self.iters[level], budget)
        for _ in range(n):
            log(dict(level=level, eps=eps, alpha=alpha, smoothed_cost=1.0, true_cost=1.0, qu_inf=alpha,
                     step=1.0, reg=0.0))
        return LevelOutcome(us, self.statuses[level] if n == self.iters[level] else "max_iter")


def _run(solver, schedule, max_iter, per_level):
    problem = lq_problem()
    return run_continuation(problem, schedule, solver, problem.initial_controls(), method="scripted",
                            smoothing_name="adaptive", samples=4, estimator="first-order", seed=0,
                            max_iter=max_iter, max_iter_per_level=per_level)


def test_continuation_walks_the_schedule_and_budgets_levels():
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.1, alpha_min=2e-3)
    solver = ScriptedSolver([3, 9, 2, 1], ["converged"] * 4)
    res = _run(solver, schedule, max_iter=100, per_level=5)
    assert [(c[1], c[2]) for c in solver.calls] == list(schedule)
    assert [c[3] for c in solver.calls] == [5, 5, 5, 5]
    assert res.iterations == 3 + 5 + 2 + 1
    assert res.noise_reductions() == [3, 8, 10]
    assert res.status == "converged"


def test_total_budget_ends_the_schedule_with_max_iter():
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.1, alpha_min=2e-3)
    solver = ScriptedSolver([3, 9, 2, 1], ["converged"] * 4)
    res = _run(solver, schedule, max_iter=7, per_level=5)
    assert [c[3] for c in solver.calls] == [5, 4]
    assert res.iterations == 7 and res.status == "max_iter"


def test_diverged_level_stops_the_schedule():
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.1, alpha_min=2e-3)
    solver = ScriptedSolver([1, 1, 1, 1], ["converged", "diverged", "converged", "converged"])
    res = _run(solver, schedule, max_iter=100, per_level=5)
    assert len(solver.calls) == 2 and res.status == "diverged"
    assert np.all(np.isfinite(res.xs))
