"""Is the Solo-leg jump feasible under its torque bounds? A search on the true dynamics, then DDP.

This script checks that the task itself is achievable, without gradients or smoothing, then polishes the best
controls found with classical DDP (no smoothing): the hand-made jump that RDDP's results are compared with.
Two searches: ``--search squat`` (default, seconds) tries a hand-made feedback law, the motion a person would
script: crouch by PD-tracking a knee angle with the foot kept under the hip, then push with full torques
until the knee is straight, then hold the leg, over a grid of crouch depths, crouch durations and hip
pushes; ``--search de`` runs scipy's differential evolution over ``--segments`` piecewise-constant hip and
knee torques (minutes, no prior knowledge of the motion). Both minimise the problem's true cost by rollouts
alone. It prints the costs and heights and draws the polished motion (filmstrip.png, convergence.png) into
``--out``. ``--controls FILE`` polishes a saved (N, 2) control sequence (numpy .npy) instead of searching.
``--problem solo-leg-jump-heavy`` runs it on the whole robot on one leg.

    python examples/solo_leg_feasibility.py                           # about 1 min
    python examples/solo_leg_feasibility.py --search de --seed 0      # about 15 min
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution

import problems
from rs_ocp import plotting, solve
from rs_ocp.cli import parse_params


def piecewise_constant(z: np.ndarray, horizon: int, nu: int) -> np.ndarray:
    """Controls (horizon, nu) holding each of the len(z) / nu segment values for an equal share of the nodes."""
    segments = z.reshape(-1, nu)
    index = np.minimum((np.arange(horizon) * len(segments)) // horizon, len(segments) - 1)
    return segments[index]


def squat_and_push(problem, knee_target: float, crouch_time: float, hip_share: float) -> np.ndarray:
    """Controls (N, 2) of the feedback law rolled out on the true dynamics: PD to (hip, knee) = (-k / 2, k), the
    foot under the hip, until crouch_time; then torques (hip_share, 1) x max while the knee is bent and the base
    below its start + 1 cm; then PD holding the leg slightly bent (flight, landing)."""
    u_max = problem.u_upper
    x, us = problem.x0.copy(), []
    for t in range(problem.horizon):
        q, v = x[:3], x[3:]
        if t * problem.dt < crouch_time:
            u = 40.0 * (np.array([-knee_target / 2, knee_target]) - q[1:]) - 2.0 * v[1:]
        elif q[2] < 0.0 and x[0] < problem.x0[0] + 0.01:
            u = np.array([-hip_share, 1.0]) * u_max
        else:
            u = 8.0 * (np.array([0.0, -0.3]) - q[1:]) - 0.3 * v[1:]
        us.append(np.clip(u, problem.u_lower, u_max))
        x = problem.dynamics.step(x, us[-1])
    return np.array(us)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--problem", choices=("solo-leg-jump", "solo-leg-jump-heavy"), default="solo-leg-jump")
    parser.add_argument("--search", choices=("squat", "de"), default="squat")
    parser.add_argument("--segments", type=int, default=8)
    parser.add_argument("--generations", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controls", default=None, help="polish these controls (.npy, (N, 2)); no search")
    parser.add_argument("--out", default="rs_ocp_out/solo-leg-feasible")
    parser.add_argument("--param", action="append", metavar="KEY=VALUE",
                        help="problem parameter (repeatable), e.g. max_torque=3")
    args = parser.parse_args(argv)
    problem = problems.make(args.problem, **parse_params(args.param))
    n, nu = problem.horizon, problem.nu
    z0 = problem.x0[0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def true_cost(us):
        cost = problem.true_cost(us)
        return cost if np.isfinite(cost) else 1e6

    if args.controls:
        us = problem.check_controls(np.load(args.controls), "controls")
        print(f"controls from {args.controls}")
    elif args.search == "squat":
        start = time.perf_counter()
        grid = [(k, t, h) for k in (-1.2, -1.6, -2.0, -2.4) for t in (0.2, 0.3, 0.4) for h in (0.0, 0.5, 1.0)]
        candidates = [squat_and_push(problem, *g) for g in grid]
        best = int(np.argmin([true_cost(us) for us in candidates]))
        us = candidates[best]
        print(f"squat and push ({len(grid)} rollouts, {time.perf_counter() - start:.0f} s): best knee target "
              f"{grid[best][0]} rad, crouch {grid[best][1]} s, hip share {grid[best][2]}")
    else:
        bounds = list(zip(np.tile(problem.u_lower, args.segments), np.tile(problem.u_upper, args.segments)))
        start = time.perf_counter()
        search = differential_evolution(lambda z: true_cost(piecewise_constant(z, n, nu)), bounds,
                                        maxiter=args.generations, popsize=12, seed=args.seed, tol=1e-8, polish=False)
        us = piecewise_constant(search.x, n, nu)
        print(f"differential evolution ({search.nfev} rollouts, {time.perf_counter() - start:.0f} s)")
    if not args.controls:
        np.save(out / "search_controls.npy", us)
    xs = problem.rollout(us)
    print(f"  true cost {problem.cost(xs, us):.4f}, base {xs[-1, 0] - z0:+.4f} m at the final time (target "
          f"{problem.params['height']} m), success {problem.success(xs, us)}")
    result = solve(problem, "ddp", schedule="none", us_init=us, max_iter=300)
    print(f"classical DDP from it: {result.status} after {result.iterations} iterations, true cost "
          f"{result.cost:.4f}, base {result.xs[-1, 0] - z0:+.4f} m, peak joint speed "
          f"{np.abs(result.xs[:, 4:]).max():.1f} rad/s, success {result.success}")
    result.save(out / "ddp-from-search")
    source = args.controls if args.controls else f"a gradient-free search ({args.search})"
    plotting.close(
        plotting.filmstrip(result, problem.dynamics.model, out / "filmstrip.png", frames=8, target=problem.target,
                           dt=problem.dt, title=f"{problem.name}: classical DDP from {source} (not RDDP)"),
        plotting.convergence([result], path=out / "convergence.png", title=f"{problem.name}: DDP from the search"))


if __name__ == "__main__":
    main()
