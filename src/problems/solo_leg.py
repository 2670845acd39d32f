"""One leg of the Solo robot jumping (the paper's section "Controlling contact interactions in robotics").

The model is example-robot-data's solo12 URDF with its floating base replaced by a vertical prismatic joint
'root_joint' and every joint but the front-left hip and knee (FL_HFE, FL_KFE) locked at zero, the other legs
straight down: a 3-dof hopper, q = (base height, hip, knee) in R^3, v in R^3, whose base carries the whole
robot (2.5 kg). The controls are the hip and knee torques u (2,) [N m], bounded by ``max_torque``; the base
is not actuated. The joints carry Solo's reflected rotor inertia (armature 4.5e-6 kg m^2 x 9^2). The foot
(frame FL_FOOT) touches the ground with Coulomb friction, and so do the knee (FL_KFE) and the underside of
the body, so that a folded leg and a dropped base rest on the ground instead of passing through it. The hip
moves within +-``hip_range`` and a mechanical stop keeps the knee from extending past ``knee_stop``
(3 degrees of hyper-extension, as a human knee locks). It starts standing on that stop, stretched, the foot
under the hip, at rest: with zero torques gravity presses the knee into the stop and it stays standing
(straight or slightly bent, it would buckle). There a small torque moves nothing (the foot sticks, the knee
stays on its stop), so classical DDP has df/du = 0.

J = w_p (z_base(q_N) - z*)^2 + sum_t (w_u ||u_t||^2 + w_v ||(hip, knee) velocities||^2) with z* ``height``
above the start. The leg is longest when stretched, so the base can only get there in flight: the solver
must discover that the leg has to bend (leave the stop), then push off. Success: |z_base(q_N) - z*| < 0.03 m.

The initial guess holds the stance: the knee pressed into its stop by ``hold_torque`` (1 N m) at every node,
the hip free, and the control cost is measured from that hold. On the true dynamics the hold changes
nothing (zero torques stand as well); on the smoothed dynamics it keeps the smoothed nominal standing, where
noise on a knee resting on its stop would otherwise flex it and fold the leg onto the ground.

The defaults: M = 16 samples drawn anew every iteration, eps0 = 1 N m halved per sub-problem down to
0.01 N m, 20 iterations per sub-problem, up to 3 redraws of a sub-problem that ends no better than the
initial guess (AdaptiveSchedule), then the polish, classical DDP on the true problem, within 300 iterations.
dt = 2.5 ms because the leg's joints turn at 50+ rad/s in a jump; the torque bound of +-8 N m (about three
times Solo's actuator limit) is what the 2.5 kg base on one leg needs to reach the band. What they achieve
and how these choices were made: docs/problems/solo-leg-jump.md and docs/problems/history.md.

Needs example-robot-data (``pip install "rs_ocp[robots]"``; Crocoddyl brings it too).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rs_ocp import (AdaptiveSchedule, ContactPoint, ControlCost, FramePositionCost, MethodDefaults, NCPDynamics,
                    Problem, SolverDefaults, StateCost)
from rs_ocp.dynamics import state_names

LEG_JOINTS = ("FL_HFE", "FL_KFE")
ROTOR_INERTIA = 4.5e-6   # kg m^2, Solo's motors (robot_properties_solo), behind a 9:1 transmission
GEAR_RATIO = 9.0
BASE_HALF_HEIGHT = 0.025   # m, the underside of Solo's body below the base frame


def build_model() -> pin.Model:
    """The reduced solo12 model: joints 'root_joint' (prismatic z), 'FL_HFE', 'FL_KFE'; frames of the URDF."""
    try:
        import example_robot_data
    except ImportError as exc:
        raise ImportError("solo-leg-jump needs the solo12 URDF of example-robot-data: "
                          "pip install 'rs_ocp[robots]' (or example-robot-data-loaders)") from exc
    urdf = "solo_description/robots/solo12.urdf"
    full = pin.buildModelFromUrdf(f"{example_robot_data.getModelPath(urdf)}/{urdf}", pin.JointModelPZ())
    keep = {"root_joint", *LEG_JOINTS}
    locked = [full.getJointId(name) for name in full.names[1:] if name not in keep]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    model.name = "solo-leg"
    model.armature[1:] = ROTOR_INERTIA * GEAR_RATIO**2
    return model


def make(mu: float = 0.9, height: float = 0.3, horizon: int = 320, dt: float = 2.5e-3, w_p: float = 1000.0,
         w_u: float = 5e-4, w_v: float = 5e-5, knee_stop: float = 0.05, hip_range: float = np.pi / 2,
         max_torque: float = 8.0, hold_torque: float = 1.0) -> Problem:
    """Jump so that the base is ``height`` metres above its start at t = horizon * dt."""
    if not 0 <= hold_torque <= max_torque:
        raise ValueError(f"hold_torque must be in [0, max_torque={max_torque}], got {hold_torque}")
    if knee_stop <= 0:
        raise ValueError(f"knee_stop must be > 0 (a hyper-extension stop), got {knee_stop}")
    model = build_model()
    hold = np.array([0.0, hold_torque])    # the initial guess
    q0 = np.array([0.0, -knee_stop / 2, knee_stop])     # on the stop, the foot under the hip
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    q0[0] = -data.oMf[model.getFrameId("FL_FOOT")].translation[2]   # the foot on the ground z = 0
    contacts = [ContactPoint("FL_FOOT", mu=mu), ContactPoint("FL_KFE", mu=mu),
                ContactPoint("base_link", (0.0, 0.0, -BASE_HALF_HEIGHT), mu=mu)]
    dynamics = NCPDynamics(model, dt, contacts=contacts,
                           joint_limits={"FL_HFE": (-hip_range, hip_range), "FL_KFE": (-np.pi, knee_stop)},
                           actuated_joints=list(LEG_JOINTS))
    x0 = np.concatenate([q0, np.zeros(3)])
    pin.framesForwardKinematics(dynamics.model, dynamics.data, q0)
    start = dynamics.data.oMf[dynamics.model.getFrameId("base_link")].translation.copy()
    target = start + np.array([0.0, 0.0, height])
    terminal = FramePositionCost(dynamics.model, "base_link", target, w_p, 2, axes=np.array([0.0, 0.0, 1.0]))

    def success(xs, us):
        return bool(abs(xs[-1, 0] - x0[0] - height) < 0.03)

    return Problem(
        name="solo-leg-jump", dynamics=dynamics, terminal_cost=terminal,
        running_cost=ControlCost(6, 2, w_u) + StateCost(dynamics.state, 2, np.array([0, 0, 0, 0, w_v, w_v]), x0),
        x0=x0, horizon=horizon, dt=dt, success_fn=success, u_lower=-max_torque * np.ones(2),
        u_upper=max_torque * np.ones(2),
        success_description=f"base within 3 cm of {height:g} m above its start at the final time",
        defaults=SolverDefaults(AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=1e-2, alpha_min=1e-4, warmup_iters=20,
                                                 redraws=3, polish=True),
                                ddp=MethodDefaults(samples=16, max_iter=300, max_iter_per_level=20),
                                ipopt=MethodDefaults(samples=16, max_iter=400, max_iter_per_level=30)),
        params=dict(mu=mu, height=height, horizon=horizon, dt=dt, w_p=w_p, w_u=w_u, w_v=w_v, knee_stop=knee_stop,
                    hip_range=hip_range, max_torque=max_torque, hold_torque=hold_torque),
        state_names=state_names(dynamics.model), control_names=("hip torque [N m]", "knee torque [N m]"),
        target=target, u_init=hold,
    )
