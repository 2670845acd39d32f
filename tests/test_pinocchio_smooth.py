"""Smooth Pinocchio dynamics: analytic trajectories and Jacobians against finite differences."""

import numpy as np
import pinocchio as pin
import pytest

import problems
from rs_ocp import PinocchioDynamics, actuation_matrix, finite_difference_jacobians


def free_body():
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(joint, pin.Inertia(2.0, np.array([0.01, 0.0, 0.02]), np.diag([0.1, 0.2, 0.15])),
                            pin.SE3.Identity())
    return model


def double_pendulum():
    model = pin.Model()
    j1 = model.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "shoulder")
    model.appendBodyToJoint(j1, pin.Inertia(1.0, np.array([0, 0, -0.5]), 0.01 * np.eye(3)), pin.SE3.Identity())
    j2 = model.addJoint(j1, pin.JointModelRY(), pin.SE3(np.eye(3), np.array([0, 0, -1.0])), "elbow")
    model.appendBodyToJoint(j2, pin.Inertia(0.5, np.array([0, 0, -0.4]), 0.01 * np.eye(3)), pin.SE3.Identity())
    return model


def test_free_fall_matches_semi_implicit_euler_closed_form():
    model = free_body()
    dyn = PinocchioDynamics(model, dt=0.01)
    x = np.concatenate([pin.neutral(model), np.zeros(6)])
    g, dt = 9.81, 0.01
    for k in range(1, 51):
        x = dyn.step(x, np.zeros(6))
        assert x[model.nq + 2] == pytest.approx(-g * dt * k, abs=1e-10)          # v_z = -g k dt
        assert x[2] == pytest.approx(-g * dt**2 * k * (k + 1) / 2, abs=1e-10)   # sum of v_z dt


def test_pendulum_small_oscillation_period():
    """Free small oscillations of the pendulum have period 2 pi sqrt(l / g)."""
    prob = problems.make("pendulum", length=0.5, dt=1e-3)
    dyn = prob.dynamics
    x = np.array([0.01, 0.0])
    crossings, prev = [], x[0]
    for k in range(3000):
        x = dyn.step(x, np.zeros(1))
        if prev < 0 <= x[0] or prev > 0 >= x[0]:
            crossings.append(k * 1e-3)
        prev = x[0]
    period = 2 * np.mean(np.diff(crossings))
    assert period == pytest.approx(2 * np.pi * np.sqrt(0.5 / 9.81), rel=2e-3)


@pytest.mark.parametrize("build,nu_joints", [(free_body, None), (double_pendulum, ["shoulder"]),
                                              (double_pendulum, None)])
def test_jacobians_match_central_differences(build, nu_joints):
    model = build()
    dyn = PinocchioDynamics(model, dt=0.01, actuation=actuation_matrix(model, nu_joints))
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        x = np.concatenate([q, rng.standard_normal(model.nv)])
        u = rng.standard_normal(dyn.nu)
        x_next, fx, fu = dyn.linearize(x, u)
        np.testing.assert_allclose(x_next, dyn.step(x, u), atol=1e-12)
        fx_fd, fu_fd = finite_difference_jacobians(dyn, x, u, h=1e-6)
        np.testing.assert_allclose(fx, fx_fd, atol=1e-6, rtol=1e-5)
        np.testing.assert_allclose(fu, fu_fd, atol=1e-6, rtol=1e-5)


def test_batched_step_equals_loop():
    model = double_pendulum()
    dyn = PinocchioDynamics(model, dt=0.01)
    x = np.array([0.3, -0.2, 0.5, 0.1])
    us = np.random.default_rng(1).standard_normal((5, 2))
    xs, fxs, fus = dyn.linearize_batch(x, us)
    for i, u in enumerate(us):
        np.testing.assert_allclose(xs[i], dyn.step(x, u), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(fxs[i], dyn.linearize(x, u)[1])
        np.testing.assert_array_equal(fus[i], dyn.linearize(x, u)[2])


def test_actuation_of_unknown_joint_rejected():
    with pytest.raises(ValueError, match="wrist"):
        actuation_matrix(double_pendulum(), ["wrist"])


def test_unnormalised_quaternion_is_off_the_manifold():
    model = free_body()
    dyn = PinocchioDynamics(model, dt=0.01)
    x = np.concatenate([pin.neutral(model), np.zeros(6)])
    x[6] = 2.0
    with pytest.raises(ValueError, match="x0"):
        dyn.state.check("x0", x)
