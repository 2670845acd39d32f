"""Pendulum swing-up (the paper's first experiment, eq. cost_pendulum).

A point mass m on a massless rod of length l, one revolute joint about the y axis, torque-actuated.
x = (theta, theta_dot); theta = 0 hangs down, theta = pi is upright.
J = w_p ||p(theta_N) - p*||^2 + sum_t w_u ||u_t||^2 with p the tip position and p* = (0, 0, l).
Success: |theta_N - pi| < 0.05 rad after wrapping to (-pi, pi].
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin

from rs_ocp import (AdaptiveSchedule, ControlCost, FramePositionCost, MethodDefaults, NCPDynamics, PinocchioDynamics,
                    Problem, SolverDefaults)
from rs_ocp.constraints import CONSTRAINTS_MET, JointVelocityBound, StateEquality
from rs_ocp.dynamics import state_names


def build_model(mass: float = 1.0, length: float = 1.0) -> pin.Model:
    """A Pinocchio pendulum: joint 'pivot' (revolute about y), frame 'tip' at the point mass."""
    if mass <= 0 or length <= 0:
        raise ValueError(f"mass and length must be > 0, got mass={mass}, length={length}")
    model = pin.Model()
    model.name = "pendulum"
    joint = model.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "pivot")
    tip = np.array([0.0, 0.0, -length])
    model.appendBodyToJoint(joint, pin.Inertia(mass, tip, 1e-6 * mass * length**2 * np.eye(3)), pin.SE3.Identity())
    model.addFrame(pin.Frame("tip", joint, 0, pin.SE3(np.eye(3), tip), pin.FrameType.OP_FRAME))
    return model


def wrap_angle(theta):
    """Angle(s) wrapped to (-pi, pi]."""
    return -((-np.asarray(theta) + np.pi) % (2 * np.pi) - np.pi)


def swing_up_success(xs: np.ndarray, us: np.ndarray, tol: float = 0.05) -> bool:
    """|theta_N - pi| < tol after wrapping."""
    return bool(abs(wrap_angle(xs[-1, 0] - np.pi)) < tol)


def make(mass: float = 1.0, length: float = 1.0, horizon: int = 400, dt: float = 5e-3, w_p: float = 2.0,
         w_u: float = 2e-5, friction: float = 0.0, constrained: bool = False, max_velocity: float = 6.0) -> Problem:
    """The pendulum swing-up from rest, hanging, with zero initial controls; with joint dry friction of level
    ``friction`` [N m] (the NCP step) when it is > 0, smooth dynamics (ABA) otherwise. ``constrained``: with
    the path constraint |theta_dot| <= max_velocity [rad/s] and the terminal equalities theta_N = pi,
    theta_dot_N = 0 (rs_ocp.constraints)."""
    if friction < 0:
        raise ValueError(f"friction must be >= 0, got {friction}")
    model = build_model(mass, length)
    if friction > 0:
        dynamics = NCPDynamics(model, dt, joint_friction={"pivot": friction})
    else:
        dynamics = PinocchioDynamics(model, dt)
    running = ControlCost(dynamics.ndx, dynamics.nu, w_u)
    constraints = () if not constrained else (JointVelocityBound(dynamics.state, max_velocity),
                                              StateEquality(dynamics.state, [0, 1], [np.pi, 0.0], name="upright"))
    terminal = FramePositionCost(model, "tip", np.array([0.0, 0.0, length]), w_p, dynamics.nu)
    return Problem(
        name="pendulum-friction" if friction > 0 else "pendulum", dynamics=dynamics, running_cost=running,
        terminal_cost=terminal,
        x0=np.zeros(2), horizon=horizon, dt=dt, success_fn=swing_up_success,
        success_description="|theta_N - pi| < 0.05 rad after wrapping" + (CONSTRAINTS_MET if constrained else ""),
        defaults=SolverDefaults(AdaptiveSchedule(eps0=1.0, alpha0=5e-4, eps_min=1e-3, alpha_min=5e-7),
                                            ddp=MethodDefaults(samples=4, max_iter=400 if constrained else 60,
                                                               max_iter_per_level=40)),   # outer AL updates
        params=dict(mass=mass, length=length, horizon=horizon, dt=dt, w_p=w_p, w_u=w_u, friction=friction,
                    **(dict(constrained=True, max_velocity=max_velocity) if constrained else {})),
        constraints=constraints,
        state_names=state_names(dynamics.model), control_names=("torque [N m]",),
        target=np.array([0.0, 0.0, length]),
    )


def make_friction(friction: float = 1.0, horizon: int = 200, dt: float = 1e-2, **params) -> Problem:
    """The swing-up with joint dry friction (default 1 N m: torques below it do not move the hanging
    pendulum, so classical DDP sees Fu = 0); the noise starts at 12x the friction level."""
    if not friction > 0:
        raise ValueError(f"pendulum-friction: parameter friction must be > 0 (the smooth swing-up is 'pendulum'), "
                         f"got {friction}")
    defaults = SolverDefaults(AdaptiveSchedule(eps0=12.0 * friction, alpha0=6e-3, eps_min=1e-2 * friction,
                                               alpha_min=5e-6, warmup_iters=12),
                              ddp=MethodDefaults(samples=4, max_iter=150, max_iter_per_level=10))
    return dataclasses.replace(make(friction=friction, horizon=horizon, dt=dt, **params), defaults=defaults)


make_friction.extends = make   # the parameters it forwards (problems.parameters)
