"""Five friction problems written with rs_ocp.symbolic and solved at the defaults rs_ocp derives for them
(none was tuned): what a new user gets from `symbolic_problem(...)` without SolverDefaults.

    python examples/untuned_problems.py [--seeds 10] [--out rs_ocp_out/untuned]

prints, per problem, the derived first noise and precision, and for RDDP and R-Ipopt the success count, the
median true cost against the best found by either, and the largest returned true cost over the initial
guess's (rs_ocp never returns worse than the start without saying so: such a Result has status "diverged").
Each problem is also a factory for `rs-ocp solve examples/untuned_problems.py:cartpole_stiff`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import casadi as ca
import numpy as np

import rs_ocp
from rs_ocp.symbolic import Residual, symbolic_problem

G = 9.81


def _stick_slip(v_free, impulse_bound):
    """The post-step velocity under dry friction: 0 if |v_free| <= impulse_bound, else shortened by it."""
    return ca.if_else(ca.fabs(v_free) <= impulse_bound, 0, v_free - ca.sign(v_free) * impulse_bound)


def _pendulum_step(friction: float):
    """The step (x, u, dt) -> x+ of a 1 kg, 1 m point-mass pendulum, x = (angle from hanging, rate), with
    ``friction`` [N m] of dry friction at its joint."""
    def step(x, u, dt):
        v = _stick_slip(x[1] + dt * (u[0] - G * ca.sin(x[0])), dt * friction)
        return ca.vertcat(x[0] + dt * v, v)
    return step


def cartpole_stiff(friction: float = 0.1, horizon: int = 150, dt: float = 0.01, w_terminal: float = 1e6):
    """Cart-pole swing-up, dry friction on the pole's joint, a stiff terminal weight (1e6 on position and angle)."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)
    mc, mp, length = 1.0, 0.2, 0.5

    def step(x, u, dt):
        c, s = ca.cos(x[1]), ca.sin(x[1])
        inertia = ca.vertcat(ca.horzcat(mc + mp, mp * length * c), ca.horzcat(mp * length * c, mp * length**2))
        forces = ca.vertcat(u[0] + mp * length * s * x[3] ** 2, -mp * G * length * s)
        v_free = x[2:] + dt * ca.solve(inertia, forces)
        w = ca.solve(inertia, ca.vertcat(0, 1))
        impulse = ca.fmin(ca.fmax(-v_free[1] / w[1], -dt * friction), dt * friction)
        v = v_free + w * impulse
        return ca.vertcat(x[:2] + dt * v, v)

    return symbolic_problem(
        "cartpole-stiff", x, u, step=step, dt=dt, horizon=horizon, x0=[0, 0, 0, 0],
        running=Residual(u, 1e-3), terminal=[Residual(x[:2] - ca.DM([0, np.pi]), w_terminal),
                                             Residual(x[2:], w_terminal / 100)],
        success=lambda xs, us: abs(np.angle(np.exp(1j * (xs[-1, 1] - np.pi)))) < 0.1 and abs(xs[-1, 0]) < 0.1,
        success_description="pole within 0.1 rad of upright, cart within 0.1 m of 0",
        params=dict(friction=friction, horizon=horizon, dt=dt, w_terminal=w_terminal))


def block_coulomb(mu: float = 0.4, distance: float = 0.5, horizon: int = 100, dt: float = 0.01):
    """Push a 1 kg block resting on the ground by ``distance`` and stop it there, against Coulomb friction."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)

    def step(x, u, dt):
        v = _stick_slip(x[1] + dt * u[0], dt * mu * G)
        return ca.vertcat(x[0] + dt * v, v)

    return symbolic_problem(
        "block-coulomb", x, u, step=step, dt=dt, horizon=horizon, x0=[0, 0],
        running=Residual(u, 1e-4), terminal=Residual(x - ca.DM([distance, 0]), 1e3),
        success=lambda xs, us: abs(xs[-1, 0] - distance) < 0.02 and abs(xs[-1, 1]) < 0.05,
        success_description="within 2 cm of the target, below 5 cm/s", params=dict(mu=mu, distance=distance))


def pendulum_bounded(max_torque: float = 3.0, friction: float = 0.3, horizon: int = 200, dt: float = 0.02):
    """Swing a pendulum (1 kg, 1 m) up with torques bounded by ``max_torque`` (a third of gravity's): it must
    pump; dry friction at the joint."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return symbolic_problem(
        "pendulum-bounded", x, u, step=_pendulum_step(friction), dt=dt, horizon=horizon, x0=[0, 0],
        running=Residual(u, 1e-3), terminal=[Residual(ca.vertcat(ca.sin(x[0]), 1 + ca.cos(x[0])), 10.0),
                                             Residual(x[1], 1.0)],
        u_lower=[-max_torque], u_upper=[max_torque],
        success=lambda xs, us: abs(np.angle(np.exp(1j * (xs[-1, 0] - np.pi)))) < 0.1 and abs(xs[-1, 1]) < 0.5,
        success_description="within 0.1 rad of upright, below 0.5 rad/s",
        params=dict(max_torque=max_torque, friction=friction))


