"""Direct (CasADi/Ipopt multiple shooting) vs DDP, with and without smoothing, on one or more problems.

    python examples/compare_direct_vs_ddp.py [PROBLEM ...] [--seeds 10] [--out rs_ocp_out/direct_vs_ddp]
        [--workers N]

Both backends start from the problem's initial guess (zero controls) under the same default schedules; for
each problem this writes summary.md / summary.json (true final cost, success rate, iterations, dynamics
evaluations, wall time, largest shooting gap), convergence.png (against iterations), convergence_time.png
(against wall time) and every Result.
"""

import argparse
from pathlib import Path

from rs_ocp.studies import compare


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problems", nargs="*", default=["pendulum"])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--out", default="rs_ocp_out/direct_vs_ddp")
    parser.add_argument("--workers", type=int, default=1, help="local processes running the runs")
    args = parser.parse_args()
    for name in args.problems:
        print(f"== {name}")
        compare(name, Path(args.out) / name, args.seeds, None, methods=("ddp", "ipopt"), resume=True,
                workers=args.workers)


if __name__ == "__main__":
    main()
