"""The Solo-leg jump problem: model from the solo12 URDF, actuation, standing, free fall, Jacobians."""

import numpy as np
import pytest

import problems  # example-robot-data is in the test extra: a missing one fails, it is not skipped
import rs_ocp
from tests.test_ncp_step import fd_check

G = 9.81


@pytest.fixture(scope="module")
def leg():
    return problems.make("solo-leg-jump")


@pytest.fixture(scope="module")
def heavy():
    return problems.make("solo-leg-jump-heavy")


def test_dimensions_and_actuation(leg):
    dyn, model = leg.dynamics, leg.dynamics.model
    assert (model.nq, model.nv, dyn.nu) == (3, 3, 2)
    assert [model.names[j] for j in range(1, model.njoints)] == ["root_joint", "FL_HFE", "FL_KFE"]
    np.testing.assert_array_equal(dyn.B, [[0, 0], [1, 0], [0, 1]])     # the base is not actuated
    assert leg.x0[0] == pytest.approx(0.32, abs=1e-3)    # stretched: hip height = the leg's length
    assert leg.target[2] - leg.x0[0] == pytest.approx(0.3)
    np.testing.assert_allclose(model.armature, [0.0, 4.5e-6 * 81, 4.5e-6 * 81])   # Solo's rotors behind 9:1


def test_the_default_is_the_leg_test_stand_and_the_heavy_variant_the_whole_robot(leg, heavy):
    """The ODRI leg test stand: 650 g with the leg (leg_test_stand_v1/README.md), Solo's actuator limit
    0.025 N m/A x 12 A x 9 = 2.7 N m; the leg's links are solo12's in both models."""
    model, whole = leg.dynamics.model, heavy.dynamics.model
    assert sum(i.mass for i in model.inertias) == pytest.approx(0.65, abs=1e-9)
    assert sum(i.mass for i in whole.inertias) == pytest.approx(2.5, abs=1e-3)
    for j in (2, 3):
        assert model.inertias[j].isApprox(whole.inertias[j])
    assert leg.u_upper.tolist() == [2.7, 2.7] and heavy.u_upper.tolist() == [8.0, 8.0]
    assert leg.params["model"] == "test-stand" and heavy.params["model"] == "whole-robot"
    assert heavy.name == "solo-leg-jump-heavy" and heavy.params["hold_torque"] == 1.0
    # one set of solver defaults; RDDP ends with the time-shift search on both (docs/problems/history.md)
    assert heavy.defaults == leg.defaults and leg.defaults.ddp.options.time_shift_settings == rs_ocp.TimeShift()
    with pytest.raises(ValueError, match="model"):
        problems.make("solo-leg-jump", model="quadruped")
    with pytest.raises(ValueError, match="model"):
        problems.make("solo-leg-jump-heavy", model="test-stand")


def test_the_guide_stops_the_carriage_at_a_hip_height_of_7_cm(leg):
    x = leg.x0.copy()
    x[1:3] = [1.2, -2.4]                                  # folded: the foot well above the ground
    x[0] = 0.1
    lowest = x[0]
    for _ in range(round(0.5 / leg.dt)):
        x = leg.dynamics.step(x, np.zeros(2))
        lowest = min(lowest, x[0])
    assert lowest >= 0.07 - 1e-9 and lowest < 0.07 + 1e-3   # it fell onto the stop, not through it


@pytest.mark.parametrize("knee_min", [-np.pi, -2.4])
def test_a_folding_knee_stops_at_knee_min(knee_min):
    """In the air (no contact), the knee driven to fold by the full torque comes to rest on its lower stop."""
    leg = problems.make("solo-leg-jump", knee_min=knee_min)
    x = leg.x0.copy()
    x[0] = 0.8                                            # below the guide's upper stop, the foot far from the ground
    lowest = x[2]
    for _ in range(round(0.3 / leg.dt)):
        x = leg.dynamics.step(x, np.array([0.0, -leg.params["max_torque"]]))
        lowest = min(lowest, x[2])
    assert lowest >= knee_min - 1e-9 and x[2] == pytest.approx(knee_min, abs=1e-3)
    for bad in (0.0, -4.0, float("nan")):
        with pytest.raises(ValueError, match="knee_min"):
            problems.make("solo-leg-jump", knee_min=bad)


def test_under_zero_torque_it_stays_standing(leg):
    x = leg.x0
    for _ in range(round(2.0 / leg.dt)):                  # 2 s
        x = leg.dynamics.step(x, np.zeros(2))
    np.testing.assert_allclose(x[:3], leg.x0[:3], atol=1e-6)
    assert np.abs(x[3:]).max() < 1e-6


