"""Time to solution, per problem and method: the median wall time of a successful smoothed solve (adaptive
schedule, the problem's defaults, held-out seeds), its iterations, and the time per iteration against its
floor, N x M x the per-sample step-and-Jacobian kernels (Pinocchio's, timed from C++ at one node of the
problem) divided by the threads of the solve. The smooth pendulum also without smoothing, against Crocoddyl.

    python examples/time_to_solution.py [--seeds 10-12] [--budget 240] [--out docs/results/time-to-solution]
    python examples/time_to_solution.py --problems "" --merge      # the Crocoddyl rows again, the others kept
    python examples/time_to_solution.py --problems solo-leg-jump --methods ddp --no-crocoddyl --merge

A row stops taking seeds once its solves have taken ``--budget`` seconds (the seeds it ran are in the table).
Solves run one after another in this process, each on the machine's cores (rs_ocp.workers.default_threads).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import problems
from rs_ocp import Smoothing, solve
from rs_ocp.bench import _node
from rs_ocp.cli import parse_seeds
from rs_ocp.studies import seed_list
from rs_ocp.workers import default_threads

PROBLEMS = ("pendulum", "pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
            "cube-slide", "quadrotor-takeoff", "solo-leg-jump")


def kernel_seconds(problem, samples: int) -> float:
    """Seconds per sample of the bare Pinocchio kernels of a step and its Jacobian at one node of ``samples``."""
    x, us = _node(problem, samples, 0)
    return problem.dynamics.backend.core.time_step(x, us, 200, 5)[3]


def row(name: str, method: str, seeds: list[int], budget: float) -> dict:
    problem = problems.make(name).with_defaults()
    samples = problem.defaults.for_method(method).samples
    runs, spent = [], 0.0
    for seed in seeds:
        if spent > budget:
            break
        result = solve(problem, method, smoothing=Smoothing(), seed=seed)
        spent += result.wall_time
        runs.append(result)
        print(f"  {name} {method} seed {seed}: success={result.success} {result.iterations} iterations "
              f"{result.wall_time:.1f} s", flush=True)
    ok = [r for r in runs if r.success]
    threads = runs[0].extra["threads"]
    floor = problem.horizon * samples * kernel_seconds(problem, samples) / threads
    per_iteration = statistics.median(r.wall_time / max(r.iterations, 1) for r in ok) if ok else float("nan")
    return dict(problem=name, method="RDDP" if method == "ddp" else "R-Ipopt", seeds=[r.seed for r in runs],
                success=len(ok), threads=threads, samples=samples,
                median_time=statistics.median(r.wall_time for r in ok) if ok else float("nan"),
                median_iterations=statistics.median(r.iterations for r in ok) if ok else float("nan"),
                time_per_iteration=per_iteration, floor=floor, ratio=per_iteration / floor)


def crocoddyl_rows() -> list[dict]:
    """Classical DDP on the smooth pendulum (N = 400, from non-zero controls: zero is a stationary point),
    ours against Crocoddyl's SolverDDP on its native model (rs_ocp.bench.crocoddyl_pendulum): per iteration."""
    from rs_ocp.bench import crocoddyl_pendulum

    c = crocoddyl_pendulum()
    return [dict(problem="pendulum, N = 400, no smoothing", method=label, seeds=[], success=None, threads=1,
                 samples=1, median_time=float("nan"), median_iterations=c[f"{key}_iterations"],
                 time_per_iteration=c[key], floor=float("nan"), ratio=float("nan"))
            for label, key in (("DDP", "ours"), ("Crocoddyl SolverDDP", "crocoddyl"))]


def table(rows: list[dict]) -> str:
    lines = ["| problem | method | success | median time [s] | median iterations | ms per iteration | floor [ms] "
             "| ratio to floor |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        seeds = f"{r['success']}/{len(r['seeds'])}" if r["seeds"] else "-"
        lines.append(f"| {r['problem']} | {r['method']} | {seeds} | {r['median_time']:.2f} | "
                     f"{r['median_iterations']:.0f} | {1e3 * r['time_per_iteration']:.2f} | "
                     f"{1e3 * r['floor']:.3f} | {r['ratio']:.1f} |".replace("nan", "-"))
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="10-12")
    parser.add_argument("--budget", type=float, default=240.0, help="seconds of solves after which a row stops")
    parser.add_argument("--problems", default=",".join(PROBLEMS))
    parser.add_argument("--out", default="docs/results/time-to-solution")
    parser.add_argument("--merge", action="store_true", help="keep the rows of --out's rows.json that this run "
                                                             "does not measure")
    parser.add_argument("--methods", default="ddp,ipopt", help="the methods of the problems' rows")
    parser.add_argument("--no-crocoddyl", action="store_true")
    args = parser.parse_args(argv)
    if not set(filter(None, args.methods.split(","))) <= {"ddp", "ipopt"}:
        parser.error(f"--methods: a comma-separated list of ddp and ipopt, got {args.methods!r}")
    seeds = seed_list(parse_seeds(args.seeds))
    rows = [] if args.no_crocoddyl else crocoddyl_rows()
    for name in filter(None, args.problems.split(",")):
        for method in filter(None, args.methods.split(",")):
            rows.append(row(name, method, seeds, args.budget))
    out = Path(args.out)
    if args.merge and (out / "rows.json").exists():   # the rows measured now in their earlier places, new ones last
        fresh = {(r["problem"], r["method"]): r for r in rows}
        kept = json.loads((out / "rows.json").read_text())
        rows = [fresh.pop((r["problem"], r["method"]), r) for r in kept] + list(fresh.values())
    out.mkdir(parents=True, exist_ok=True)
    (out / "rows.json").write_text(json.dumps(rows, indent=1))
    text = table(rows)
    (out / "table.md").write_text(text + "\n")
    print(f"{default_threads()} threads per solve\n{text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
