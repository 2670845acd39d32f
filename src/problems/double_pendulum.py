"""Double pendulum swing-up with dry friction on both joints, actuated at one joint (paper, Fig. double pendulum).

Two point-mass links on revolute joints 'shoulder' and 'elbow' about y; x = (q1, q2, v1, v2), q = 0 hangs down.
Only ``actuated`` ('shoulder': a pendubot, or 'elbow': an acrobot) receives a torque. Dry friction
``friction`` [N m] on both joints. J = sum_t w_u u_t^2 + w_p ||p_tip(q_N) - p*||^2 + w_v ||v_N||^2 with
p* = (0, 0, l1 + l2), the tip upright. Success: ||p_tip(q_N) - p*|| < 0.05 m.
RDDP's seeds end on swing-ups of different timing (local optima, median +39 % over the best known); its
defaults end with the time-shift search by golden section (rs_ocp.solvers.time_shift), which brings the median
within 0.2 % of it. Results and their history: docs/problems/double-pendulum-friction.md, docs/problems/history.md.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rs_ocp import (AdaptiveSchedule, ControlCost, DDPOptions, FramePositionCost, IpoptOptions, MethodDefaults,
                    NCPDynamics, Problem, SolverDefaults, StateCost, TimeShift)
from rs_ocp.dynamics import state_names


def build_model(masses=(1.0, 1.0), lengths=(0.5, 0.5)) -> pin.Model:
    """Joints 'shoulder' and 'elbow' (revolute y), point masses at the link ends, frame 'tip'."""
    if min(masses) <= 0 or min(lengths) <= 0:
        raise ValueError("masses and lengths must be > 0")
    model = pin.Model()
    model.name = "double_pendulum"
    parent, placement = 0, pin.SE3.Identity()
    for name, m, l in zip(("shoulder", "elbow"), masses, lengths):
        joint = model.addJoint(parent, pin.JointModelRY(), placement, name)
        end = np.array([0.0, 0.0, -l])
        model.appendBodyToJoint(joint, pin.Inertia(m, end, 1e-6 * np.eye(3)), pin.SE3.Identity())
        parent, placement = joint, pin.SE3(np.eye(3), end)
    model.addFrame(pin.Frame("tip", parent, 0, placement, pin.FrameType.OP_FRAME))
    return model


def make(masses=(1.0, 1.0), lengths=(0.5, 0.5), friction: float = 0.1, actuated: str = "shoulder",
         horizon: int = 250, dt: float = 1e-2, w_u: float = 1e-4, w_p: float = 10.0, w_v: float = 0.1
         ) -> Problem:
    """The double-pendulum swing-up from rest, hanging, with zero initial controls."""
    if actuated not in ("shoulder", "elbow"):
        raise ValueError(f"actuated must be 'shoulder' or 'elbow', got {actuated!r}")
    if friction < 0:
        raise ValueError(f"friction must be >= 0, got {friction}")
    model = build_model(masses, lengths)
    dynamics = NCPDynamics(model, dt, joint_friction={"shoulder": friction, "elbow": friction},
                           actuated_joints=[actuated])
    target = np.array([0.0, 0.0, sum(lengths)])
    terminal = FramePositionCost(dynamics.model, "tip", target, w_p, dynamics.nu) + StateCost(
        dynamics.state, dynamics.nu, np.array([0.0, 0.0, w_v, w_v]), np.zeros(4))
    tip = terminal.terms[0]

    def success(xs, us):
        return bool(np.linalg.norm(tip.position(xs[-1, :2]) - target) < 0.05)

    eps0 = 12.0 * max(friction, 0.1)
    return Problem(
        name="double-pendulum-friction", dynamics=dynamics, running_cost=ControlCost(4, 1, w_u),
        terminal_cost=terminal, x0=np.zeros(4), horizon=horizon, dt=dt, success_fn=success,
        success_description="tip within 5 cm of the upright position at the final time",
        defaults=SolverDefaults(AdaptiveSchedule(eps0=eps0, alpha0=5e-2, eps_min=5e-3, alpha_min=1e-4, warmup_iters=12),
                                ddp=MethodDefaults(samples=4, max_iter=150, max_iter_per_level=10,
                                                   options=DDPOptions(time_shift=TimeShift("golden"))),
                                ipopt=MethodDefaults(samples=4, max_iter=400, max_iter_per_level=30,
                                                     options=IpoptOptions(hessian="block-bfgs"))),
        params=dict(masses=tuple(masses), lengths=tuple(lengths), friction=friction, actuated=actuated,
                    horizon=horizon, dt=dt, w_u=w_u, w_p=w_p, w_v=w_v),
        state_names=state_names(dynamics.model), control_names=("shoulder torque [N m]",),
        target=target,
    )
