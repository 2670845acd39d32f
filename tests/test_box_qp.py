"""The box QP of control-limited DDP against KKT conditions and brute force; bounded DDP against Ipopt."""

import itertools

import numpy as np
import pytest

from rs_ocp import DDPOptions, NoSmoothing, solve
from rs_ocp.backends.box_qp import box_qp
from tests.conftest import lq_problem


def random_qp(seed, n):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    H = a @ a.T + 0.1 * np.eye(n)
    g = 3.0 * rng.standard_normal(n)
    lower = -rng.uniform(0.0, 1.0, n)
    upper = rng.uniform(0.0, 1.0, n)
    return H, g, lower, upper


def brute_force(H, g, lower, upper):
    """The best of every choice of (free, at lower, at upper) per dimension that is feasible."""
    n, best = len(g), (np.inf, None)
    for choice in itertools.product((0, 1, 2), repeat=n):
        choice = np.array(choice)
        x = np.where(choice == 1, lower, np.where(choice == 2, upper, 0.0))
        free = choice == 0
        if free.any():
            x[free] = -np.linalg.solve(H[np.ix_(free, free)], g[free] + H[np.ix_(free, ~free)] @ x[~free])
        if np.all(x >= lower - 1e-12) and np.all(x <= upper + 1e-12):
            value = 0.5 * x @ H @ x + g @ x
            if value < best[0]:
                best = (value, x)
    return best[1]


@pytest.mark.parametrize("seed", range(20))
def test_box_qp_meets_kkt_and_matches_brute_force(seed):
    H, g, lower, upper = random_qp(seed, 3)
    sol = box_qp(H, g, lower, upper)
    x, grad = sol.x, g + H @ sol.x
    assert np.all(x >= lower) and np.all(x <= upper)
    assert np.abs(grad[sol.free]).max(initial=0.0) < 1e-9
    assert np.all(grad[~sol.free] * np.where(x[~sol.free] <= lower[~sol.free], 1, -1) > 0)
    np.testing.assert_allclose(x, brute_force(H, g, lower, upper), atol=1e-9)
    np.testing.assert_allclose(sol.h_free, H[np.ix_(sol.free, sol.free)])


def test_box_qp_without_active_bounds_is_the_newton_step():
    H, g, _, _ = random_qp(3, 4)
    sol = box_qp(H, g, np.full(4, -np.inf), np.full(4, np.inf))
    np.testing.assert_allclose(sol.x, -np.linalg.solve(H, g), rtol=1e-12)
    assert sol.free.all()


def bounded_lq():
    problem = lq_problem()
    unbounded = solve(problem, schedule=NoSmoothing(1e-9))
    bound = 0.4 * np.abs(unbounded.us).max()
    problem.u_lower, problem.u_upper = -bound * np.ones(problem.nu), bound * np.ones(problem.nu)
    return problem, unbounded, bound


def test_bounded_ddp_matches_ipopt_on_the_bounded_lq_problem():
    problem, unbounded, bound = bounded_lq()
    ddp = solve(problem, schedule=NoSmoothing(1e-9), max_iter=100)
    ipopt = solve(problem, method="ipopt", schedule=NoSmoothing(1e-9))
    assert ddp.status == "converged" and ipopt.status == "converged"
    assert np.abs(ddp.us).max() <= bound + 1e-12
    assert np.mean(np.isclose(np.abs(ddp.us), bound)) > 0.1          # the bounds bind
    assert ddp.cost > unbounded.cost
    assert ddp.cost == pytest.approx(ipopt.cost, rel=1e-7)
    np.testing.assert_allclose(ddp.us, ipopt.us, atol=1e-5 * bound)


def test_bounds_can_be_ignored():
    problem, unbounded, bound = bounded_lq()
    res = solve(problem, schedule=NoSmoothing(1e-9), options=DDPOptions(bounds=False))
    np.testing.assert_allclose(res.us, unbounded.us, atol=1e-12)
