"""Quadrotor take-off from the ground (the paper's section "Controlling contact interactions in robotics").

A quadrotor with the geometry of the 'hector' model used by Crocoddyl's examples, built in code: a free-flyer
body 'base' (mass 0.5 kg) with four rotors at distance d = 0.1525 m from the centre along +x, +y, -x, -y.
The controls are the four rotor thrusts f (4,) [N]; the body wrench is A f with

    A = [[0, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1], [0, d, 0, -d], [-d, 0, d, 0], [-c, c, -c, c]]

(force along the body z axis, roll / pitch moments from the thrust differences, yaw moment with the
drag-to-thrust ratio c = cm / cf = 1e-6 / 6.6e-5). Both backends keep the thrusts in [0, 5] N (DDP by its
box-QP backward pass); unbounded, DDP used negative thrusts. Four landing points under the rotors touch the
ground with Coulomb friction. It starts landed, at rest, with zero thrusts;

    J = w_p ||p(q_N) - p*||^2 + sum_t (w_u ||f_t||^2 + w_w ||omega_t||^2)

with p* one metre above the start (w_p = 4, w_u = 1e-3 as in the paper) and omega the body angular velocity.
w_w keeps the attitude from spinning freely once the drone coasts; it is zero on a take-off without
rotation, so it changes neither that optimum nor the zero gradient at rest.
Success: ||p(q_N) - p*|| < 0.05 m.

The ground carries the drone's weight for free, so the optimum waits on the ground and lifts off with a burst
that decreases to zero (for N = 100, dt = 20 ms: lift-off at t = 1.24 s, true cost 0.312023, 2.0 cm short;
``vertical_optimum`` computes it). Below the weight, thrust on the ground has no gradient, so no local method
moves a lift-off earlier, and the smoothed solutions lift off late (1.5-1.6 s). RDDP's defaults therefore run
15 iterations of the first sub-problem (eps0 = two hover thrusts, 2.45 N per rotor), which take the drone off
the ground, and end with the time-shift search (rs_ocp.solvers.time_shift: the controls shifted in time, each
shift polished by classical DDP on the true problem) by golden section (``TimeShift("golden", step=10,
scan_iter=8)``: the polished cost has one valley over the shifts here). The Ipopt backend
starts its multiple shooting from the states on a straight line from x0 to the target at rest
(``Problem.xs_init``), whose shooting gaps ask for thrust where the zero-thrust rollout on the ground has no
gradient, with noise from a tenth of a hover thrust, and ends with the true problem
(``defaults.ipopt.polish``) within 600 iterations (on the constrained variant from two hover thrusts, 3 of
the tuning seeds 0-9 ended away from the constraints). The constrained variant keeps RDDP's noise schedule to
its end (300 iterations, 15 per level, rho = gamma = 1.5) and its polish before the time-shift search: the
augmented Lagrangian's polishes need a start near the constraints.
Results and their history: docs/problems/quadrotor-takeoff.md, docs/problems/history.md.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rs_ocp.constraints import CONSTRAINTS_MET, FramePositionBound, FramePositionEquality, StateEquality
from rs_ocp import (AdaptiveSchedule, ContactPoint, ControlCost, DDPOptions, FramePositionCost, IpoptOptions,
                    MethodDefaults, NCPDynamics, Problem, SolverDefaults, StateCost, TimeShift,
                    interpolated_states)
from rs_ocp.dynamics import state_names

from .vertical_lift import optimal_vertical_lift

ARM = 0.1525
DRAG_RATIO = 1e-6 / 6.6e-5


def build_model(mass: float = 0.5, leg: float = 0.05) -> pin.Model:
    """Free-flyer joint 'base', frames 'base_link' (centre) and 'rotor_k', 'foot_k' (k = 0..3)."""
    if mass <= 0 or leg <= 0:
        raise ValueError(f"mass and leg must be > 0, got mass={mass}, leg={leg}")
    model = pin.Model()
    model.name = "quadrotor"
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "base")
    model.appendBodyToJoint(joint, pin.Inertia(mass, np.zeros(3), np.diag([0.0049, 0.0049, 0.0088]) * mass / 0.5),
                            pin.SE3.Identity())
    model.addFrame(pin.Frame("base_link", joint, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    for k, (x, y) in enumerate([(ARM, 0), (0, ARM), (-ARM, 0), (0, -ARM)]):
        model.addFrame(pin.Frame(f"rotor_{k}", joint, 0, pin.SE3(np.eye(3), np.array([x, y, 0.0])),
                                 pin.FrameType.OP_FRAME))
        model.addFrame(pin.Frame(f"foot_{k}", joint, 0, pin.SE3(np.eye(3), np.array([x, y, -leg])),
                                 pin.FrameType.OP_FRAME))
    return model


def thrust_map() -> np.ndarray:
    """A (6, 4): rotor thrusts to the body wrench (force, moment) in the base frame."""
    d, c = ARM, DRAG_RATIO
    return np.array([[0, 0, 0, 0], [0, 0, 0, 0], [1, 1, 1, 1], [0, d, 0, -d], [-d, 0, d, 0], [-c, c, -c, c]],
                    dtype=float)


def vertical_optimum(problem: Problem) -> dict:
    """The optimum of the take-off among vertical ones (equal thrusts): ``vertical_lift.optimal_vertical_lift``
    of the total thrust F_t = 4 f_t, whose cost is w_u sum_t ||f_t||^2 = (w_u / 4) sum_t F_t^2, within
    0 <= F_t <= 4 max_thrust. Returns dict(cost, liftoff_node, liftoff_time [s], us (N, 4) [N] the rotor
    thrusts). Valid for the problem's parameters as built by ``make`` (w_w plays no part: a vertical flight
    does not rotate)."""
    prm = problem.params
    cost, k, thrust = optimal_vertical_lift(prm["mass"], prm["horizon"], prm["dt"], prm["height"], prm["w_p"],
                                            prm["w_u"] / 4, bounds=(0.0, 4 * prm["max_thrust"]))
    us = np.zeros((prm["horizon"], 4))
    us[k:] = thrust[:, None] / 4
    return dict(cost=cost, liftoff_node=k, liftoff_time=k * prm["dt"], us=us)


def make(mass: float = 0.5, leg: float = 0.05, mu: float = 0.7, height: float = 1.0, horizon: int = 100,
         dt: float = 2e-2, w_p: float = 4.0, w_u: float = 1e-3, w_w: float = 1e-3, max_thrust: float = 5.0,
         constrained: bool = False) -> Problem:
    """Take off from rest on the ground to ``height`` metres above the start in ``horizon * dt`` seconds.
    ``constrained``: with the terminal equalities "base at the target and at rest" (its position, and all six
    velocities zero) and the path constraint "base height >= its start" (rs_ocp.constraints); RDDP then ends
    on a polish on the true problem, where the constraints are judged."""
    model = build_model(mass, leg)
    contacts = [ContactPoint(f"foot_{k}", mu=mu) for k in range(4)]
    dynamics = NCPDynamics(model, dt, contacts=contacts, actuation=thrust_map())
    q0 = pin.neutral(dynamics.model)
    q0[2] = leg
    x0 = np.concatenate([q0, np.zeros(6)])
    target = q0[:3] + np.array([0.0, 0.0, height])
    terminal = FramePositionCost(dynamics.model, "base_link", target, w_p, 4)

    def success(xs, us):
        return bool(np.linalg.norm(xs[-1, :3] - target) < 0.05)

    constraints = () if not constrained else (
        FramePositionEquality(dynamics.model, "base_link", target),
        StateEquality(dynamics.state, range(dynamics.model.nq, dynamics.nx), 0.0, name="base at rest"),
        FramePositionBound(dynamics.model, "base_link", lower=q0[2], axis="z"))
    x_goal = x0.copy()
    x_goal[:3] = target
    hover = mass * 9.81 / 4
    spin = StateCost(dynamics.state, 4, np.concatenate([np.zeros(9), w_w * np.ones(3)]), x0)
    return Problem(
        name="quadrotor-takeoff", dynamics=dynamics, running_cost=ControlCost(12, 4, w_u) + spin,
        terminal_cost=terminal,
        x0=x0, horizon=horizon, dt=dt, success_fn=success,
        success_description="base within 5 cm of the target one metre above the start at the final time" +
                            (CONSTRAINTS_MET if constrained else ""),
        defaults=SolverDefaults(AdaptiveSchedule(eps0=2 * hover, alpha0=2e-4, eps_min=hover / 100, alpha_min=1e-6,
                                                 rho=1.5, gamma=1.5, warmup_iters=20),
                                ddp=MethodDefaults(samples=4, max_iter=300 if constrained else 15,
                                                   max_iter_per_level=15, polish=True if constrained else None,
                                                   options=DDPOptions(time_shift=True if constrained else
                                                                      TimeShift("golden", step=10, scan_iter=8))),
                                ipopt=MethodDefaults(samples=4, max_iter=600, max_iter_per_level=30, polish=True,
                                                     eps0=hover / 10,
                                                     options=IpoptOptions(hessian="block-bfgs"))),
        u_lower=np.zeros(4), u_upper=max_thrust * np.ones(4),
        params=dict(mass=mass, leg=leg, mu=mu, height=height, horizon=horizon, dt=dt, w_p=w_p, w_u=w_u, w_w=w_w,
                    max_thrust=max_thrust, **(dict(constrained=True) if constrained else {})),
        constraints=constraints,
        xs_init=interpolated_states(dynamics.state, x0, x_goal, horizon),
        state_names=state_names(dynamics.model), control_names=tuple(f"thrust {k} [N]" for k in range(1, 5)),
        target=target,
    )
