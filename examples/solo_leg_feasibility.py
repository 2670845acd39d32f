"""Is the Solo-leg jump feasible under its torque bounds? A global search on the true dynamics, then DDP.

RDDP does not solve solo-leg-jump (docs/problems/solo-leg-jump.md). This script checks that the task itself is
achievable: differential evolution (scipy) over piecewise-constant hip and knee torques (``--segments``
segments of equal length, each torque within the problem's bounds) minimises the problem's true cost by
rollouts alone, then classical DDP (no smoothing) polishes the best sequence. It prints both costs and
heights and draws the polished motion (filmstrip.png, convergence.png) into ``--out``. ``--controls FILE``
polishes a saved (N, 2) control sequence (numpy .npy) instead of searching.

    python examples/solo_leg_feasibility.py --seed 0                  # about 5 min
    python examples/solo_leg_feasibility.py --controls docs/results/solo-leg-feasible/search_controls.npy \
        --out docs/results/solo-leg-feasible
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution

import problems
from rs_ocp import plotting, solve


def piecewise_constant(z: np.ndarray, horizon: int, nu: int) -> np.ndarray:
    """Controls (horizon, nu) holding each of the len(z) / nu segment values for an equal share of the nodes."""
    segments = z.reshape(-1, nu)
    index = np.minimum((np.arange(horizon) * len(segments)) // horizon, len(segments) - 1)
    return segments[index]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--segments", type=int, default=8)
    parser.add_argument("--generations", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controls", default=None, help="polish these controls (.npy, (N, 2)); no search")
    parser.add_argument("--out", default="rs_ocp_out/solo-leg-feasible")
    args = parser.parse_args(argv)
    problem = problems.make("solo-leg-jump")
    n, nu = problem.horizon, problem.nu
    z0 = problem.x0[0]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    def true_cost(z):
        us = piecewise_constant(z, n, nu)
        cost = problem.cost(problem.rollout(us), us)
        return cost if np.isfinite(cost) else 1e6

    if args.controls:
        us = problem.check_controls(np.load(args.controls), "controls")
        print(f"controls from {args.controls}")
    else:
        bounds = list(zip(np.tile(problem.u_lower, args.segments), np.tile(problem.u_upper, args.segments)))
        start = time.perf_counter()
        search = differential_evolution(true_cost, bounds, maxiter=args.generations, popsize=12, seed=args.seed,
                                        tol=1e-8, polish=False)
        us = piecewise_constant(search.x, n, nu)
        print(f"differential evolution ({search.nfev} rollouts, {time.perf_counter() - start:.0f} s)")
        np.save(out / "search_controls.npy", us)
    xs = problem.rollout(us)
    print(f"  true cost {problem.cost(xs, us):.4f}, base {xs[-1, 0] - z0:+.4f} m at the final time (target "
          f"{problem.params['height']} m), success {problem.success(xs, us)}")
    result = solve(problem, "ddp", schedule="none", us_init=us, max_iter=300)
    print(f"classical DDP from it: {result.status} after {result.iterations} iterations, true cost "
          f"{result.cost:.4f}, base {result.xs[-1, 0] - z0:+.4f} m, peak joint speed "
          f"{np.abs(result.xs[:, 4:]).max():.1f} rad/s, success {result.success}")
    result.save(out / "ddp-from-search")
    plotting.close(
        plotting.filmstrip(result, problem.dynamics.model, out / "filmstrip.png", frames=8, target=problem.target,
                           dt=problem.dt, title="solo-leg-jump: classical DDP from a differential-evolution "
                                                "search (not RDDP)"),
        plotting.convergence([result], path=out / "convergence.png", title="solo-leg-jump: DDP from the search"))


if __name__ == "__main__":
    main()
