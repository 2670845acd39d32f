"""Crocoddyl's DDP / FDDP on our dynamics and costs, through the action-model adapter."""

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
