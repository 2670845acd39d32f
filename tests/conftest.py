import numpy as np
import pytest

import rs_ocp
from rs_ocp.dynamics.base import Dynamics, StateSpace


class SineDynamics(Dynamics):
    """x+ = sin(u) (nx = nu = 1): E[sin(u + eps Z)] = exp(-eps^2 / 2) sin(u) in closed form."""

    def __init__(self):
        self.state = StateSpace(1)
        self.nu = 1

    def step(self, x, u):
        return np.sin(u)

    def linearize(self, x, u):
        return np.sin(u), np.zeros((1, 1)), np.cos(u).reshape(1, 1)


@pytest.fixture
def sine():
    return SineDynamics()


def lq_problem(horizon=20, seed=0):
    """A random controllable linear-quadratic problem with a state target."""
    rng = np.random.default_rng(seed)
    nx, nu = 4, 2
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = 0.1 * rng.standard_normal((nx, nu))
    dyn = rs_ocp.LinearDynamics(A, B)
    target = rng.standard_normal(nx)
    running = rs_ocp.ControlCost(nx, nu, 0.1) + rs_ocp.StateCost(dyn.state, nu, 0.5 * np.ones(nx), target)
    terminal = rs_ocp.StateCost(dyn.state, nu, 10.0 * np.ones(nx), target)
    return rs_ocp.Problem(name="lq", dynamics=dyn, running_cost=running, terminal_cost=terminal,
                          x0=rng.standard_normal(nx), horizon=horizon, dt=0.1, success_fn=lambda xs, us: True,
                          success_description="always",
                          defaults=rs_ocp.SolverDefaults(rs_ocp.AdaptiveSchedule(0.1, 1e-2, 1e-3, 1e-9)))
