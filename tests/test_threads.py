"""Threads in one solve: the compiled sample loop splits a node's samples over a thread pool (whole nodes at given
states, and the true rollout beside the line search's), and everything it computes is bit-identical for any
thread count (each thread has its own copy of the step, the sums run over the samples in their order)."""

import dataclasses
import os
import signal
import threading

import numpy as np
import pytest

import problems
from rs_ocp import ControlScaling, DDPOptions, IpoptOptions, Smoothing, TimeShift, solve
from rs_ocp import workers
from rs_ocp.backends import compiled
from rs_ocp.backends.base import Bounds, Policy

pytestmark = pytest.mark.skipif(not compiled.available(), reason="the compiled core is not built")


def estimates(backend, threads, x0, us, z, eps, zero_order=False):
    backend.set_threads(threads)
    xs, rolled = backend.smoothed_rollout(x0, us, z, eps, zero_order, True, True)
    at = backend.smoothed(xs[:-1], us, z, eps, zero_order, True, True)
    return [xs] + [a for e in (rolled, at) for a in dataclasses.astuple(e) if a is not None]


@pytest.mark.parametrize("name, samples", [("cube-lift", 4), ("quadrotor-takeoff", 5), ("solo-leg-jump", 3),
                                           ("cartpole-friction", 1)])
@pytest.mark.parametrize("zero_order", [False, True])
def test_the_smoothed_estimates_are_bit_identical_for_any_thread_count(name, samples, zero_order):
    problem = problems.make(name, horizon=12)
    backend = problem.dynamics.backend
    rng = np.random.default_rng(3)
    eps = problem.with_defaults().defaults.schedule.eps0
    us = problem.initial_controls() + eps * rng.standard_normal((12, problem.nu))
    z = rng.standard_normal((12, samples, problem.nu))
    one = estimates(backend, 1, problem.x0, us, z, eps, zero_order)
    assert np.all(np.isfinite(one[0]))
    for threads in (2, 3):
        many = estimates(backend, threads, problem.x0, us, z, eps, zero_order)
        assert len(many) == len(one)
        for a, b in zip(one, many):
            assert np.array_equal(a, b, equal_nan=True), threads
    backend.set_threads(1)


def line_search_case(name, horizon, seed, k_scale):
    """A problem's compiled DDP passes and a random policy around noisy controls: (problem, passes, eps, us,
    the true rollout of us, policy)."""
    problem = problems.make(name, horizon=horizon)
    backend = problem.dynamics.backend
    rng = np.random.default_rng(seed)
    eps = problem.with_defaults().defaults.schedule.eps0
    us = problem.initial_controls() + eps * rng.standard_normal((horizon, problem.nu))
    policy = Policy(k_scale * eps * rng.standard_normal((horizon, problem.nu)),
                    0.01 * rng.standard_normal((horizon, problem.nu, backend.state.ndx)), 0.0, 0.0, 0.0, None)
    lower = problem.u_lower if problem.u_lower is not None else np.full(problem.nu, -np.inf)
    upper = problem.u_upper if problem.u_upper is not None else np.full(problem.nu, np.inf)
    passes = backend.ddp_passes(problem, Bounds(problem.u_lower is not None, lower, upper))
    return problem, passes, eps, us, problem.rollout(us), policy


@pytest.mark.parametrize("name", ["cube-lift", "quadrotor-takeoff"])
def test_the_true_rollout_beside_the_line_search_is_the_true_rollout_of_its_controls(name):
    problem, passes, eps, us, xs_ref, policy = line_search_case(name, 12, 5, 0.1)
    backend = problem.dynamics.backend
    z = np.random.default_rng(6).standard_normal((12, 4, problem.nu))
    backend.set_threads(1)
    one = passes.forward_beside_true(xs_ref, us, policy, 0.5, z, eps)
    assert one[4] is None   # one thread: the line search rolls the true dynamics out itself, when it must
    backend.set_threads(2)
    two = passes.forward_beside_true(xs_ref, us, policy, 0.5, z, eps)
    backend.set_threads(1)
    for a, b in zip(one[:4], two[:4]):
        assert np.array_equal(a, b)
    assert np.all(np.isfinite(two[4]))
    assert np.array_equal(two[4], problem.rollout(two[1]))


