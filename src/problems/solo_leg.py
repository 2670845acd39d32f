"""One leg of the Solo robot jumping (the paper's section "Controlling contact interactions in robotics").

The paper's hopper is "one leg of the Solo robot similar to [Viereck et al. 2018]": the ODRI leg test stand, a
carriage holding Solo's 2-dof leg and its motor electronics on a vertical linear guide (open-dynamic-robot-
initiative/open_robot_actuator_hardware, mechanics/leg_test_stand_v1: "weight carriage with electronics and
2dof leg: 650g", "Vertical Range: 85cm", "Hip height: 7cm - 92cm"). ``model="test-stand"`` (the default) builds
it: the leg's links (upper leg with the knee motor 0.149 kg, lower leg 0.038 kg) and joints FL_HFE, FL_KFE from
example-robot-data's solo12 URDF, on a vertical prismatic joint 'root_joint' whose body (carriage, hip motor,
electronics) weighs the rest of the 650 g, the hip height kept within [7, 92] cm by the guide's stops.
``model="whole-robot"`` is the harder variant of earlier rounds: the whole 2.5 kg robot on that one leg (the
other legs locked straight down), the underside of its body touching the ground. Either way a 3-dof hopper,
q = (base height [m], hip, knee [rad]), v in R^3; the controls are the hip and knee torques u (2,) [N m],
bounded by ``max_torque`` (default: Solo's actuator limit, 0.025 N m/A x 12 A x 9 = 2.7 N m, robot_properties_
solo; 8 N m on the whole robot); the base is not actuated. The joints carry Solo's reflected rotor inertia
(armature 4.5e-6 kg m^2 x 9^2). The foot (frame FL_FOOT) and the knee (FL_KFE) touch the ground with Coulomb
friction. The hip moves within +-``hip_range`` and the knee within [``knee_min``, ``knee_stop``]: a mechanical
stop keeps it from extending past ``knee_stop`` (3 degrees of hyper-extension, as a human knee locks), and by
default from folding past -pi. It starts standing on that stop, stretched, the foot under the hip, at rest:
with zero torques gravity presses the knee into the stop and it stays standing (straight or slightly bent, it
would buckle). There a small torque moves nothing (the foot sticks, the knee stays on its stop), so classical
DDP has df/du = 0.

J = w_p (z_base(q_N) - z*)^2 + sum_t (w_u ||u_t||^2 + w_v ||(hip, knee) velocities||^2) with z* ``height``
above the start. The leg is longest when stretched, so the base can only get there in flight: the solver
must discover that the leg has to bend (leave the stop), then push off. Success: |z_base(q_N) - z*| < 0.03 m.

The initial guess holds the stance: the knee pressed into its stop by ``hold_torque`` at every node, the hip
free, and the control cost is measured from that hold. On the true dynamics the hold changes nothing (zero
torques stand as well); on the smoothed dynamics it keeps the smoothed nominal standing, where noise on a knee
resting on its stop would otherwise flex it and fold the leg onto the ground.

dt = 2.5 ms because the leg's joints turn at 50+ rad/s in a jump. On both models RDDP ends with the
time-shift search (``DDPOptions(time_shift=True)``: the controls shifted in time, each shift polished by
classical DDP on the true problem), which moves the jump's timing, then the control-scaling search
(``control_scaling=True``: the hip's or the knee's torques scaled, each candidate polished), which takes back
the torque the smoothed solutions spend holding the hip on its stop, where it has no gradient, then the
stop-release polish (``stop_release=True``: the hip's and the knee's stops that the jump reaches, bar the
knee's stance stop, as path constraints for one polish), which leads the joints off them. The solver
defaults and what they achieve: docs/problems/solo-leg-jump.md; how they were chosen: docs/problems/history.md.

Needs example-robot-data (``pip install "rs_ocp[robots]"``; Crocoddyl brings it too).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rs_ocp import (AdaptiveSchedule, ContactPoint, ControlCost, DDPOptions, FramePositionCost, MethodDefaults,
                    NCPDynamics, Problem, SolverDefaults, StateCost)
from rs_ocp.dynamics import state_names

LEG_JOINTS = ("FL_HFE", "FL_KFE")
MODELS = ("test-stand", "whole-robot")
ROTOR_INERTIA = 4.5e-6   # kg m^2, Solo's motors (robot_properties_solo), behind a 9:1 transmission
GEAR_RATIO = 9.0
SOLO_MAX_TORQUE = 0.025 * 12.0 * GEAR_RATIO   # N m: torque constant 0.025 N m/A, 12 A, 9:1 (robot_properties_solo)
TEST_STAND_MASS = 0.65             # kg, carriage + electronics + 2-dof leg (leg_test_stand_v1/README.md)
TEST_STAND_HIP_HEIGHT = (0.07, 0.92)   # m, the guide's stops (leg_test_stand_v1/README.md)
BASE_HALF_HEIGHT = 0.025   # m, the underside of Solo's body below the base frame (whole-robot model)

# both models: RDDP ends with the time-shift search (rs_ocp.solvers.time_shift), which moves the jump's timing,
# then the control-scaling search (rs_ocp.solvers.control_scaling), which takes back the effort a joint spends
# on its stop, then the stop-release polish (rs_ocp.solvers.stop_release), which leads a joint off the stops it
# reaches (the schedule tuned on the whole robot in earlier rounds, the searches on the test stand)
DEFAULTS = SolverDefaults(AdaptiveSchedule(eps0=1.0, alpha0=1e-2, eps_min=1e-2, alpha_min=1e-4, warmup_iters=20,
                                           redraws=3, polish=True),
                          ddp=MethodDefaults(samples=16, max_iter=300, max_iter_per_level=20,
                                             options=DDPOptions(time_shift=True, control_scaling=True,
                                                                stop_release=True)),
                          ipopt=MethodDefaults(samples=16, max_iter=400, max_iter_per_level=30))


def build_model(model: str = "test-stand") -> pin.Model:
    """The hopper: joints 'root_joint' (prismatic z), 'FL_HFE', 'FL_KFE' with the frames of the solo12 URDF.
    "test-stand": the base body is the test stand's carriage, TEST_STAND_MASS in all with the leg's links;
    "whole-robot": the base body is the rest of the robot (2.5 kg in all)."""
    if model not in MODELS:
        raise ValueError(f"solo-leg-jump: parameter model must be one of {', '.join(MODELS)}, got {model!r}")
    try:
        import example_robot_data
    except ImportError as exc:
        raise ImportError("solo-leg-jump needs the solo12 URDF of example-robot-data: "
                          "pip install 'rs_ocp[robots]' (or example-robot-data-loaders)") from exc
    urdf = "solo_description/robots/solo12.urdf"
    full = pin.buildModelFromUrdf(f"{example_robot_data.getModelPath(urdf)}/{urdf}", pin.JointModelPZ())
    keep = {"root_joint", *LEG_JOINTS}
    locked = [full.getJointId(name) for name in full.names[1:] if name not in keep]
    reduced = pin.buildReducedModel(full, locked, pin.neutral(full))
    reduced.name = f"solo-leg-{model}"
    reduced.armature[1:] = ROTOR_INERTIA * GEAR_RATIO**2
    if model == "test-stand":
        leg = sum(reduced.inertias[j].mass for j in range(2, reduced.njoints))
        # the carriage only translates, so its rotational inertia never acts: a point mass at the hip
        reduced.inertias[1] = pin.Inertia(TEST_STAND_MASS - leg, np.zeros(3), np.zeros((3, 3)))
    return reduced


def make(mu: float = 0.9, height: float = 0.3, horizon: int = 320, dt: float = 2.5e-3, w_p: float = 1000.0,
         w_u: float = 5e-4, w_v: float = 5e-5, knee_stop: float = 0.05, hip_range: float = np.pi / 2,
         knee_min: float = -np.pi, max_torque: float = SOLO_MAX_TORQUE, hold_torque: float = 0.3,
         model: str = "test-stand") -> Problem:
    """Jump so that the base is ``height`` metres above its start at t = horizon * dt (the test stand by default;
    ``model="whole-robot"`` for the heavy variant, registered as solo-leg-jump-heavy)."""
    if not 0 <= hold_torque <= max_torque:
        raise ValueError(f"hold_torque must be in [0, max_torque={max_torque}], got {hold_torque}")
    if knee_stop <= 0:
        raise ValueError(f"knee_stop must be > 0 (a hyper-extension stop), got {knee_stop}")
    if not -np.pi <= knee_min < 0:
        raise ValueError(f"knee_min must be in [-pi, 0) (the knee folded), got {knee_min}")
    robot = build_model(model)
    hold = np.array([0.0, hold_torque])    # the initial guess
    q0 = np.array([0.0, -knee_stop / 2, knee_stop])     # on the stop, the foot under the hip
    data = robot.createData()
    pin.framesForwardKinematics(robot, data, q0)
    q0[0] = -data.oMf[robot.getFrameId("FL_FOOT")].translation[2]   # the foot on the ground z = 0
    contacts = [ContactPoint("FL_FOOT", mu=mu), ContactPoint("FL_KFE", mu=mu)]
    limits = {"FL_HFE": (-hip_range, hip_range), "FL_KFE": (knee_min, knee_stop)}
    if model == "test-stand":
        limits["root_joint"] = TEST_STAND_HIP_HEIGHT      # the hip frame is at the base's height
    else:
        contacts.append(ContactPoint("base_link", (0.0, 0.0, -BASE_HALF_HEIGHT), mu=mu))
    dynamics = NCPDynamics(robot, dt, contacts=contacts, joint_limits=limits, actuated_joints=list(LEG_JOINTS))
    x0 = np.concatenate([q0, np.zeros(3)])
    pin.framesForwardKinematics(dynamics.model, dynamics.data, q0)
    start = dynamics.data.oMf[dynamics.model.getFrameId("base_link")].translation.copy()
    target = start + np.array([0.0, 0.0, height])
    terminal = FramePositionCost(dynamics.model, "base_link", target, w_p, 2, axes=np.array([0.0, 0.0, 1.0]))

    def success(xs, us):
        return bool(abs(xs[-1, 0] - x0[0] - height) < 0.03)

    return Problem(
        name="solo-leg-jump" if model == "test-stand" else "solo-leg-jump-heavy", dynamics=dynamics,
        terminal_cost=terminal,
        running_cost=ControlCost(6, 2, w_u) + StateCost(dynamics.state, 2, np.array([0, 0, 0, 0, w_v, w_v]), x0),
        x0=x0, horizon=horizon, dt=dt, success_fn=success, u_lower=-max_torque * np.ones(2),
        u_upper=max_torque * np.ones(2),
        success_description=f"base within 3 cm of {height:g} m above its start at the final time",
        defaults=DEFAULTS,
        params=dict(mu=mu, height=height, horizon=horizon, dt=dt, w_p=w_p, w_u=w_u, w_v=w_v, knee_stop=knee_stop,
                    hip_range=hip_range, knee_min=knee_min, max_torque=max_torque, hold_torque=hold_torque,
                    model=model),
        state_names=state_names(dynamics.model), control_names=("hip torque [N m]", "knee torque [N m]"),
        target=target, u_init=hold,
    )


def make_heavy(max_torque: float = 8.0, hold_torque: float = 1.0, **params) -> Problem:
    """The whole 2.5 kg robot on one leg, torques bounded at 8 N m (about three times Solo's limit, what that
    mass needs to reach the band): a harder jump than the test stand's."""
    if params.get("model", "whole-robot") != "whole-robot":
        raise ValueError("solo-leg-jump-heavy: parameter model is 'whole-robot' (the test stand is solo-leg-jump)")
    params.pop("model", None)
    return make(max_torque=max_torque, hold_torque=hold_torque, model="whole-robot", **params)


make_heavy.extends = make   # the parameters it forwards (problems.parameters)
