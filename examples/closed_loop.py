"""Feedback gains used: RDDP (or R-Ipopt) Results of cartpole-friction replayed from a perturbed start, open loop and
closed loop (Result.closed_loop: u_t + K_t (x_t - xs_t) on the true dynamics).

    python examples/closed_loop.py [--seeds 10-14] [--perturbation 0.05] [--method ddp|ipopt]

One RDDP (or R-Ipopt, whose policy uses the LQR gains along its Result) solve per seed, at the problem's
adaptive defaults; each Result is replayed from x0 with the pole angle moved by +-perturbation rad (the sign
alternating over the seeds), once with its controls alone and once with its policy; the problem's criterion
judges both. Prints one line per seed and the success counts.
"""

from __future__ import annotations

import argparse

import numpy as np

import problems
import rs_ocp
from rs_ocp.cli import parse_seeds
from rs_ocp.studies import seed_list


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="10-14")
    parser.add_argument("--perturbation", type=float, default=0.05)
    parser.add_argument("--method", default="ddp", choices=rs_ocp.METHODS)
    args = parser.parse_args(argv)
    problem = problems.make("cartpole-friction")
    pole = problem.state_names.index("hinge [rad]")
    counts = {"nominal": 0, "open loop": 0, "closed loop": 0}
    seeds = seed_list(parse_seeds(args.seeds))
    for k, seed in enumerate(seeds):
        r = rs_ocp.solve(problem, args.method, smoothing=rs_ocp.Smoothing(), seed=seed)
        x0 = problem.x0.copy()
        x0[pole] += args.perturbation * (1 if k % 2 == 0 else -1)
        xs_open = np.empty_like(r.xs)
        xs_open[0] = x0
        for t, u in enumerate(r.us):
            xs_open[t + 1] = problem.dynamics.step(xs_open[t], u)
        xs_closed, us_closed = r.closed_loop(problem, x0)
        ok = {"nominal": r.success, "open loop": problem.success(xs_open, r.us),
              "closed loop": problem.success(xs_closed, us_closed)}
        for key, value in ok.items():
            counts[key] += bool(value)
        print(f"seed {seed}: pole {x0[pole]:+.3f} rad: nominal {r.success}, open loop {ok['open loop']} "
              f"(final pole error {abs(xs_open[-1, pole] - np.pi):.3f} rad), closed loop {ok['closed loop']} "
              f"(final pole error {abs(xs_closed[-1, pole] - np.pi):.3f} rad)", flush=True)
    print(", ".join(f"{key}: {value}/{len(seeds)}" for key, value in counts.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