@pytest.mark.parametrize("name", ["cube-lift", "quadrotor-takeoff", "solo-leg-jump"])
def test_the_true_line_search_rolls_its_step_lengths_out_at_once_as_one_after_the_other(name):
    problem, passes, eps, us, xs_ref, policy = line_search_case(name, 15, 7, 1.0)
    backend = problem.dynamics.backend
    z, steps = np.zeros((15, 1, problem.nu)), (1.0, 0.5, 0.25)
    backend.set_threads(1)
    assert passes.line_search_width(0.0) == 1
    one = [passes.forward_beside_true(xs_ref, us, policy, a, z, 0.0) for a in steps]
    backend.set_threads(2)
    assert passes.line_search_width(0.0) == 2 and passes.line_search_width(eps) == 1
    two = passes.forward_steps(xs_ref, us, policy, steps, z, 0.0)
    backend.set_threads(1)
    assert len(two) == 3
    for a, b in zip(one, two):
        for x, y in zip(a, b):
            assert (x is None and y is None) or np.array_equal(x, y, equal_nan=True)
    assert all(np.isfinite(r[2]) for r in one)


def strip(result):
    return (result.us, result.xs, result.cost, result.status, result.iterations,
            [dataclasses.replace(r, time=0.0) for r in result.history])


@pytest.mark.parametrize("method", ["ddp", "ipopt"])
def test_a_solve_on_two_threads_returns_the_result_of_one(method):
    problem = problems.make("cube-lift", horizon=30)
    kwargs = dict(method=method, smoothing=Smoothing(4), seed=1, max_iter=8)
    if method == "ipopt":
        kwargs["options"] = IpoptOptions()
    one = solve(problem, threads=1, **kwargs)
    two = solve(problem, threads=2, **kwargs)
    assert one.extra["threads"] == 1 and two.extra["threads"] == 2
    for a, b in zip(strip(one), strip(two)):
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b


def test_threads_are_refused_where_they_cannot_run():
    problem = problems.make("pendulum-friction", horizon=10)
    with pytest.raises(ValueError, match="threads must be >= 1"):
        solve(problem, threads=0)
    with pytest.raises(ValueError, match="threads=2: the reference backend runs the sample loop on one thread"):
        solve(problem, threads=2, backend="reference")
    cube = problems.make("cube-lift", horizon=10)
    cube.dynamics.configure_solver(warm_start="previous")
    with pytest.raises(ValueError, match="threads=2: warm_start='previous'"):
        solve(cube, threads=2)
    assert solve(cube, max_iter=1).extra["threads"] == 1   # the default takes one thread there


class _Probe:
    label = "probe"

    def execute(self):
        return workers.default_threads()


def test_a_solve_defaults_to_the_machines_cores_but_to_one_thread_within_a_task_of_a_job():
    assert workers.default_threads() == workers.machine_cores()
    assert workers._execute(_Probe()) == 1
    assert workers.default_threads() == workers.machine_cores()
    problem = problems.make("cube-lift", horizon=10)
    assert solve(problem, max_iter=1).extra["threads"] == workers.machine_cores()


def jacobians_along(problem, passes, xs_ref, us, policy, z, eps, threads, steps=(1.0, 0.5)):
    """The line search's rollouts of ``steps`` on ``threads`` threads (one after the other on one), then the
    smoothed Jacobians along each: [(rollout, estimates, contact steps the estimates solved)]."""
    backend = problem.dynamics.backend
    backend.set_threads(threads)
    rolled = passes.forward_steps(xs_ref, us, policy, steps, z, eps) if threads > 1 else \
        [passes.forward_beside_true(xs_ref, us, policy, a, z, eps) for a in steps]
    out = []
    for r in (rolled[-1], rolled[0]) if threads > 1 else (rolled[-1],):   # a rollout on each thread's trace
        before = backend.contact_counts().steps
        est = backend.smoothed(r[0][:-1], r[1], z, eps, False, True, True)
        out.append((r, dataclasses.astuple(est), backend.contact_counts().steps - before))
    backend.set_threads(1)
    return out


@pytest.mark.parametrize("name, samples, noisy", [("quadrotor-takeoff", 1, False), ("solo-leg-jump", 1, False),
                                                  ("cube-lift", 3, True)])
