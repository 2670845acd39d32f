"""Noise schedules and the outer loop that walks them."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import AdaptiveSchedule, FixedSchedule, NoSmoothing, Smoothing
from rs_ocp.solvers import make_schedule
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


def test_polish_ends_the_adaptive_sequence_with_the_true_problem():
    kwargs = dict(eps0=1.0, alpha0=1e-2, eps_min=0.1, alpha_min=2e-3)
    assert list(AdaptiveSchedule(**kwargs, polish=True)) == list(AdaptiveSchedule(**kwargs)) + [(0.0, 2e-3)]
    with pytest.raises(TypeError, match="polish"):
        AdaptiveSchedule(**kwargs, polish=1)


def test_the_default_adaptive_schedule_carries_the_problems_redraws_and_polish():
    base = lq_problem()
    own = dataclasses.replace(base.defaults.schedule, redraws=2, polish=True)
    tuned = dataclasses.replace(base, defaults=dataclasses.replace(base.defaults, schedule=own))
    schedule = make_schedule(tuned, "adaptive")
    assert schedule.redraws == 2 and list(schedule)[-1] == (0.0, base.defaults.schedule.alpha_min)
    assert make_schedule(base, "adaptive").redraws == 0 and list(make_schedule(base, "adaptive"))[-1][0] > 0


def test_a_methods_own_noise_start_replaces_the_shared_one_for_that_method_only():
    base = lq_problem()
    shared = base.defaults.schedule
    own = dataclasses.replace(base.defaults, ipopt=rs_ocp.MethodDefaults(eps0=shared.eps0 / 8))
    tuned = dataclasses.replace(base, defaults=own)
    assert make_schedule(tuned, "adaptive", "ipopt").eps0 == shared.eps0 / 8
    assert list(make_schedule(tuned, "fixed", "ipopt")) == [(shared.eps0 / 8, shared.alpha_min)]
    assert make_schedule(tuned, "adaptive", "ddp") == make_schedule(base, "adaptive", "ddp")
    assert list(make_schedule(tuned, "fixed", "ddp")) == [(shared.eps0, shared.alpha_min)]
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="eps0"):
            rs_ocp.MethodDefaults(eps0=bad)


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
    (dict(eps0=1.0, alpha0=1.0, eps_min=0.1, alpha_min=0.1, redraws=-1), "redraws"),
    (dict(eps0=1.0, alpha0=1.0, eps_min=0.1, alpha_min=0.1, redraw_tol=1.0), "redraw_tol"),
])
def test_bad_schedule_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        AdaptiveSchedule(**kwargs)


def test_negative_fixed_noise_rejected():
    with pytest.raises(ValueError, match="eps"):
        FixedSchedule(-0.1, 1e-3)


class ScriptedSolver:
    """Stands in for a backend: records the sub-problems it is asked to solve, takes `iters[k]` iterations."""

    resample = "sub-problem"
    finish_last = False

    def __init__(self, iters, statuses):
        self.iters, self.statuses, self.calls = iters, statuses, []

    def solve_level(self, level, model, alpha, us, budget, min_iter, log):
        eps = model.eps
        self.calls.append((level, eps, alpha, budget, min_iter))
        n = min(self.iters[level], budget)
        for _ in range(n):
            log(dict(level=level, eps=eps, alpha=alpha, smoothed_cost=1.0, true_cost=1.0, qu_inf=alpha,
                     step=1.0, reg=0.0))
        return LevelOutcome(us, self.statuses[level] if n == self.iters[level] else "max_iter")


def _run(solver, schedule, max_iter, per_level):
    problem = lq_problem()
    return run_continuation(problem, schedule, solver, problem.initial_controls(), method="scripted",
                            smoothing=Smoothing(4), seed=0, max_iter=max_iter, max_iter_per_level=per_level)


def test_continuation_walks_the_schedule_and_budgets_levels():
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.1, alpha_min=2e-3)
    solver = ScriptedSolver([3, 9, 2, 1], ["converged"] * 4)
    res = _run(solver, schedule, max_iter=100, per_level=5)
    assert [(c[1], c[2]) for c in solver.calls] == list(schedule)
    assert [c[3] for c in solver.calls] == [5, 5, 5, 5]
    assert res.iterations == 3 + 5 + 2 + 1
    assert res.sub_problem_starts() == [3, 8, 10]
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


class ControlsSolver(ScriptedSolver):
    """A scripted backend that returns, for the k-th sub-problem it solves, the controls outputs[k](us)."""

    def __init__(self, outputs):
        super().__init__([1] * len(outputs), ["converged"] * len(outputs))
        self.outputs, self.starts = outputs, []

    def solve_level(self, level, model, alpha, us, budget, min_iter, log):
        self.starts.append(us.copy())
        super().solve_level(level, model, alpha, us, budget, min_iter, log)
        return LevelOutcome(self.outputs[level](us), "converged")


class DivergingSolver(ControlsSolver):
    """ControlsSolver whose last sub-problem diverges, returning outputs[-1](us)."""

    def solve_level(self, level, model, alpha, us, budget, min_iter, log):
        outcome = super().solve_level(level, model, alpha, us, budget, min_iter, log)
        if level == len(self.outputs) - 1:
            return LevelOutcome(outcome.us, "diverged", f"sub-problem {level}: the rollout is not finite")
        return outcome


@pytest.mark.parametrize("last", ["nan", "finite"])
def test_a_diverged_sub_problem_returns_the_last_controls_with_a_finite_true_rollout(last):
    """Nothing computed is lost: when the diverged sub-problem's controls roll out to NaN, the result holds the
    controls it started from (the previous sub-problem's solution), with status 'diverged'; controls that
    still roll out finite are returned as they are."""
    problem = lq_problem()
    solved = rs_ocp.solve(problem, schedule="none").us
    broken = np.full_like(solved, np.nan) if last == "nan" else solved + 0.5
    solver = DivergingSolver([lambda us: solved, lambda us: broken])
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.5, alpha_min=2e-3)
    res = _run(solver, schedule, max_iter=100, per_level=5)
    assert res.status == "diverged" and len(solver.calls) == 2
    if last == "nan":
        np.testing.assert_array_equal(res.us, solved)
        assert np.isfinite(res.cost) and "started from" in res.message
    else:
        np.testing.assert_array_equal(res.us, broken)
        assert "started from" not in res.message


def test_a_sub_problem_that_does_not_improve_on_the_start_is_redrawn_from_its_start():
    problem = lq_problem()
    u0 = problem.initial_controls()
    start_cost = problem.true_cost(u0)
    optimum = rs_ocp.solve(problem, schedule="none").us
    worse, better = u0 + 1.0, lambda us: optimum
    assert problem.true_cost(worse) > start_cost > problem.true_cost(optimum)
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.3, alpha_min=2e-3, warmup_iters=3, redraws=2)
    # sub-problem 0 ends worse than the start, its redraw (1) ends where it started, the second redraw (2)
    # improves: the schedule then goes on at a smaller noise from that solution
    solver = ControlsSolver([lambda us: worse, lambda us: us, better, better, better])
    res = _run(solver, schedule, max_iter=100, per_level=5)
    assert [(c[0], c[1], c[4]) for c in solver.calls] == [(0, 1.0, 3), (1, 1.0, 3), (2, 1.0, 3), (3, 0.5, 1),
                                                          (4, 0.25, 1)]
    for k in (1, 2):    # a redraw starts from the controls its sub-problem started from, not from its output
        np.testing.assert_array_equal(solver.starts[k], u0)
    np.testing.assert_array_equal(solver.starts[3], optimum)
    assert res.sub_problem_starts() == [1, 2, 3, 4]
    np.testing.assert_allclose(res.us, optimum)


def test_redraws_are_capped_and_off_by_default():
    stays = [lambda us: us] * 8
    capped = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.3, alpha_min=2e-3, redraws=2)
    solver = ControlsSolver(stays)
    _run(solver, capped, max_iter=100, per_level=5)
    assert [c[1] for c in solver.calls] == [1.0, 1.0, 1.0, 0.5, 0.25]
    solver = ControlsSolver(stays)
    _run(solver, AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.3, alpha_min=2e-3), max_iter=100, per_level=5)
    assert [c[1] for c in solver.calls] == [1.0, 0.5, 0.25]
    assert not FixedSchedule(0.3, 1e-4).redraw(1.0, 2.0, 0)


def test_redraw_rule_reads_the_relative_improvement():
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.3, alpha_min=2e-3, redraws=1, redraw_tol=0.1)
    assert schedule.redraw(10.0, 9.5, 0) and schedule.redraw(10.0, 11.0, 0) and schedule.redraw(10.0, np.nan, 0)
    assert not schedule.redraw(10.0, 8.9, 0)
    assert not schedule.redraw(10.0, 9.5, 1)     # cap reached


def test_the_polish_gets_the_rest_of_the_budget_and_is_never_redrawn():
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.3, alpha_min=2e-3, redraws=1, polish=True)
    solver = ControlsSolver([lambda us: us] * 6)     # no sub-problem improves on the start
    res = _run(solver, schedule, max_iter=100, per_level=5)
    # sub-problem 0 is redrawn once (the cap); the true problem (eps = 0) ends no better, yet is not redrawn
    assert [(c[1], c[3]) for c in solver.calls] == [(1.0, 5), (1.0, 5), (0.5, 5), (0.25, 5), (0.0, 96)]
    assert res.history[-1].eps == 0.0


@pytest.mark.parametrize("later", ["worse", "better"])
def test_the_polish_starts_from_the_best_true_iterate_seen(later):
    """A smaller noise can move the iterate away from a better true trajectory that a larger noise had found:
    the polish (classical DDP on the true problem) then starts from that better one, and says so; where the
    last smoothed solution is the best, from it."""
    problem = lq_problem()
    optimum = rs_ocp.solve(problem, schedule="none").us
    found = optimum + 0.05                                   # sub-problem 0's solution, near the optimum
    last = found + (1.0 if later == "worse" else -0.04)      # sub-problem 1's: farther from, or nearer to it
    assert (problem.true_cost(last) > problem.true_cost(found)) == (later == "worse")
    schedule = AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=0.6, alpha_min=2e-3, polish=True)
    levels = len(list(schedule))
    solver = ControlsSolver([lambda us: found] + [lambda us: last] * (levels - 2) + [lambda us: us])
    res = _run(solver, schedule, max_iter=100, per_level=5)
    assert [c[1] for c in solver.calls][-1] == 0.0 and len(solver.calls) == levels
    np.testing.assert_array_equal(solver.starts[-1], found if later == "worse" else last)
    polish = res.extra["sub_problems"][-1]
    assert polish.get("started_from") == ("the end of sub-problem 0" if later == "worse" else None)


def test_polish_takes_a_coarse_schedule_to_a_stationary_point_of_the_true_problem():
    p = problems.make("pendulum-friction")   # dry friction 1 N m; the noise stops at 1.5 N m, not 0.01
    results = {}
    for polish in (False, True):
        schedule = AdaptiveSchedule(eps0=12.0, alpha0=6e-3, eps_min=1.0, alpha_min=1e-3, warmup_iters=12,
                                    polish=polish)
        results[polish] = rs_ocp.solve(p, smoothing=rs_ocp.Smoothing(samples=4), schedule=schedule, seed=0,
                                       max_iter=150, max_iter_per_level=10)
    coarse, polished = results[False], results[True]
    assert coarse.history[-1].eps == 1.5 and polished.history[-1].eps == 0.0
    # the smoothed sub-problems are the same (same seed and levels); the polish starts from their solution
    assert [r.true_cost for r in polished.history[:coarse.iterations]] == [r.true_cost for r in coarse.history]
    assert polished.status == "converged" and polished.history[-1].qu_inf < 1e-3
    assert polished.cost < coarse.cost - 0.01 and polished.success and not coarse.success


def test_a_sigterm_between_two_solves_of_a_job_stops_the_next_one_or_is_delivered_again():
    """Within a job (stop_on_sigterm) a SIGTERM that comes while no solve runs (a result being saved) is not
    the default death: the next solve stops on it before its first iteration, saved as stopped; one that no
    solve takes up reaches the handler outside the job when the job ends."""
    import os
    import signal

    from rs_ocp.solvers._continuation import stop_on_sigterm

    problem = lq_problem()
    received = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: received.append(signum))
    try:
        with stop_on_sigterm():
            os.kill(os.getpid(), signal.SIGTERM)
            res = rs_ocp.solve(problem, smoothing=Smoothing(4), seed=0)
        assert res.status == "stopped" and res.extra["interrupted"] == "SIGTERM" and res.iterations == 0
        assert received == []                           # taken up by the solve
        with stop_on_sigterm():
            os.kill(os.getpid(), signal.SIGTERM)       # no solve after it
            assert received == []
        assert received == [signal.SIGTERM]
        assert rs_ocp.solve(problem, smoothing=Smoothing(4), seed=0).status != "stopped"   # nothing left over
    finally:
        signal.signal(signal.SIGTERM, previous)
