"""cube-lift's reference optimum: the closed-form straight lift against the full four-corner contact step."""

import numpy as np
import pytest

import problems
from problems import cube
from rs_ocp import solve
from rs_ocp.schedule import NoSmoothing


@pytest.mark.parametrize("params", [{}, dict(mass=1.5), dict(lift=0.2, w_v=1.0)])
def test_vertical_optimum_is_the_true_cost_of_its_force_and_a_local_optimum(params):
    """Its cost is the true cost of its force rolled out on the contact dynamics (four sticking corners, then
    flight), the cube stays on the ground until its lift-off node, and classical DDP from there finds no
    lower cost."""
    lift = problems.make("cube-lift", **params)
    opt = cube.vertical_optimum(lift)
    assert lift.true_cost(opt["us"]) == pytest.approx(opt["cost"], rel=1e-9)
    xs = lift.rollout(opt["us"])
    lifted = np.nonzero(xs[:, 2] > xs[0, 2] + 1e-9)[0]
    assert lifted[0] == opt["liftoff_node"] + 1
    assert lift.success(xs, opt["us"])
    polished = solve(lift, "ddp", schedule=NoSmoothing(1e-9), us_init=opt["us"], max_iter=30)
    assert polished.cost >= opt["cost"] * (1 - 1e-6)
    if not params:
        assert opt["liftoff_time"] == pytest.approx(0.57) and opt["cost"] == pytest.approx(0.0054952, abs=1e-7)


def test_vertical_optimum_is_only_for_the_lift():
    with pytest.raises(ValueError, match="cube-lift"):
        cube.vertical_optimum(problems.make("cube-slide"))
