"""Draw the motion of saved solutions: a filmstrip PNG (and with --gif an animated GIF) per problem.

    python examples/draw_solutions.py RUNS [--variant ddp-adaptive] [--seed 0] [--out DIR] [--gif]

RUNS is a folder of <problem>/<variant>/seed<k>/ Results, as the studies write them under runs/ and compare
writes them for one problem (then give RUNS as its parent and name the problem folder after the problem).
The problem is rebuilt with its default parameters from its folder name, so this is for Results of problems
made with the defaults. Writes OUT/<problem>/filmstrip.png (OUT defaults to RUNS).
"""

import argparse
from pathlib import Path

import problems
from rs_ocp import Result, plotting


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs")
    parser.add_argument("--variant", default="ddp-adaptive")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    parser.add_argument("--gif", action="store_true")
    args = parser.parse_args()
    runs, out = Path(args.runs), Path(args.out or args.runs)
    for folder in sorted(p for p in runs.iterdir() if p.is_dir() and p.name in problems.names()):
        directory = folder / args.variant / f"seed{args.seed}"
        if not (directory / "result.json").exists():
            continue
        problem, result = problems.make(folder.name), Result.load(directory)
        model = getattr(problem.dynamics, "model", None)
        if model is None:
            continue
        target = out / folder.name
        plotting.close(plotting.filmstrip(result, model, path=target / "filmstrip.png", target=problem.target,
                                          dt=problem.dt))
        if args.gif:
            plotting.animation(result, model, target / "motion.gif", target=problem.target)
        print(f"{folder.name}: {target}/filmstrip.png (success={result.success}, cost={result.cost:.4g})")


if __name__ == "__main__":
    main()