def two_masses(friction: float = 2.0, stiffness: float = 20.0, horizon: int = 150, dt: float = 0.01):
    """Two 1 kg masses joined by a spring, the first pushed, both on a floor with dry friction of ``friction`` N:
    bring the second 0.5 m over and stop both."""
    x, u = ca.SX.sym("x", 4), ca.SX.sym("u", 1)

    def step(x, u, dt):
        spring = stiffness * (x[1] - x[0])
        v0 = _stick_slip(x[2] + dt * (u[0] + spring), dt * friction)
        v1 = _stick_slip(x[3] - dt * spring, dt * friction)
        return ca.vertcat(x[0] + dt * v0, x[1] + dt * v1, v0, v1)

    return symbolic_problem(
        "two-masses", x, u, step=step, dt=dt, horizon=horizon, x0=[0, 0, 0, 0],
        running=Residual(u, 1e-4), terminal=Residual(x - ca.DM([0.5, 0.5, 0, 0]), 1e4),
        success=lambda xs, us: abs(xs[-1, 1] - 0.5) < 0.03 and np.all(np.abs(xs[-1, 2:]) < 0.05),
        success_description="second mass within 3 cm of 0.5 m, both below 5 cm/s",
        params=dict(friction=friction, stiffness=stiffness))


def pendulum_stiff(friction: float = 1.0, horizon: int = 100, dt: float = 0.02):
    """A pendulum swing-up against 1 N m of dry friction with a stiff terminal weight (1e6) and no bounds."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    return symbolic_problem(
        "pendulum-stiff", x, u, step=_pendulum_step(friction), dt=dt, horizon=horizon, x0=[0, 0],
        running=Residual(u, 1e-2), terminal=Residual(ca.vertcat(x[0] - np.pi, x[1]), 1e6),
        success=lambda xs, us: abs(xs[-1, 0] - np.pi) < 0.05, success_description="within 0.05 rad of upright",
        params=dict(friction=friction))


PROBLEMS = {"cartpole_stiff": cartpole_stiff, "block_coulomb": block_coulomb, "pendulum_bounded": pendulum_bounded,
            "two_masses": two_masses, "pendulum_stiff": pendulum_stiff}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default="rs_ocp_out/untuned")
    args = parser.parse_args(argv)
    rows = []
    for name, make in PROBLEMS.items():
        problem = make()
        d = problem.defaults
        start = problem.true_cost(problem.initial_controls())
        results = {m: [rs_ocp.solve(problem, method=m, smoothing=rs_ocp.Smoothing(), seed=s) for s in range(args.seeds)]
                   for m in ("ddp", "ipopt")}
        best = min(r.cost for rs in results.values() for r in rs if np.isfinite(r.cost))
        print(f"{name}: derived eps0 {d.schedule.eps0:.4g} (rule {d.derivation['eps0_rule_value']:.4g}, "
              f"{len(d.derivation['probes'])} probe(s)), alpha0 {d.schedule.alpha0:.4g}; start cost {start:.6g}; "
              f"best found {best:.6g}")
        for method, rs in results.items():
            costs = np.array([r.cost for r in rs])
            row = dict(problem=name, method=method, eps0=d.schedule.eps0, alpha0=d.schedule.alpha0, start=start,
                       best=best, success=int(sum(r.success for r in rs)), seeds=len(rs),
                       median_cost=float(np.median(costs)), gap=float(np.median(costs) / best - 1),
                       worst_over_start=float(np.max(costs) / start),
                       diverged=int(sum(r.status == "diverged" for r in rs)),
                       median_iterations=float(np.median([r.iterations for r in rs])),
                       median_time=float(np.median([r.wall_time for r in rs])))
            rows.append(row)
            print(f"  {'RDDP' if method == 'ddp' else 'R-Ipopt':8s} {row['success']}/{row['seeds']}  median "
                  f"{row['median_cost']:.6g} ({100 * row['gap']:+.1f} %)  worst / start {row['worst_over_start']:.3g}"
                  f"  diverged {row['diverged']}  {row['median_iterations']:.0f} iterations  "
                  f"{row['median_time']:.2f} s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "untuned.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
