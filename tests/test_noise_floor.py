"""The gradient's Monte-Carlo noise floor (independent half-sample replicas), the noise-aware stop and the
variance-driven sample count of the DDP backend."""

import numpy as np
import pytest

from rs_ocp import Smoothing, SmoothedDynamics, solve
from rs_ocp.schedule import FixedSchedule
from rs_ocp.solvers import DDPOptions
from rs_ocp.solvers.ddp import DDPSolver
from tests.conftest import lq_problem


def test_halves_split_the_samples_and_resize_keeps_them():
    problem = lq_problem()
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(5), 0.1, problem.horizon, 3, 0)
    a, b = model.halves()
    assert a.samples.shape[1] == 2 and b.samples.shape[1] == 3
    np.testing.assert_array_equal(np.concatenate([a.samples, b.samples], axis=1), model.samples)
    first = model.samples.copy()
    model.resize(8)
    assert model.samples.shape == (problem.horizon, 8, problem.nu) and model.smoothing.samples == 8
    np.testing.assert_array_equal(model.samples[:, :5], first)
    again = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(5), 0.1, problem.horizon, 3, 0)
    again.resize(8)
    np.testing.assert_array_equal(again.samples, model.samples)   # reproducible from (seed, level)
    model.resize(2)
    np.testing.assert_array_equal(model.samples, first[:, :2])
    assert SmoothedDynamics.true(problem.dynamics).halves() is None


def test_noise_floor_has_the_distribution_of_the_noise_of_q_u():
    """Linear dynamics, quadratic cost: the M-sample Q_u is q0 + L xi with xi Gaussian (V_xx does not depend
    on the samples), and (Q_u^A - Q_u^B) / 2 has exactly the law of Q_u - E[Q_u]; so the mean of the floor over
    draws equals the mean of ||Q_u - E Q_u||_inf (both are the inf-norm of the same Gaussian vector)."""
    problem = lq_problem()
    solver = DDPSolver(problem)
    us = 0.3 * np.random.default_rng(1).standard_normal((problem.horizon, problem.nu))
    qus, floors = [], []
    for draw in range(400):
        model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(4), 0.2, problem.horizon, draw, 0)
        policy = solver.backward(solver.linearize(model, us), 1e-9, us, keep_qu=True)
        assert policy.qu_inf == pytest.approx(np.max(np.abs(policy.qu)))
        qus.append(policy.qu)
        floors.append(solver.noise_floor(model, us, 1e-9))
        assert model.dynamics_evals == 2 * 4 * problem.horizon   # the replicas are counted
    qus = np.array(qus)
    exact = np.mean(np.max(np.abs(qus - qus.mean(axis=0)), axis=(1, 2)))
    assert np.mean(floors) == pytest.approx(exact, rel=0.08)
    assert np.mean(floors) > 3 * np.mean([solver.noise_floor(SmoothedDynamics.for_sub_problem(
        problem.dynamics, Smoothing(64), 0.2, problem.horizon, draw, 0), us, 1e-9) for draw in range(50)])


def test_noise_stop_ends_a_sub_problem_whose_precision_is_below_the_noise():
    problem = lq_problem()
    schedule = FixedSchedule(0.2, 1e-12)       # unreachable under per-iteration resampling
    plain = solve(problem, "ddp", Smoothing(4), schedule, seed=0, max_iter=40)
    assert plain.iterations == 40 and plain.extra["sub_problems"][0]["end"] == "budget"
    noisy = solve(problem, "ddp", Smoothing(4), schedule, seed=0, max_iter=40, options=DDPOptions(noise_stop=2.0))
    end = noisy.extra["sub_problems"][0]
    assert end["end"] == "noise" and noisy.iterations < 40
    assert end["qu_inf"] < 2.0 * end["noise_floor"] and end["qu_inf"] > 1e-12
    assert noisy.cost == pytest.approx(plain.cost, rel=1e-2)   # the iterations it saved changed nothing


def test_variance_driven_samples_grow_to_the_cap_when_alpha_is_below_the_noise():
    problem = lq_problem()
    schedule = FixedSchedule(0.2, 1e-12)
    result = solve(problem, "ddp", Smoothing(2, max_samples=16), schedule, seed=0, max_iter=30,
                   options=DDPOptions(noise_every=2))
    ms = [h.samples for h in result.history]
    assert ms[0] == 2 and max(ms) == 16 and ms == sorted(ms)      # doubled at each check, never above the cap
    checked = [h for h in result.history if np.isfinite(h.noise_floor)]
    assert len(checked) >= 4
    at_two = [h.noise_floor for h in checked if h.samples == 2]
    at_cap = [h.noise_floor for h in checked if h.samples == 16]
    assert np.mean(at_cap) < np.mean(at_two)       # more samples, less noise
    again = solve(problem, "ddp", Smoothing(2, max_samples=16), schedule, seed=0, max_iter=30,
                  options=DDPOptions(noise_every=2))
    np.testing.assert_array_equal(again.us, result.us)
    # every sample is counted: 2 linearizations (M and its halves) at each check
    fixed = solve(problem, "ddp", Smoothing(16), schedule, seed=0, max_iter=30)
    assert result.dynamics_evals < fixed.dynamics_evals * 1.5


def test_variance_driven_samples_shrink_back_when_alpha_is_far_above_the_noise():
    """A sub-problem that starts with the M the last one grew to (16), far from its optimum (||Q_u|| >> alpha
    >> the floor): M halves at the check, down to the least M."""
    problem = lq_problem()
    solver = DDPSolver(problem, DDPOptions(noise_every=1))
    solver._samples_carried = 16
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(2, max_samples=16), 1e-3, problem.horizon,
                                             0, 1, np.random.default_rng(0))
    records = []
    us = 5.0 * np.ones((problem.horizon, problem.nu))
    outcome = solver.solve_level(1, model, 1e-2, us, 10, 0, lambda r, *_: records.append(r) or False)
    assert outcome.status == "converged"
    assert records[0]["samples"] == 16 and records[0]["noise_floor"] < 1e-2 / 8
    assert model.smoothing.samples == 8 and solver._samples_carried == 8


@pytest.mark.parametrize("kwargs, match", [(dict(samples=4, max_samples=4), "max_samples"),
                                            (dict(samples=4, max_samples=1), "max_samples"),
                                            (dict(samples=4, max_samples=2.5), "max_samples")])
def test_bad_max_samples_named(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        Smoothing(**kwargs)


def test_variance_driven_samples_refused_by_ipopt_and_bad_noise_options_named():
    with pytest.raises(ValueError, match="max_samples"):
        solve(lq_problem(), "ipopt", Smoothing(4, max_samples=8))
    with pytest.raises(ValueError, match="noise_stop"):
        DDPOptions(noise_stop=-1.0)
    with pytest.raises(ValueError, match="noise_every"):
        DDPOptions(noise_every=0)