def test_the_jacobians_along_the_line_searchs_rollout_reuse_its_solves_bit_for_bit(name, samples, noisy):
    """Classical DDP (eps = 0) linearizes along the rollout its line search has just taken: the compiled sample
    loop reuses that rollout's solves (Smoother's traces) and gives the Jacobians that solving the steps again
    gives, bit for bit, on one and two threads, solving no step; a rollout at other controls, or a step changed
    since (configure_solver), is solved again; a smoothed rollout (frozen samples) is not traced."""
    n = 15
    problem, passes, eps, us, xs_ref, policy = line_search_case(name, n, 8, 0.3)
    backend, core = problem.dynamics.backend, problem.dynamics.backend.core
    eps = eps if noisy else 0.0
    z = np.random.default_rng(9).standard_normal((n, samples, problem.nu)) if noisy else np.zeros((n, 1, problem.nu))
    core.reuse_traces = False
    again = jacobians_along(problem, passes, xs_ref, us, policy, z, eps, 1)
    core.reuse_traces = True
    reused = jacobians_along(problem, passes, xs_ref, us, policy, z, eps, 1)
    assert again[0][2] == n * samples and reused[0][2] == (n * samples if noisy else 0)
    for a, b in zip(again[0][1], reused[0][1]):
        assert (a is None and b is None) or np.array_equal(a, b, equal_nan=True)
    if not noisy:   # the step lengths at once: each thread traces its own rollout
        two = jacobians_along(problem, passes, xs_ref, us, policy, z, eps, 2)
        assert [solved for *_, solved in two] == [0, 0]
        for a, b in zip(reused[0][1], two[0][1]):
            assert (a is None and b is None) or np.array_equal(a, b, equal_nan=True)
    if noisy:
        return
    # the first of two rollouts: only its nodes at the second's state and control (a control at its bound) reused
    r = passes.forward_beside_true(xs_ref, us, policy, 1.0, z, eps)
    last = passes.forward_beside_true(xs_ref, us, policy, 0.25, z, eps)
    shared = sum(np.array_equal(r[0][t], last[0][t]) and np.array_equal(r[1][t], last[1][t]) for t in range(n))
    assert shared < n
    before = backend.contact_counts().steps
    backend.smoothed(r[0][:-1], r[1], z, eps, False, True, True)
    assert backend.contact_counts().steps - before == (n - shared) * samples
    # after the step changed, every node solved again
    r = passes.forward_beside_true(xs_ref, us, policy, 1.0, z, eps)
    problem.dynamics.configure_solver(tol=problem.dynamics.tol)
    before = backend.contact_counts().steps
    backend.smoothed(r[0][:-1], r[1], z, eps, False, True, True)
    assert backend.contact_counts().steps - before == n * samples


def test_a_solve_reusing_the_line_searchs_solves_returns_the_result_of_solving_again():
    """RDDP and the time-shift search's classical DDP polishes on the quadrotor, with the traces reused and
    without: the same Result, fewer contact solves (the polishes' linearizations solve nothing)."""
    problem = problems.make("quadrotor-takeoff", horizon=40)
    core = problem.dynamics.backend.core
    runs = []
    for reuse in (False, True):
        core.reuse_traces = reuse
        runs.append(solve(problem, smoothing=Smoothing(), seed=1, threads=1))
    core.reuse_traces = True
    for a, b in zip(strip(runs[0]), strip(runs[1])):
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
    assert runs[0].extra["time_shift"]["iterations"] >= 10
    counts = [r.extra["contact_solve"] for r in runs]
    assert counts[1]["steps"] < counts[0]["steps"]


