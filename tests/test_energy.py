"""Energy at random states of every contact and friction problem: the constraint impulses of a step never add
kinetic energy to the free motion (dry friction, limits and contacts dissipate; only the gap law's push-out of
a penetration may add), and at states in contact the impulses lie in their cones with complementarity."""

import numpy as np
import pytest

import problems
from rs_ocp.dynamics.checks import random_rollout, random_state

NCP_PROBLEMS = ["pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
                "quadrotor-takeoff", "solo-leg-jump"]


def states(problem, count, seed):
    rng = np.random.default_rng(seed)
    xs, us = random_rollout(problem, rng)
    return [random_state(problem, rng, xs, us) for _ in range(count)]


@pytest.mark.parametrize("name", NCP_PROBLEMS)
def test_impulses_never_add_kinetic_energy_to_the_free_step(name):
    """KE(v+) <= KE(v_free) at random states where no constraint penetrates (gap law b >= 0): with
    v+ = v_free + M^-1 J^T lambda, KE(v_free) - KE(v+) = -lambda . (J v+) + lambda^T G lambda / 2, and the
    complementarity of dry friction, limits and contacts makes lambda . (J v+) <= 0. The reference backend
    computes, so the configuration quantities are the step's own."""
    problem = problems.make(name).on_backend("reference")
    dyn = problem.dynamics
    checked = 0
    for x, u in states(problem, 60, 11):
        cfg = dyn.configuration(x)
        if np.any(cfg.b < 0):     # a penetration the gap law pushes out: energy may be added, by design
            continue
        sol = dyn.solve_step(cfg, u)
        mass = np.linalg.inv(cfg.minv)
        v_free = sol.v_next - cfg.minv @ (cfg.J.T @ sol.impulses)
        ke_free, ke_next = 0.5 * v_free @ mass @ v_free, 0.5 * sol.v_next @ mass @ sol.v_next
        assert ke_next <= ke_free + 1e-10 * max(1.0, ke_free), (x, u, ke_free, ke_next)
        assert sol.impulses @ (cfg.J @ sol.v_next) <= 1e-10 * max(1.0, float(np.abs(sol.impulses).max()))
        checked += 1
    assert checked >= 10


@pytest.mark.parametrize("name", ["cube-lift", "quadrotor-takeoff", "solo-leg-jump"])
def test_contact_impulses_in_their_cones_with_complementarity_at_random_states(name):
    """Every contact of a polished step: lambda_N >= 0, ||lambda_T|| <= mu lambda_N, and lambda_N c_N = 0 (a
    normal impulse only where the normal velocity, gap law included, is zero), at random states of the
    quadrotor's feet, the Solo foot and the cube's corners."""
    problem = problems.make(name).on_backend("reference")
    dyn = problem.dynamics
    loaded = 0
    for x, u in states(problem, 25, 12):
        sol = dyn.solution(x, u)
        if not sol.polished:
            continue
        for piece in dyn.pieces:
            if not hasattr(piece, "mu"):
                continue
            lam, c = sol.impulses[piece.rows], sol.velocities[piece.rows]
            scale = max(1.0, float(np.abs(lam).max()))
            assert lam[2] >= -1e-10 * scale
            assert np.linalg.norm(lam[:2]) <= piece.mu * lam[2] + 1e-9 * scale
            assert abs(lam[2] * c[2]) <= 1e-9 * scale * max(1.0, abs(c[2]))
            loaded += lam[2] > 1e-8
    assert loaded > 0