def test_small_torques_move_nothing_so_classical_ddp_stays(leg):
    x = leg.x0
    for _ in range(50):
        x = leg.dynamics.step(x, np.array([0.05, 0.05]))  # the knee pressed into its stop, the foot sticks
    np.testing.assert_allclose(x[:3], leg.x0[:3], atol=1e-6)
    import rs_ocp

    res = rs_ocp.solve(leg, us_init=np.zeros((leg.horizon, 2)))
    assert res.history[0].qu_inf < 1e-10 and not res.success
    np.testing.assert_allclose(res.xs[-1, :3], leg.x0[:3], atol=1e-6)


def test_the_initial_guess_holds_the_stance_and_classical_ddp_stays_from_it(leg):
    """The default guess presses the knee into its stop (hold_torque): on the true dynamics the leg stands as it
    does under zero torques, and the only gradient DDP sees is the control cost's, 2 w_u u."""
    import rs_ocp

    us = leg.initial_controls()
    np.testing.assert_array_equal(us, np.tile([0.0, leg.params["hold_torque"]], (leg.horizon, 1)))
    np.testing.assert_allclose(leg.rollout(us)[-1], leg.x0, atol=1e-6)
    res = rs_ocp.solve(leg)
    assert res.history[0].qu_inf == pytest.approx(2 * leg.params["w_u"] * leg.params["hold_torque"], rel=1e-9)
    assert not res.success
    np.testing.assert_allclose(res.xs[-1, :3], leg.x0[:3], atol=1e-6)
    with pytest.raises(ValueError, match="hold_torque"):
        problems.make("solo-leg-jump", hold_torque=-1.0)


def test_without_the_knee_stop_the_slightly_bent_leg_buckles(leg):
    x = leg.x0.copy()
    x[1:3] = [0.025, -0.05]                               # bent the other way, off the stop
    for _ in range(round(0.5 / leg.dt)):
        x = leg.dynamics.step(x, np.zeros(2))
    assert x[0] < leg.x0[0] - 0.05                        # the base has dropped by more than 5 cm


def test_in_the_air_it_falls_freely(leg):
    x = leg.x0.copy()
    x[0] += 0.5
    k, dt = 20, leg.dt
    for _ in range(k):
        x = leg.dynamics.step(x, np.zeros(2))
    assert x[3] == pytest.approx(-G * dt * k, rel=1e-9)                       # semi-implicit Euler
    assert x[0] - leg.x0[0] - 0.5 == pytest.approx(-G * dt**2 * k * (k + 1) / 2, rel=1e-9)
    np.testing.assert_allclose(x[1:3], leg.x0[1:3], atol=1e-12)           # no relative motion in free fall


def test_in_flight_the_vertical_momentum_changes_by_the_weight_impulse_only(leg):
    import pinocchio as pin

    model, data = leg.dynamics.model, leg.dynamics.model.createData()
    mass = sum(i.mass for i in model.inertias)

    def momentum(x):                                     # first row of M(q) v: the vertical momentum
        return pin.crba(model, data, x[:3])[0] @ x[3:]

    rng = np.random.default_rng(0)
    x = leg.x0.copy()
    x[:3] = [0.8, 0.5, -1.0]                             # in the air, below the guide's upper stop
    for _ in range(40):
        x_next = leg.dynamics.step(x, rng.uniform(-0.5, 0.5, 2))   # joint torques are internal forces
        assert momentum(x_next) - momentum(x) == pytest.approx(-mass * G * leg.dt, rel=0.02)
        x = x_next


def test_jacobians_on_the_ground_and_in_the_air():
    dyn = problems.make("solo-leg-jump").dynamics
    x0 = problems.make("solo-leg-jump").x0
    crouched = np.array([0.25, 0.8, -1.6, -0.1, 0.3, -0.5])
    q = crouched[:3].copy()
    import pinocchio as pin

    pin.framesForwardKinematics(dyn.model, dyn.data, q)
    crouched[0] -= dyn.data.oMf[dyn.model.getFrameId("FL_FOOT")].translation[2]   # the foot on the ground
    assert "sticking" in fd_check(dyn, crouched, np.array([1.0, 2.5]))
    assert {"sticking", "active"} <= set(fd_check(dyn, x0, np.array([0.2, 0.3])))
    air = x0.copy()
    air[:3] = [0.7, 0.4, -0.9]
    air[3:] = [1.0, -2.0, 3.0]
    assert set(fd_check(dyn, air, np.array([0.5, -0.4]))) == {"separated", "inactive"}


def test_a_folded_whole_robot_rests_on_its_body_instead_of_passing_through_the_ground(heavy):
    x = heavy.x0.copy()
    x[:3] = [0.05, 1.2, -2.6]                            # low, the knee folded
    for _ in range(round(1.0 / heavy.dt)):
        x = heavy.dynamics.step(x, np.zeros(2))
    assert x[0] == pytest.approx(0.025, abs=1e-6)        # the body's underside on the ground
    assert np.abs(x[3:]).max() < 1e-6
