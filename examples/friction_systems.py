"""Three friction problems written as CasADi expressions (docs/tutorials/symbolic.md), each a factory that
``rs-ocp`` can load: ``rs-ocp solve examples/friction_systems.py:block --param mu=0.8``.

Dry friction at velocity level, as in rs_ocp's NCP step: the velocity v_free the step would reach without
friction sticks to zero when the friction impulse (at most F dt) can stop it, else slips by F dt.
"""

import casadi as ca
import numpy as np

from rs_ocp.symbolic import Residual, symbolic_problem


def stick_slip(v_free, impulse_bound):
    """The post-step velocity under dry friction: 0 if |v_free| <= impulse_bound, else shortened by it."""
    return ca.if_else(ca.fabs(v_free) <= impulse_bound, 0, v_free - ca.sign(v_free) * impulse_bound)


def pendulum(friction: float = 1.0, mass: float = 1.0, length: float = 1.0, horizon: int = 200, dt: float = 0.01):
    """Swing a point-mass pendulum up (theta = pi) against joint dry friction [N m]."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    inertia = mass * length**2 * (1 + 1e-6)     # the point mass, and the tiny rotor of problems' pendulum

    def step(x, u, dt):
        v_free = x[1] + dt * (u[0] - mass * 9.81 * length * ca.sin(x[0])) / inertia
        v = stick_slip(v_free, dt * friction / inertia)
        return ca.vertcat(x[0] + dt * v, v)

    tip = ca.vertcat(-length * ca.sin(x[0]), -length * ca.cos(x[0]))
    return symbolic_problem(
        "pendulum", x, u, step=step, dt=dt, horizon=horizon, x0=[0, 0],
        running=Residual(u, 2e-5), terminal=Residual(tip - ca.vertcat(0, length), 2.0),
        success=lambda xs, us: abs(np.angle(np.exp(1j * (xs[-1, 0] - np.pi)))) < 0.05,
        success_description="|theta_N - pi| < 0.05 rad", state_names=("theta [rad]", "omega [rad/s]"),
        control_names=("torque [N m]",), params=dict(friction=friction, mass=mass, length=length))


def block(mu: float = 0.5, mass: float = 1.0, distance: float = 1.0, horizon: int = 100, dt: float = 0.01):
    """Push a block resting on the ground ``distance`` [m] and stop it there, against Coulomb friction mu."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)

    def step(x, u, dt):
        v = stick_slip(x[1] + dt * u[0] / mass, dt * mu * 9.81)
        return ca.vertcat(x[0] + dt * v, v)

    return symbolic_problem(
        "block", x, u, step=step, dt=dt, horizon=horizon, x0=[0, 0],
        running=Residual(u, 1e-4), terminal=Residual(x - ca.vertcat(distance, 0), 10.0),
        success=lambda xs, us: abs(xs[-1, 0] - distance) < 0.05 and abs(xs[-1, 1]) < 0.1,
        success_description="within 5 cm of the target, under 0.1 m/s", state_names=("p [m]", "v [m/s]"),
        control_names=("force [N]",), params=dict(mu=mu, mass=mass, distance=distance))


def cartpole(friction: float = 0.05, cart_mass: float = 1.0, pole_mass: float = 0.2, length: float = 0.5,
             horizon: int = 200, dt: float = 0.01):
    """Swing a cart-pole's pole up (theta = pi, theta = 0 hangs) by a force on the cart, against dry friction
    [N m] in the pole's joint; the cart back at 0."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)     # (cart position, pole angle, their velocities)

    def step(x, u, dt):
        c, s = ca.cos(x[1]), ca.sin(x[1])
        inertia = ca.vertcat(ca.horzcat(cart_mass + pole_mass, pole_mass * length * c),
                             ca.horzcat(pole_mass * length * c, pole_mass * length**2))
        forces = ca.vertcat(u[0] + pole_mass * length * s * x[3] ** 2, -pole_mass * 9.81 * length * s)
        v_free = x[2:] + dt * ca.solve(inertia, forces)
        w = ca.solve(inertia, ca.vertcat(0, 1))      # the velocity change per unit impulse in the pole's joint
        impulse = ca.fmin(ca.fmax(-v_free[1] / w[1], -dt * friction), dt * friction)   # stops it if it can
        v = v_free + w * impulse
        return ca.vertcat(x[:2] + dt * v, v)

    return symbolic_problem(
        "cartpole", x, u, step=step, dt=dt, horizon=horizon, x0=[0, 0, 0, 0],
        running=Residual(u, 1e-4), terminal=[Residual(x[:2] - ca.DM([0, np.pi]), 10.0), Residual(x[2:], 0.1)],
        success=lambda xs, us: abs(np.angle(np.exp(1j * (xs[-1, 1] - np.pi)))) < 0.1 and abs(xs[-1, 0]) < 0.1,
        success_description="pole within 0.1 rad of upright, cart within 0.1 m of 0",
        state_names=("cart [m]", "pole [rad]", "cart velocity [m/s]", "pole velocity [rad/s]"),
        control_names=("force [N]",), params=dict(friction=friction, cart_mass=cart_mass, pole_mass=pole_mass,
                                                   length=length))
