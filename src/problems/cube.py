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

import dataclasses

import numpy as np
import pinocchio as pin

from rs_ocp import (AdaptiveSchedule, ContactPoint, ControlCost, DDPOptions, FramePositionCost, MethodDefaults,
                    NCPDynamics, Problem, SolverDefaults, StateCost)
from rs_ocp.constraints import CONSTRAINTS_MET, FramePositionBound
from rs_ocp.dynamics import state_names

from .vertical_lift import optimal_vertical_lift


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


def _defaults(eps0: float, alpha0: float, samples: int, max_iter: int, warmup_iters: int,
              ipopt_warmup_iters: int | None = None, time_shift: bool = False) -> SolverDefaults:
    """The cubes' solver defaults: noise eps0 [N] and precision alpha0 both shrunk to 1/200 and 1/500, 10
    iterations per sub-problem for RDDP (M = ``samples``, ``max_iter`` in all, a first sub-problem of
    ``warmup_iters``, then the time-shift search where ``time_shift``), Ipopt with 3 redraws, M = 8 and its
    own warm-up where given."""
    return SolverDefaults(AdaptiveSchedule(eps0=eps0, alpha0=alpha0, eps_min=eps0 / 200, alpha_min=alpha0 / 500,
                                           warmup_iters=warmup_iters),
                          ddp=MethodDefaults(samples=samples, max_iter=max_iter, max_iter_per_level=10,
                                             options=DDPOptions(time_shift=True) if time_shift else None),
                          ipopt=MethodDefaults(samples=8, max_iter=400, max_iter_per_level=30, redraws=3,
                                               warmup_iters=ipopt_warmup_iters))


def _make(name: str, target_offset: np.ndarray, mass: float, half_side: float, mu: float, horizon: int,
          dt: float, w_u: float, w_p: float, w_v: float, defaults: SolverDefaults, params: dict) -> Problem:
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
        defaults=defaults,
        params=params,
        state_names=state_names(dynamics.model), control_names=("force x [N]", "force y [N]", "force z [N]"),
        target=target,
    )


def make_lift(mass: float = 1.0, half_side: float = 0.1, mu: float = 0.5, lift: float = 0.3,
              horizon: int = 100, dt: float = 1e-2, w_u: float = 1e-6, w_p: float = 10.0,
              w_v: float = 0.1) -> Problem:
    """Lift the cube by ``lift`` metres in ``horizon * dt`` seconds. The control weight is small (1e-6):
    the ground resets the height of every sample that does not lift off, so d z_N / d u_t is tiny and a
    heavier control cost keeps the Newton steps too short to ever lift it.

    Its optimum is a straight lift (``vertical_optimum``): on the ground until 0.57 s, then a burst. The
    lift-off moves only while the noise is above the weight, so the defaults hold the first noise (1.5 m g)
    for a 100-iteration warm-up with M = 8, and RDDP ends with the time-shift search (rs_ocp.solvers.time_shift),
    which sets the lift-off at the optimum's; the Ipopt backend keeps a warm-up of 20 iterations and M = 8."""
    params = dict(mass=mass, half_side=half_side, mu=mu, lift=lift, horizon=horizon, dt=dt, w_u=w_u, w_p=w_p,
                  w_v=w_v)
    eps0, alpha0 = 1.5 * mass * 9.81, 2e-4
    defaults = _defaults(eps0, alpha0, samples=8, max_iter=180, warmup_iters=100, ipopt_warmup_iters=20,
                         time_shift=True)
    return _make("cube-lift", np.array([0.0, 0.0, lift]), mass, half_side, mu, horizon, dt, w_u, w_p, w_v,
                 defaults, params)


def vertical_optimum(problem: Problem) -> dict:
    """The optimum of cube-lift among straight lifts (``vertical_lift.optimal_vertical_lift`` of the vertical
    force, unbounded, with the terminal velocity's weight w_v): dict(cost, liftoff_node, liftoff_time [s],
    us (N, 3) [N] the force on the centre). Valid for the problem as built by ``make_lift``."""
    prm = problem.params
    if "lift" not in prm:
        raise ValueError(f"vertical_optimum is for cube-lift, got {problem.name!r}")
    cost, k, force = optimal_vertical_lift(prm["mass"], prm["horizon"], prm["dt"], prm["lift"], prm["w_p"],
                                           prm["w_u"], w_v=prm["w_v"])
    us = np.zeros((prm["horizon"], 3))
    us[k:, 2] = force
    return dict(cost=cost, liftoff_node=k, liftoff_time=k * prm["dt"], us=us)


def make_slide(mass: float = 1.0, half_side: float = 0.1, mu: float = 0.5, slide: float = 0.3,
               horizon: int = 100, dt: float = 1e-2, w_u: float = 1e-4, w_p: float = 10.0,
               w_v: float = 0.1, constrained: bool = False) -> Problem:
    """Slide the cube by ``slide`` metres along x on the ground in ``horizon * dt`` seconds; ``constrained``:
    with the path constraint "the centre never more than 1 cm above its start" (it must slide, not hop)."""
    params = dict(mass=mass, half_side=half_side, mu=mu, slide=slide, horizon=horizon, dt=dt, w_u=w_u, w_p=w_p,
                  w_v=w_v, **(dict(constrained=True) if constrained else {}))
    eps0, alpha0 = 3.0 * mu * mass * 9.81, 5e-2
    defaults = _defaults(eps0, alpha0, samples=4, max_iter=120, warmup_iters=12)
    problem = _make("cube-slide", np.array([slide, 0.0, 0.0]), mass, half_side, mu, horizon, dt, w_u, w_p, w_v,
                    defaults, params)
    if constrained:
        problem = dataclasses.replace(problem, constraints=(
            FramePositionBound(problem.dynamics.model, "cube_center", upper=half_side + 0.01, axis="z"),),
            success_description=problem.success_description + CONSTRAINTS_MET)
    return problem
