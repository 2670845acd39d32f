"""Crocoddyl's DDP / FDDP on our dynamics and costs, through the action-model adapter."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from tests.conftest import lq_problem

from rs_ocp.baselines import solve_crocoddyl  # noqa: E402  (crocoddyl is in the test extra: no skip)


@pytest.mark.parametrize("solver", ["ddp", "fddp"])
def test_crocoddyl_matches_our_ddp_on_the_lq_problem(solver):
    problem = lq_problem()
    ours = rs_ocp.solve(problem, schedule=rs_ocp.NoSmoothing(1e-7), options=rs_ocp.DDPOptions(reg_init=0, reg_min=0))
    theirs = solve_crocoddyl(problem, solver)
    assert theirs.status == "converged"
    assert theirs.cost == pytest.approx(ours.cost, rel=1e-10)
    np.testing.assert_allclose(theirs.us, ours.us, atol=1e-9 * np.abs(ours.us).max())


def test_our_ddp_matches_crocoddyl_on_the_nonlinear_pendulum():
    """The smooth pendulum started 0.5 rad away from hanging, no smoothing: both DDPs on the same dynamics
    and costs reach the same local optimum."""
    problem = dataclasses.replace(problems.make("pendulum", horizon=100, dt=0.01), x0=np.array([0.5, 0.0]))
    ours = rs_ocp.solve(problem, schedule=rs_ocp.NoSmoothing(1e-10), max_iter=300,
                        options=rs_ocp.DDPOptions(reg_init=0, reg_min=0))
    theirs = solve_crocoddyl(problem, "ddp", max_iter=300)
    assert ours.status == theirs.status == "converged"
    assert ours.cost == pytest.approx(theirs.cost, rel=1e-8)
    np.testing.assert_allclose(ours.us, theirs.us, atol=1e-3 * np.abs(theirs.us).max())


@pytest.mark.parametrize("name", ["pendulum-friction", "cube-lift"])
@pytest.mark.parametrize("solver", ["ddp", "fddp"])
def test_crocoddyl_stays_stuck_on_the_non_smooth_problems(name, solver):
    problem = problems.make(name)
    res = solve_crocoddyl(problem, solver)
    assert not res.success
    assert res.cost == pytest.approx(problem.cost(problem.rollout(problem.initial_controls()),
                                                  problem.initial_controls()))


def test_unknown_solver():
    with pytest.raises(ValueError, match="solver"):
        solve_crocoddyl(lq_problem(), "box-ddp")
