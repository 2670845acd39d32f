"""Threads in one solve: the compiled sample loop splits a node's samples over a thread pool, and everything it
computes is bit-identical for any thread count (each thread has its own copy of the step, the sums run over the
samples in their order)."""

import dataclasses

import numpy as np
import pytest

import problems
from rs_ocp import IpoptOptions, Smoothing, solve
from rs_ocp import workers
from rs_ocp.backends import compiled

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
