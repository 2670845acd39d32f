"""Constrained contact tasks on both backends under the adaptive noise schedule (issue 33's measurement).

    python examples/constrained_tasks.py [--seeds 10-19] [--workers 2] [--out rs_ocp_out/constraints]
                                         [--problems P,Q] [--methods ddp,ipopt]
                                         [--table docs/results/constraints/table.md]

quadrotor-takeoff with constrained=True (terminal: base at the target, 1 m above the start, and at rest;
path: base height >= its start) and cube-slide with constrained=True (the centre never more than 1 cm above
its start), each solved by RDDP and R-Ipopt (adaptive) from every seed. Success is the problem's criterion,
which for a constrained problem includes a violation <= 1e-4 on the true rollout. Writes the table (success,
median true cost, median violation, iterations, time per problem and method; the rows of an existing table
that this run did not solve are kept) and one result folder per run under --out (a run already there is
loaded, not solved again).
"""

from __future__ import annotations

import argparse
import concurrent.futures
from pathlib import Path

import numpy as np

import problems
import rs_ocp
from rs_ocp.result import write_text_atomic
from rs_ocp.cli import parse_seeds
from rs_ocp.studies import seed_list

TASKS = ("quadrotor-takeoff", "cube-slide")
METHODS = ("ddp", "ipopt")


def run(name: str, method: str, seed: int, out: Path) -> dict:
    """One solve, saved under out/name/method/seed-S (loaded when it is already there)."""
    folder = out / name / method / f"seed-{seed}"
    try:
        result = rs_ocp.Result.load(folder)
    except rs_ocp.ResultFileError:
        problem = problems.make(name, constrained=True)
        result = rs_ocp.solve(problem, method, smoothing=rs_ocp.Smoothing(), seed=seed)
        result.save(folder)
    return dict(name=name, method=method, seed=seed, success=result.success, cost=result.cost,
                violation=result.max_violation, iterations=result.iterations, time=result.wall_time)


def table(rows: list[dict], kept: dict[tuple[str, str], str] | None = None) -> str:
    """The table of ``rows``; ``kept``: lines of an earlier table by (problem, method label), used where rows
    has none of that problem and method."""
    lines = ["| problem | method | success | median true cost | median violation | median iterations | "
             "median time [s] |", "|---|---|---|---|---|---|---|"]
    for name in TASKS:
        for method in METHODS:
            mine = [r for r in rows if r["name"] == name and r["method"] == method]
            label = "RDDP" if method == "ddp" else "R-Ipopt"
            if not mine:
                if (kept or {}).get((name, label)):
                    lines.append(kept[(name, label)])
                continue
            med = {k: float(np.median([r[k] for r in mine])) for k in ("cost", "violation", "iterations", "time")}
            ok = sum(r["success"] for r in mine)
            lines.append(f"| {name} | {label} | {ok}/{len(mine)} | "
                         f"{med['cost']:.6g} | {med['violation']:.2g} | {med['iterations']:.0f} | {med['time']:.1f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="10-19")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--problems", default=",".join(TASKS))
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--out", default="rs_ocp_out/constraints")
    parser.add_argument("--table", default="docs/results/constraints/table.md")
    args = parser.parse_args(argv)
    out = Path(args.out)
    jobs = [(n, m, s) for n in args.problems.split(",") for m in args.methods.split(",")
            for s in seed_list(parse_seeds(args.seeds))]
    with concurrent.futures.ProcessPoolExecutor(args.workers) as pool:
        futures = [pool.submit(run, n, m, s, out) for n, m, s in jobs]
        rows = []
        for f in concurrent.futures.as_completed(futures):
            rows.append(f.result())
            r = rows[-1]
            print(f"{r['name']} {r['method']} seed {r['seed']}: success={r['success']} cost={r['cost']:.6g} "
                  f"violation={r['violation']:.2g} iterations={r['iterations']} time={r['time']:.1f} s", flush=True)
    path = Path(args.table)
    kept = {}
    if path.is_file():
        for line in path.read_text().splitlines()[2:]:
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) == 7:
                kept[(cells[0], cells[1])] = line
    text = table(rows, kept)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
