"""Every shipped problem's running and terminal cost: gradients against central differences at random states
off the rollouts (the free flyers' frame costs included), and exact Hessians where the cost is quadratic."""

import numpy as np
import pytest

import problems
from rs_ocp.dynamics.checks import random_rollout, random_state

PROBLEMS = ["pendulum", "pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
            "cube-slide", "quadrotor-takeoff", "solo-leg-jump"]


def gradient_by_differences(problem, cost, x, u, h=1e-6):
    """(d l / d dx (ndx,), d l / du (nu,)) by central differences, dx along the state manifold's tangent."""
    state = problem.dynamics.state

    def value(dx, du):
        return cost.value(state.integrate(x, dx), None if u is None else u + du)

    eye_x, eye_u = np.eye(state.ndx), np.eye(problem.nu)
    zx, zu = np.zeros(state.ndx), np.zeros(problem.nu)
    gx = np.array([(value(h * e, zu) - value(-h * e, zu)) / (2 * h) for e in eye_x])
    gu = None if u is None else np.array([(value(zx, h * e) - value(zx, -h * e)) / (2 * h) for e in eye_u])
    return gx, gu


@pytest.mark.parametrize("name", PROBLEMS)
def test_cost_gradients_equal_central_differences_at_random_states(name):
    problem = problems.make(name)
    rng = np.random.default_rng(5)
    xs, us = random_rollout(problem, rng)
    for _ in range(6):
        x, u = random_state(problem, rng, xs, us)
        t = int(rng.integers(problem.horizon))
        for cost, control in ((problem.running_cost.at(t), u), (problem.terminal_cost, None)):
            d = cost.derivatives(x, control)
            assert d.l == pytest.approx(cost.value(x, control), rel=1e-12, abs=1e-14)
            gx, gu = gradient_by_differences(problem, cost, x, control)
            scale = max(1.0, float(np.abs(d.lx).max()))
            np.testing.assert_allclose(d.lx, gx, rtol=0, atol=1e-6 * scale)
            if control is not None:
                np.testing.assert_allclose(d.lu, gu, rtol=0, atol=1e-6 * max(1.0, float(np.abs(d.lu).max())))


@pytest.mark.parametrize("name", ["pendulum-friction", "cartpole-friction", "double-pendulum-friction"])
def test_control_hessians_are_exact_for_quadratic_control_costs(name):
    """l_uu of w ||u||^2 is 2 w I: the differences of the gradient give it exactly (to rounding)."""
    problem = problems.make(name)
    cost = problem.running_cost
    u = np.random.default_rng(1).normal(size=problem.nu)
    x = problem.x0
    h = 1e-4
    luu = np.column_stack([(cost.derivatives(x, u + h * e).lu - cost.derivatives(x, u - h * e).lu) / (2 * h)
                           for e in np.eye(problem.nu)])
    np.testing.assert_allclose(cost.derivatives(x, u).luu, luu, rtol=1e-8, atol=1e-12)
