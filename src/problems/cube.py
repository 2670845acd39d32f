"""A free-flying cube resting on the ground, pushed by a wrench at its centre: lift it or slide it
(the paper's Fig. "cube", after Werling et al. 2021).

The cube (mass m, side 2h) has a free-flyer joint 'cube' (x = (position, quaternion, body twist), nq = 7,
nv = 6) and Coulomb contacts (mu) at its four bottom corners with the ground z = 0. The controls u (3,) are the
force on its centre, expressed in the cube frame (no torque: a scalar noise level on mixed force and torque
units would spin the light cube long before it moved it). It starts at rest on the ground. An upward force
below m g does not lift it and a horizontal push below mu m g does not slide it, so at zero controls every
contact sticks and df/du = 0: classical DDP has no gradient.
J = sum_t w_u ||u_t||^2 + w_p ||p(q_N) - p*||^2 + w_v ||v_N||^2 with p the centre.
cube-lift: p* = (0, 0, h + lift); cube-slide: p* = (slide, 0, h). Success: ||p(q_N) - p*|| < 0.05 m.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rs_ocp import ContactPoint, ControlCost, FramePositionCost, NCPDynamics, Problem, SolverDefaults, StateCost


def build_model(mass: float = 1.0, half_side: float = 0.1) -> pin.Model:
    """Free-flyer joint 'cube', a homogeneous box, frame 'cube_center'."""
    if mass <= 0 or half_side <= 0:
        raise ValueError(f"mass and half_side must be > 0, got mass={mass}, half_side={half_side}")
    model = pin.Model()
    model.name = "cube"
    joint = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "cube")
    side = 2 * half_side
    model.appendBodyToJoint(joint, pin.Inertia.FromBox(mass, side, side, side), pin.SE3.Identity())
    model.addFrame(pin.Frame("cube_center", joint, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return model


def corner_contacts(half_side: float, mu: float, bottom_only: bool = True) -> list[ContactPoint]:
    """ContactPoints at the cube's corners (the four bottom ones, or all eight)."""
    heights = (-half_side,) if bottom_only else (-half_side, half_side)
    return [ContactPoint("cube_center", (sx * half_side, sy * half_side, sz), mu)
            for sz in heights for sx in (-1, 1) for sy in (-1, 1)]


def _make(name: str, target_offset: np.ndarray, mass: float, half_side: float, mu: float, horizon: int,
          dt: float, w_u: float, w_p: float, w_v: float, eps0: float, alpha0: float, warmup: int,
          params: dict) -> Problem:
    model = build_model(mass, half_side)
    dynamics = NCPDynamics(model, dt, contacts=corner_contacts(half_side, mu),
                           actuation=np.vstack([np.eye(3), np.zeros((3, 3))]))
    q0 = pin.neutral(dynamics.model)
    q0[2] = half_side
    x0 = np.concatenate([q0, np.zeros(6)])
    target = q0[:3] + target_offset
    position = FramePositionCost(dynamics.model, "cube_center", target, w_p, 3)
    terminal = position + StateCost(dynamics.state, 3, np.concatenate([np.zeros(6), w_v * np.ones(6)]), x0)

    def success(xs, us):
        return bool(np.linalg.norm(xs[-1, :3] - target) < 0.05)

    return Problem(
        name=name, dynamics=dynamics, running_cost=ControlCost(12, 3, w_u), terminal_cost=terminal, x0=x0,
        horizon=horizon, dt=dt, success_fn=success,
        success_description="cube centre within 5 cm of the target at the final time",
        defaults=SolverDefaults(eps0=eps0, alpha0=alpha0, eps_min=eps0 / 200, alpha_min=alpha0 / 500, samples=4,
                                max_iter=120, max_iter_per_level=10, warmup_iters=warmup, ipopt_redraws=3,
                                ipopt_samples=8),
        params=params,
        target=target,
    )


def make_lift(mass: float = 1.0, half_side: float = 0.1, mu: float = 0.5, lift: float = 0.3,
              horizon: int = 100, dt: float = 1e-2, w_u: float = 1e-6, w_p: float = 10.0,
              w_v: float = 0.1) -> Problem:
    """Lift the cube by ``lift`` metres in ``horizon * dt`` seconds. The control weight is small (1e-6):
    the ground resets the height of every sample that does not lift off, so d z_N / d u_t is tiny and a
    heavier control cost keeps the Newton steps too short to ever lift it. Its defaults keep the noise high
    (1.5 m g) for a 20-iteration warm-up: with less, lift-off was found too late in the horizon (a local
    optimum) on 2 seeds of 5."""
    params = dict(mass=mass, half_side=half_side, mu=mu, lift=lift, horizon=horizon, dt=dt, w_u=w_u, w_p=w_p,
                  w_v=w_v)
    return _make("cube-lift", np.array([0.0, 0.0, lift]), mass, half_side, mu, horizon, dt, w_u, w_p, w_v,
                 eps0=1.5 * mass * 9.81, alpha0=2e-4, warmup=20, params=params)


def make_slide(mass: float = 1.0, half_side: float = 0.1, mu: float = 0.5, slide: float = 0.3,
               horizon: int = 100, dt: float = 1e-2, w_u: float = 1e-4, w_p: float = 10.0,
               w_v: float = 0.1) -> Problem:
    """Slide the cube by ``slide`` metres along x on the ground in ``horizon * dt`` seconds."""
    params = dict(mass=mass, half_side=half_side, mu=mu, slide=slide, horizon=horizon, dt=dt, w_u=w_u, w_p=w_p,
                  w_v=w_v)
    return _make("cube-slide", np.array([slide, 0.0, 0.0]), mass, half_side, mu, horizon, dt, w_u, w_p, w_v,
                 eps0=3.0 * mu * mass * 9.81, alpha0=5e-2, warmup=12, params=params)
