"""Instructions per sample of the compiled step and its Jacobian, counted by callgrind (valgrind).

    python examples/instruction_counts.py [PROBLEM ...] [--calls 40]

Wall-clock ratios on a shared machine move by more than the changes one wants to see in the compiled core;
instruction counts do not. For each problem (default: the contact and friction problems) this runs, under
valgrind's callgrind with collection only inside ``Step::configure``, ``Step::solve`` and
``Step::derivatives``, ``calls`` evaluations of ``linearize_batch`` (the step and its Jacobian for M = 16
samples at the node of ``rs-ocp benchmark``, one configuration per call) and prints the instructions per
sample. Needs valgrind on the PATH and the compiled core with its symbols, which a plain ``pip install .``
strips: ``pip install . -Ccmake.define.RS_OCP_KEEP_SYMBOLS=ON -Cinstall.strip=false``. docs/performance.md quotes it.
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
problem = problems.make(sys.argv[1])
if problem.dynamics._core is None:
    raise SystemExit("the compiled core is missing: pip install .")
x, us = bench._node(problem, {samples}, 0)
for _ in range(int(sys.argv[2])):
    problem.dynamics._core.linearize_batch(x, us)
"""


def instructions_per_sample(name: str, calls: int) -> float:
    """Instructions per sample of configure + step + Jacobian for ``name`` (float), by callgrind."""
    with tempfile.TemporaryDirectory() as tmp:
        script, out = Path(tmp) / "child.py", Path(tmp) / "callgrind.out"
        script.write_text(CHILD.format(samples=SAMPLES))
        toggles = [f"--toggle-collect=rs_ocp::Step::{fn}*" for fn in ("configure", "solve", "derivatives")]
        subprocess.run(["valgrind", "--tool=callgrind", "--collect-atstart=no", *toggles,
                        f"--callgrind-out-file={out}", sys.executable, str(script), name, str(calls)],
                       check=True, capture_output=True)
        totals = re.search(r"^(?:summary|totals): (\d+)", out.read_text(), re.MULTILINE)
        counted = int(totals.group(1)) if totals else 0
    if counted == 0:
        raise SystemExit("no instruction was counted: the compiled module has no symbols; reinstall it with "
                         "pip install . -Ccmake.define.RS_OCP_KEEP_SYMBOLS=ON -Cinstall.strip=false")
    return counted / (calls * SAMPLES)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("problems", nargs="*", default=PROBLEMS)
    parser.add_argument("--calls", type=int, default=40, help="linearize_batch calls per problem (default 40)")
    args = parser.parse_args()
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind is not on the PATH")
    if args.calls < 1:
        raise SystemExit(f"--calls must be >= 1, got {args.calls}")
    for name in args.problems:
        print(f"{name:26s} {instructions_per_sample(name, args.calls) / 1e3:8.1f}k instructions per sample")


if __name__ == "__main__":
    main()
