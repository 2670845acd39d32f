"""Instructions per sample of the compiled step and its Jacobian, and of the bare kernels they need, by callgrind.

    python examples/instruction_counts.py [PROBLEM ...] [--calls 40]

Wall-clock ratios on a shared machine move by more than the changes one wants to see in the compiled core;
instruction counts do not. For each problem (default: the contact and friction problems) this runs, under
valgrind's callgrind with collection only inside ``Step::configure``, ``Step::solve`` and
``Step::derivatives``, ``calls`` evaluations of ``linearize_batch`` (the step and its Jacobian for M = 16
samples at the node of ``rs-ocp benchmark``, one configuration per call) and prints the instructions per
sample; then, counted the same way inside ``Step::bare_step_kernels`` and ``Step::bare_jacobian_kernels``,
the bare Pinocchio kernels that ``rs-ocp benchmark`` times against them (src/core/bench.cpp: a
configuration's CRBA, non-linear effects and constraint Jacobian, and per sample PGS, the integration, ABA's
derivatives, the kinematics derivatives and dIntegrate), and the ratio of the two. Needs valgrind on the
PATH and the compiled core with its symbols, which a plain ``pip install .`` strips:
``pip install . -Ccmake.define.RS_OCP_KEEP_SYMBOLS=ON -Cinstall.strip=false``. docs/performance.md quotes it.
"""

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SAMPLES = 16
PROBLEMS = ("pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift", "cube-slide",
            "solo-leg-jump")
CHILD = """
import sys
import problems
from rs_ocp import bench
problem = problems.make(sys.argv[1]).on_backend("compiled")   # refused by name without a build
core = problem.dynamics.backend.core
x, us = bench._node(problem, {samples}, 0)
if sys.argv[3] == "step":
    for _ in range(int(sys.argv[2])):
        core.linearize_batch(x, us)
else:   # the kernels: time_step runs bare_step_kernels 2 x calls times, bare_jacobian_kernels calls times
    core.time_step(x, us, int(sys.argv[2]), 1)
"""


def _count(name: str, calls: int, mode: str, functions: tuple[str, ...]) -> int:
    """Instructions counted inside ``functions`` (rs_ocp::Step members) while the child runs ``mode``."""
    with tempfile.TemporaryDirectory() as tmp:
        script, out = Path(tmp) / "child.py", Path(tmp) / "callgrind.out"
        script.write_text(CHILD.format(samples=SAMPLES))
        toggles = [f"--toggle-collect=rs_ocp::Step::{fn}*" for fn in functions]
        subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no", *toggles,
                        f"--callgrind-out-file={out}", sys.executable, str(script), name, str(calls), mode],
                       check=True, capture_output=True)
        totals = re.search(r"^(?:summary|totals): (\d+)", out.read_text(), re.MULTILINE)
        counted = int(totals.group(1)) if totals else 0
    if counted == 0:
        raise SystemExit("no instruction was counted: the compiled module has no symbols; reinstall it with "
                         "pip install . -Ccmake.define.RS_OCP_KEEP_SYMBOLS=ON -Cinstall.strip=false")
    return counted


def instructions_per_sample(name: str, calls: int) -> tuple[float, float]:
    """(ours, kernels): instructions per sample of configure + step + Jacobian for ``name``, and of the bare
    kernels of the step and its Jacobian, by callgrind."""
    ours = _count(name, calls, "step", ("configure", "solve", "derivatives"))
    step_kernels = _count(name, calls, "kernels", ("bare_step_kernels",)) / 2
    jacobian_kernels = _count(name, calls, "kernels", ("bare_jacobian_kernels",))
    return ours / (calls * SAMPLES), (step_kernels + jacobian_kernels) / (calls * SAMPLES)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problems", nargs="*", default=PROBLEMS)
    parser.add_argument("--calls", type=int, default=40, help="linearize_batch calls per problem (default 40)")
    args = parser.parse_args()
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind is not on the PATH")
    if args.calls < 1:
        raise SystemExit(f"--calls must be >= 1, got {args.calls}")
    print(f"{'instructions per sample':26s} {'step + Jacobian':>16s} {'bare kernels':>13s} {'ratio':>6s}")
    for name in args.problems:
        ours, kernels = instructions_per_sample(name, args.calls)
        print(f"{name:26s} {ours / 1e3:15.1f}k {kernels / 1e3:12.1f}k {ours / kernels:6.2f}")


if __name__ == "__main__":
    main()
