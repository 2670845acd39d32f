"""Monte-Carlo smoothing estimators against closed forms."""

import numpy as np
import pytest

import rs_ocp
from rs_ocp import SmoothedDynamics, Smoothing


def layer(dynamics, smoothing, eps, seed, horizon=1):
    """The smoothed dynamics of one frozen sub-problem (samples from default_rng((seed, 0)))."""
    return SmoothedDynamics.for_sub_problem(dynamics, smoothing, eps, horizon, seed, 0)


def gaussian_expectation(g, points: int = 80) -> float:
    """E[g(Z)], Z ~ N(0, 1), by Gauss-Hermite quadrature (exact for polynomials of degree < 2 points)."""
    z, w = np.polynomial.hermite_e.hermegauss(points)
    return float(np.sum(w * g(z)) / np.sqrt(2.0 * np.pi))


@pytest.mark.parametrize("estimator", ["first-order", "zero-order"])
@pytest.mark.parametrize("u0,eps", [(0.3, 0.5), (1.2, 1.0), (-2.0, 0.2)])
def test_estimators_match_closed_form_within_their_true_spread(sine, estimator, u0, eps):
    """x+ = sin(u): E[sin(u + eps Z)] = exp(-eps^2/2) sin u and its derivative exp(-eps^2/2) cos u. The
    tolerance is 4 standard deviations of an M-sample mean, the spread of each estimator's sample computed by
    quadrature (not from the estimate under test), and the estimate's own standard errors must equal it."""
    m = 20000
    est = layer(sine, Smoothing(samples=m, estimator=estimator), eps, 1).estimate(0, np.zeros(1), np.array([u0]))
    damping = np.exp(-eps**2 / 2)

    def spread(g, mean):
        return np.sqrt(max(gaussian_expectation(lambda z: g(z) ** 2) - mean**2, 0.0) / m)

    value, gradient = damping * np.sin(u0), damping * np.cos(u0)
    value_sd = spread(lambda z: np.sin(u0 + eps * z), value)
    if estimator == "first-order":
        grad_sd = spread(lambda z: np.cos(u0 + eps * z), gradient)
    else:
        grad_sd = spread(lambda z: (np.sin(u0 + eps * z) - np.sin(u0)) * z / eps, gradient)
    assert abs(est.x_next[0, 0] - value) < 4 * value_sd
    assert abs(est.fu[0, 0, 0] - gradient) < 4 * grad_sd
    assert est.x_stderr[0, 0] == pytest.approx(value_sd, rel=0.05)
    assert est.fu_stderr[0, 0, 0] == pytest.approx(grad_sd, rel=0.05)


def test_estimator_is_biased_away_from_unsmoothed_value(sine):
    """The smoothed value is exp(-eps^2/2) sin(u), measurably different from sin(u) at eps = 1."""
    est = layer(sine, Smoothing(samples=20000), 1.0, 2).estimate(0, np.zeros(1), np.array([1.0]))
    assert abs(est.x_next[0, 0] - np.sin(1.0)) > 20 * est.x_stderr[0, 0]


@pytest.mark.parametrize("estimator", ["first-order", "zero-order"])
def test_node_trajectory_and_full_estimates_agree(sine, estimator):
    """step, linearize, estimate, evaluate and rollout are one estimate, bit for bit."""
    model = layer(sine, Smoothing(samples=7, estimator=estimator), 0.3, 3, horizon=3)
    us = np.array([[0.4], [-0.2], [1.1]])
    xs, roll = model.rollout(np.zeros(1), us)
    at = model.evaluate(xs[:-1], us)
    for t in range(3):
        full = model.estimate(t, xs[t], us[t])
        x_next, fx, fu = model.linearize(t, xs[t], us[t])
        for value in (x_next, roll.x_next[t], at.x_next[t], full.x_next[0], model.step(t, xs[t], us[t])):
            np.testing.assert_array_equal(value, xs[t + 1])
        for value in (roll.fu[t], at.fu[t], full.fu[0]):
            np.testing.assert_array_equal(value, fu)


def test_evaluations_are_counted_per_sample(sine):
    model = layer(sine, Smoothing(samples=5, estimator="zero-order"), 0.3, 0, horizon=4)
    model.rollout(np.zeros(1), np.zeros((4, 1)), derivatives=True)
    assert (model.dynamics_evals, model.jacobian_evals) == (4 * 6, 4 * 5)   # + the nominal of the estimator
    model.step(0, np.zeros(1), np.zeros(1))
    assert model.dynamics_evals == 4 * 6 + 5
    true = SmoothedDynamics.true(sine)
    true.linearize(0, np.zeros(1), np.zeros(1))
    assert (true.dynamics_evals, true.jacobian_evals) == (1, 1)


def test_the_true_dynamics_are_the_same_interface(sine):
    model = SmoothedDynamics.for_sub_problem(sine, Smoothing(samples=4), 0.0, 3, 0, 0)
    assert model.is_true and not model.resamples
    x_next, fx, fu = model.linearize(0, np.zeros(1), np.array([0.4]))
    assert x_next[0] == np.sin(0.4) and fu[0, 0] == np.cos(0.4)
    assert np.isnan(model.estimate(0, np.zeros(1), np.array([0.4])).x_stderr).all()


