"""The quadrotor take-off problem: model, actuation, contact physics, Jacobians."""

import numpy as np
import pytest

import problems
from problems import quadrotor
from problems.quadrotor import ARM, thrust_map
from rs_ocp import solve
from rs_ocp.schedule import NoSmoothing
from tests.test_ncp_step import fd_check


@pytest.fixture(scope="module")
def drone():
    return problems.make("quadrotor-takeoff")


def test_dimensions_and_actuation(drone):
    dyn = drone.dynamics
    assert (dyn.nx, dyn.ndx, dyn.nu, dyn.nc) == (13, 12, 4, 12)
    A = thrust_map()
    np.testing.assert_array_equal(dyn.B, A)
    wrench = A @ np.array([1.0, 2.0, 3.0, 4.0])
    assert wrench[2] == 10.0                                 # total thrust along body z
    assert wrench[3] == pytest.approx(ARM * (2.0 - 4.0))     # roll from the +y / -y rotors
    assert wrench[4] == pytest.approx(ARM * (3.0 - 1.0))     # pitch from the -x / +x rotors
    assert drone.u_lower.tolist() == [0.0] * 4 and drone.success_description


@pytest.mark.parametrize("fraction", [0.0, 0.5, 0.95])
def test_total_thrust_below_weight_stays_on_the_ground(drone, fraction):
    hover = 0.5 * 9.81 / 4
    x = drone.x0
    for _ in range(50):
        x = drone.dynamics.step(x, fraction * hover * np.ones(4))
    np.testing.assert_allclose(x[:3], drone.x0[:3], atol=1e-8)
    assert np.abs(x[7:]).max() < 1e-8


def test_total_thrust_above_weight_lifts_off_vertically(drone):
    hover = 0.5 * 9.81 / 4
    x, k, dt = drone.x0, 25, drone.dt
    for _ in range(k):
        x = drone.dynamics.step(x, 1.5 * hover * np.ones(4))
    acc = 0.5 * 9.81   # (1.5 m g - m g) / m
    assert x[7 + 2] == pytest.approx(acc * k * dt, rel=1e-8)
    assert x[2] - drone.x0[2] == pytest.approx(acc * dt**2 * k * (k + 1) / 2, rel=1e-8)
    np.testing.assert_allclose(x[3:7], [0, 0, 0, 1], atol=1e-12)   # no rotation from equal thrusts


def test_jacobians_on_the_ground_and_in_the_air(drone):
    dyn = problems.make("quadrotor-takeoff").dynamics
    on_ground = fd_check(dyn, drone.x0, np.array([0.3, 0.8, 0.5, 0.2]))
    assert set(on_ground) == {"sticking"}
    x_air = drone.x0.copy()
    x_air[2] = 0.5
    x_air[7:] = [0.1, -0.2, 0.3, 0.2, -0.1, 0.05]
    assert set(fd_check(dyn, x_air, np.array([1.0, 1.5, 1.2, 1.3]))) == {"separated"}


def test_classical_ddp_stays_on_the_ground(drone):
    import rs_ocp

    res = rs_ocp.solve(drone)
    assert res.history[0].qu_inf < 1e-12 and not res.success
    np.testing.assert_allclose(res.xs[-1, :3], drone.x0[:3], atol=1e-9)


@pytest.mark.parametrize("params", [{}, dict(mass=0.7), dict(height=0.6, horizon=80)])
def test_vertical_optimum_is_the_true_cost_of_its_controls_and_a_local_optimum(params):
    """The closed form's cost is the true cost of its thrusts rolled out on the full contact dynamics, and
    classical DDP from there (flight: the true problem has its gradient) finds no lower cost."""
    drone = quadrotor.make(**params)
    opt = quadrotor.vertical_optimum(drone)
    assert drone.true_cost(opt["us"]) == pytest.approx(opt["cost"], rel=1e-9)
    xs = drone.rollout(opt["us"])
    lifted = np.nonzero(xs[:, 2] > xs[0, 2] + 1e-9)[0]
    assert lifted[0] == opt["liftoff_node"] + 1                      # on the ground until its lift-off node
    polished = solve(drone, "ddp", schedule=NoSmoothing(1e-9), us_init=opt["us"], max_iter=30)
    assert polished.cost >= opt["cost"] * (1 - 1e-6)
    if not params:
        assert opt["liftoff_time"] == pytest.approx(1.24) and opt["cost"] == pytest.approx(0.312023, abs=1e-6)
