"""Cart-pole swing-up with dry friction on both joints, force on the cart only (paper, Fig. cartpole).

A cart (mass m_c) on a prismatic joint 'slider' along x, a pole (point mass m_p at length l) on a revolute
joint 'hinge' about y; x = (s, theta, s_dot, theta_dot), theta = 0 hangs down, theta = pi is upright.
Dry friction: cart_friction [N] on the slider, pole_friction [N m] on the hinge (forces below cart_friction
leave the cart at rest). J = sum_t w_u u_t^2 + (x_N - x*)^T W (x_N - x*) with x* = (0, pi, 0, 0).
Success: |theta_N - pi| < 0.1 rad after wrapping and |s_N| < 0.1 m.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rs_ocp import (AdaptiveSchedule, ControlCost, IpoptOptions, MethodDefaults, NCPDynamics, Problem, SolverDefaults,
                    StateCost)
from rs_ocp.dynamics import state_names

from .pendulum import wrap_angle


def build_model(cart_mass: float = 1.0, pole_mass: float = 0.2, length: float = 0.5) -> pin.Model:
    """Joints 'slider' (prismatic x) and 'hinge' (revolute y); frame 'tip' at the pole's point mass."""
    if min(cart_mass, pole_mass, length) <= 0:
        raise ValueError("cart_mass, pole_mass and length must be > 0")
    model = pin.Model()
    model.name = "cartpole"
    slider = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "slider")
    model.appendBodyToJoint(slider, pin.Inertia(cart_mass, np.zeros(3), 1e-3 * np.eye(3)), pin.SE3.Identity())
    hinge = model.addJoint(slider, pin.JointModelRY(), pin.SE3.Identity(), "hinge")
    tip = np.array([0.0, 0.0, -length])
    model.appendBodyToJoint(hinge, pin.Inertia(pole_mass, tip, 1e-6 * np.eye(3)), pin.SE3.Identity())
    model.addFrame(pin.Frame("tip", hinge, 0, pin.SE3(np.eye(3), tip), pin.FrameType.OP_FRAME))
    return model


def upright_success(xs: np.ndarray, us: np.ndarray) -> bool:
    """|theta_N - pi| < 0.1 rad (wrapped) and |s_N| < 0.1 m."""
    return bool(abs(wrap_angle(xs[-1, 1] - np.pi)) < 0.1 and abs(xs[-1, 0]) < 0.1)


def make(cart_mass: float = 1.0, pole_mass: float = 0.2, length: float = 0.5, cart_friction: float = 1.0,
         pole_friction: float = 0.05, horizon: int = 200, dt: float = 1e-2, w_u: float = 1e-4,
         w_position: float = 10.0, w_angle: float = 10.0, w_velocity: float = 0.1) -> Problem:
    """The cart-pole swing-up from rest, hanging, with zero initial controls."""
    if cart_friction < 0 or pole_friction < 0:
        raise ValueError("cart_friction and pole_friction must be >= 0")
    model = build_model(cart_mass, pole_mass, length)
    dynamics = NCPDynamics(model, dt, joint_friction={"slider": cart_friction, "hinge": pole_friction},
                           actuated_joints=["slider"])
    target = np.array([0.0, np.pi, 0.0, 0.0])
    running = ControlCost(dynamics.ndx, dynamics.nu, w_u)
    terminal = StateCost(dynamics.state, dynamics.nu, np.array([w_position, w_angle, w_velocity, w_velocity]),
                         target)
    eps0 = 12.0 * max(cart_friction, 0.5)
    return Problem(
        name="cartpole-friction", dynamics=dynamics, running_cost=running, terminal_cost=terminal,
        x0=np.zeros(4), horizon=horizon, dt=dt, success_fn=upright_success,
        success_description="|theta_N - pi| < 0.1 rad and |s_N| < 0.1 m",
        defaults=SolverDefaults(AdaptiveSchedule(eps0=eps0, alpha0=8e-2, eps_min=5e-2 * eps0 / 12, alpha_min=1e-4,
                                                 warmup_iters=12),
                                ddp=MethodDefaults(samples=8, max_iter=150, max_iter_per_level=10),
                                ipopt=MethodDefaults(samples=8, max_iter=400, max_iter_per_level=30,
                                                     options=IpoptOptions(hessian="block-bfgs"))),
        params=dict(cart_mass=cart_mass, pole_mass=pole_mass, length=length, cart_friction=cart_friction,
                    pole_friction=pole_friction, horizon=horizon, dt=dt, w_u=w_u, w_position=w_position,
                    w_angle=w_angle, w_velocity=w_velocity),
        state_names=state_names(dynamics.model), control_names=("cart force [N]",),
        target=np.array([0.0, 0.0, length]),
    )