def test_a_searchs_polishes_on_two_threads_return_the_results_of_one_after_another():
    """The time-shift and control-scaling searches after RDDP on the cube: with 2 threads each batch of
    candidates is polished concurrently, one polish a thread on a copy of the problem; the Result, the searches'
    records and the contact solves counted are those of one thread, bit for bit."""
    problem = problems.make("cube-lift", horizon=30)
    options = DDPOptions(time_shift=TimeShift(shifts=(-3, 6), step=3, max_iter=6),
                         control_scaling=ControlScaling(scales=(0.5, 1.25), max_iter=4, rounds=2))
    runs = [solve(problem, smoothing=Smoothing(4), seed=1, max_iter=6, options=options, threads=t) for t in (1, 2)]
    for a, b in zip(strip(runs[0]), strip(runs[1])):
        assert np.array_equal(a, b) if isinstance(a, np.ndarray) else a == b
    for name in ("time_shift", "control_scaling"):
        one, two = (dict(r.extra[name], wall_time=0.0, contact_solve_on_copies=None) for r in runs)
        assert one == two and len(one["candidates"]) >= 4
        assert runs[0].extra[name]["contact_solve_on_copies"] is None   # one thread: no copies
        assert runs[1].extra[name]["contact_solve_on_copies"]["steps"] > 0   # two: the batches ran on copies
    assert runs[0].extra["contact_solve"] == runs[1].extra["contact_solve"]
    assert runs[0].dynamics_evals == runs[1].dynamics_evals


def test_a_problems_independent_copy_shares_no_state_that_a_solve_changes():
    problem = problems.make("quadrotor-takeoff", horizon=20, constrained=True)
    problem.dynamics.backend.core.reuse_traces = False
    twin = problem.independent_copy()
    assert twin.dynamics is not problem.dynamics and twin.dynamics.backend.core is not problem.dynamics.backend.core
    assert twin.dynamics.backend.core.reuse_traces is False
    assert twin.terminal_cost.data is not problem.terminal_cost.data
    assert all(a is not b for a, b in zip(twin.constraints, problem.constraints))
    us = np.full((problem.horizon, problem.nu), 4.0)   # a take-off
    assert np.array_equal(problem.true_evaluation(us)[0], twin.true_evaluation(us)[0])


@pytest.mark.parametrize("threads", [1, 2])
def test_a_ctrl_c_during_a_search_stops_it_and_the_solve_returns_the_best_so_far_as_stopped(monkeypatch, threads):
    """SIGINT while the time-shift search's first batch is being polished (on one thread, or one polish a thread
    on two): the polishes in flight stop at the end of their iteration, none starts after them, and the solve
    returns the best polished so far with status "stopped", instead of raising."""
    from rs_ocp.solvers import polish_search

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)   # as in a terminal
    original, batches = polish_search.Polishes.run_all, []

    def interrupted(self, starts, budget):
        if not batches:   # the first batch: a Ctrl-C once its polishes are under way
            threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
        batches.append(len(starts))
        return original(self, starts, budget)

    monkeypatch.setattr(polish_search.Polishes, "run_all", interrupted)
    problem = problems.make("double-pendulum-friction")   # its polishes from 3 RDDP iterations: 33-189 iterations
    options = DDPOptions(time_shift=TimeShift(shifts=(0, 3), step=1, max_iter=300))
    try:
        stopped = solve(problem, smoothing=Smoothing(2), seed=0, max_iter=3, options=options, threads=threads)
    finally:
        signal.signal(signal.SIGINT, previous)
    batches_stopped = list(batches)
    whole = solve(problem, smoothing=Smoothing(2), seed=0, max_iter=3, options=options, threads=threads)
    assert batches_stopped == [4]   # the refinement around the best never started
    assert stopped.status == "stopped" and stopped.extra["interrupted"] == "SIGINT"
    search = stopped.extra["time_shift"]
    assert search["interrupted"] == "SIGINT" and search["iterations"] < whole.extra["time_shift"]["iterations"] / 2
    assert whole.status != "stopped" and whole.extra["time_shift"]["interrupted"] is None
    assert np.isfinite(stopped.cost) and stopped.iterations == 3 + search["iterations"]


@pytest.mark.parametrize("threads", [1, 2])
def test_a_search_stopped_before_a_batch_still_polishes_its_first_candidate_for_one_iteration(threads):
    """A signal that came before the batch (a SIGTERM pending in a job): the batch's first polish runs one
    iteration, the others none, so a search always has a candidate to return."""
    from rs_ocp.solvers.polish_search import Polishes

    problem = problems.make("cube-lift", horizon=20)
    with Polishes(problem, None, threads) as polishes:
        polishes.interrupt.requested = True
        results = polishes.run_all([problem.initial_controls()] * 3, 5)
    assert len(results) == 1 and results[0].iterations == 1 and polishes.interrupted == "SIGINT"