def test_frozen_samples_are_common_random_numbers_and_resampling_draws_per_iteration(sine):
    smoothing = Smoothing(samples=4)
    a, b = layer(sine, smoothing, 0.5, 5, horizon=3), layer(sine, smoothing, 0.5, 5, horizon=3)
    np.testing.assert_array_equal(a.samples, b.samples)
    a.next_iteration()    # frozen: nothing changes
    np.testing.assert_array_equal(a.samples, b.samples)
    assert a.step(1, np.zeros(1), np.array([0.1]))[0] == b.step(1, np.zeros(1), np.array([0.1]))[0]
    rng = np.random.default_rng(7)
    resampled = SmoothedDynamics.for_sub_problem(sine, smoothing, 0.5, 3, 5, 0, rng=rng)
    assert resampled.resamples
    resampled.next_iteration()
    first = resampled.samples.copy()
    resampled.next_iteration()
    assert not np.array_equal(first, resampled.samples)
    np.testing.assert_array_equal(first, smoothing.draw(np.random.default_rng(7), 3, 1))


def test_single_sample_has_undefined_standard_error(sine):
    est = SmoothedDynamics(sine, Smoothing(samples=1), 0.5, np.ones((1, 1, 1))).estimate(0, np.zeros(1),
                                                                                      np.array([0.1]))
    assert np.isnan(est.x_stderr[0, 0])


def test_a_rollout_that_overflows_stops_with_nan():
    dyn = rs_ocp.LinearDynamics(np.array([[1e200]]), np.eye(1))
    model = SmoothedDynamics.true(dyn)
    xs, est = model.rollout(np.ones(1), np.zeros((4, 1)))
    assert np.isfinite(xs[1]).all() and np.isnan(xs[3]).all() and np.isnan(est.fx[3]).all()


def test_negative_noise_rejected(sine):
    with pytest.raises(ValueError, match="eps"):
        SmoothedDynamics(sine, Smoothing(), -0.1, np.zeros((1, 4, 1)))


@pytest.mark.parametrize("samples", [0, -3])
def test_samples_below_one_rejected(samples):
    with pytest.raises(ValueError, match="samples"):
        Smoothing(samples=samples)


def test_samples_must_be_integer():
    with pytest.raises(TypeError, match="samples"):
        Smoothing(samples=2.5)


def test_unknown_estimator_rejected():
    with pytest.raises(ValueError, match="estimator"):
        Smoothing(estimator="second-order")


def flying_cube():
    """cube-lift's cube 1 m up, moving and turning: no corner near the ground, so its step is linear in the force
    u (the corners' contacts are inactive), and the smoothed mean over samples z is the step at u + eps mean(z)."""
    import problems

    problem = problems.make("cube-lift")
    x = problem.x0.copy()
    x[2] += 1.0
    x[7:] = [0.3, -0.2, 0.1, 0.5, -0.4, 0.2]
    return problem, x


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_the_smoothed_layer_is_the_closed_form_where_the_step_is_linear_in_u(backend):
    problem, x = flying_cube()
    dyn = problem.on_backend(backend).dynamics
    layer_ = SmoothedDynamics.for_sub_problem(dyn, Smoothing(6), 5.0, problem.horizon, 2, 0)
    u = np.array([1.0, -2.0, 12.0])
    z = layer_.samples[3]
    x_next, fx, fu = layer_.linearize(3, x, u)
    exact_next, exact_fx, exact_fu = dyn.linearize(x, u + 5.0 * z.mean(axis=0))
    np.testing.assert_allclose(x_next, exact_next, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fu, exact_fu, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fx, exact_fx, rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_the_smoothed_linearization_is_the_derivative_of_the_smoothed_step(backend):
    """SmoothedDynamics.linearize against central differences of SmoothedDynamics.step on the same frozen
    samples, in x (along the state manifold) and in u, at a state in the air and one resting on the ground
    with a push that does not switch any corner's mode within the differences' step."""
    problem, flying = flying_cube()
    dyn = problem.on_backend(backend).dynamics
    state = dyn.state
    layer_ = SmoothedDynamics.for_sub_problem(dyn, Smoothing(4), 2.0, problem.horizon, 5, 0)
    for x, u in ((flying, np.array([1.0, -2.0, 12.0])), (problem.x0, np.array([9.0, 0.0, 2.0]))):
        x_next, fx, fu = layer_.linearize(0, x, u)
        h = 1e-6
        cols_u = [state.difference(layer_.step(0, x, u - h * e), layer_.step(0, x, u + h * e)) / (2 * h)
                  for e in np.eye(dyn.nu)]
        cols_x = [state.difference(layer_.step(0, state.integrate(x, -h * e), u),
                                   layer_.step(0, state.integrate(x, h * e), u)) / (2 * h) for e in np.eye(dyn.ndx)]
        np.testing.assert_allclose(fu, np.column_stack(cols_u), rtol=0, atol=1e-6 * max(1.0, np.abs(fu).max()))
        np.testing.assert_allclose(fx, np.column_stack(cols_x), rtol=0, atol=1e-6 * max(1.0, np.abs(fx).max()))
