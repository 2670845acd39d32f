"""An adversarial sweep of the command line and the API, as a demanding user would try them: bad flags, bad
parameters, bad folders, user code that raises, bad arguments to the library, files damaged on disk, and the
valid uses beside them. Each case is classified:

- clean: refused with an error that names what is wrong (the case's pattern), or accepted and correct;
- traceback: an exception escaped (or "Traceback" was printed);
- silent: accepted where it should have been refused;
- unnamed: refused, but the message does not name the cause;
- refused: a valid use refused;
- loss: data that should have been kept was not (a result, a summary, another job's runs).

    python -m tests.adversarial_sweep            # the table of outcomes, one line per case that is not clean

The suite runs it (tests/test_adversarial.py) and requires every case clean. The command-line cases run
``rs_ocp.cli.main`` in this process (an exception escaping it is what a user would see as a traceback), each
in a fresh folder; the cases that need a file-size limit run the command in a subprocess.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

import problems
import rs_ocp
from rs_ocp import (AdaptiveSchedule, DDPOptions, FixedSchedule, IpoptOptions, Result, Smoothing, solve)
from rs_ocp.constraints import StateBound
from tests.test_nothing_lost import cli_under_a_file_size_limit
from tests.test_robustness import BAD_CLI, USER_FILE

OUTCOMES = ("clean", "traceback", "silent", "unnamed", "refused", "loss")

USER_EXTRA = '''

def plain(horizon: int = 20):
    return problems.make("pendulum", horizon=horizon, dt=0.02)


def returns_int(mass: float = 1.0):
    return 3
'''


@dataclass(frozen=True)
class Case:
    """One try. ``run(folder)`` -> (exit code, stdout, stderr) for the command line, or raises for the API;
    ``refused``: the pattern the message must match (None: a valid use, exit 0); ``kept``: a check, after
    the case, that nothing that should stay was lost (folder -> bool)."""

    name: str
    run: Callable[[Path], tuple[int, str, str]]
    refused: str | None
    kept: Callable[[Path], bool] | None = None


def cli(*argv: str, setup: Callable[[Path], None] | None = None):
    """rs_ocp.cli.main(argv) in ``folder`` (after ``setup(folder)``): (exit code, stdout, stderr); an exception
    escaping main is re-raised (a traceback)."""
    def run(folder: Path):
        from rs_ocp.cli import main

        (folder / "user.py").write_text(USER_FILE + USER_EXTRA)
        if setup is not None:
            setup(folder)
        out, err = io.StringIO(), io.StringIO()
        previous = os.getcwd()
        os.chdir(folder)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = main(list(argv))
                except SystemExit as exc:   # argparse's own refusals
                    code = exc.code if isinstance(exc.code, int) else 2
        finally:
            os.chdir(previous)
        return code, out.getvalue(), err.getvalue()
    return run


def subprocess_cli(*argv: str, limit: int = 0, setup: Callable[[Path], None] | None = None):
    """`python -m rs_ocp.cli ARGV` in ``folder``, every file it writes limited to ``limit`` bytes (0: none)."""
    def run(folder: Path):
        if setup is not None:
            setup(folder)
        proc = cli_under_a_file_size_limit(argv, limit, folder)
        return proc.returncode, proc.stdout, proc.stderr
    return run


def api(call: Callable[[Path], object]):
    """A library call: exit 0 when it returns, 2 with the message when it raises ValueError or TypeError
    (what the library promises for bad input); anything else escapes (a traceback)."""
    def run(folder: Path):
        try:
            call(folder)
        except (ValueError, TypeError) as exc:
            return 2, "", f"{type(exc).__name__}: {exc}"
        return 0, "", ""
    return run


# ---------------------------------------------------------------------------------------------- set-ups
QUICK = ("--param", "horizon=20")


def solved(folder: Path, name: str = "used", *args: str) -> None:
    """A finished quick solve in folder/name."""
    code, _, err = cli("solve", "pendulum", *QUICK, "--smoothing", "none", "--max-iter", "3", "--quiet", "--out",
                       name, *args)(folder)
    assert code == 0, err


def compared(folder: Path, *params: str) -> None:
    code, _, err = cli("compare", "pendulum-friction", *QUICK, *params, "--variants", "fixed", "--seeds", "1",
                       "--workers", "1", "--out", "job")(folder)
    assert code == 0, err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.name != ".rs_ocp.lock" and p.suffix != ".py"}


def keeping(setup: Callable[[Path], None]):
    """(setup, kept): setup that records the folder's files, and a check that they are unchanged."""
    saved: dict[str, dict] = {}

    def prepare(folder):
        setup(folder)
        saved[str(folder)] = snapshot(folder)

    def kept(folder):
        now = snapshot(folder)
        return all(now.get(k) == v for k, v in saved[str(folder)].items())
    return prepare, kept


def loads(path: str, **fields):
    """A check that folder/path holds a Result with these fields."""
    def kept(folder):
        result = Result.load(folder / path)
        return all(getattr(result, k) == v for k, v in fields.items())
    return kept


def file_in(folder: Path) -> None:
    (folder / "afile").write_text("x")


def dangling(folder: Path) -> None:
    (folder / "link").symlink_to(folder / "nowhere")


def garbled(folder: Path) -> None:
    solved(folder, "garbled")
    (folder / "garbled" / "result.json").write_text('{"schema": 1, "cost": ')


def other_horizon(folder: Path) -> None:
    solved(folder, "short")
    code, _, err = cli("solve", "pendulum", "--param", "horizon=10", "--smoothing", "none", "--max-iter", "2",
                       "--quiet", "--out", "short", "--overwrite")(folder)
    assert code == 0, err


def locked_by_a_live_process(folder: Path) -> None:
    compared(folder)
    (folder / "job" / ".rs_ocp.lock").write_text(f"{os.getppid()} {os.uname().nodename}")


def broken_syntax(folder: Path) -> None:
    (folder / "syntax.py").write_text("def make(:\n")


def damaged(kind: str):
    def setup(folder):
        solved(folder, "d")
        d = folder / "d"
        if kind == "truncated json":
            d.joinpath("result.json").write_bytes(d.joinpath("result.json").read_bytes()[:200])
        elif kind == "empty npz":
            d.joinpath("trajectory.npz").write_bytes(b"")
        elif kind == "wrong type":
            doc = json.loads(d.joinpath("result.json").read_text())
            doc["iterations"] = "three"
            d.joinpath("result.json").write_text(json.dumps(doc))
        elif kind == "missing npz":
            d.joinpath("trajectory.npz").unlink()
    return setup


def pendulum(**params):
    return problems.make("pendulum", horizon=20, dt=0.02, **params)


def the_umask_applies(folder: Path) -> bool:
    return all(p.stat().st_mode & 0o044 == 0o044 for p in (folder / "out").iterdir() if p.is_file())


# ------------------------------------------------------------------------------------------------ cases
def cases() -> list[Case]:
    out = [Case(f"cli {' '.join(a if len(a) < 60 else a[:20] + '...' for a in argv)}", cli(*argv), re.escape(needle))
           for argv, needle in BAD_CLI]
    bad_cli = [   # (argv, pattern of the message), refused with exit 2
        (["solve", "pendulum", "--seed", "1.5"], "--seed"),
        (["solve", "pendulum", "--seed", "nan"], "--seed"),
        (["solve", "pendulum", "--max-iter", "-5"], "max_iter"),
        (["solve", "pendulum", "--max-iter", "nan"], "--max-iter"),
        (["solve", "pendulum", "--samples", "2.5"], "--samples"),
        (["solve", "pendulum", "--param", "mass=inf"], "mass"),
        (["solve", "pendulum", "--param", "=1"], "--param"),
        (["solve", "pendulum", "--param", "mass="], "mass"),
        (["solve", "pendulum", "--param", "horizon=-3"], "horizon"),
        (["solve", "pendulum", "--param", "dt=-0.01"], "dt"),
        (["solve", "pendulum", "--param", "dt=nan"], "dt"),
        (["solve", "pendulum-friction", "--param", "friction=-1"], "friction"),
        (["solve", "cartpole-friction", "--param", "nosuch=1"], "nosuch"),
        (["solve", "cube-slide", "--param", "mu=nan"], "mu"),
        (["solve", "solo-leg-jump", "--param", "horizon=0"], "horizon"),
        (["solve", "pendulum", "--out", ""], "--out"),
        (["solve", "pendulum", "--starts", "0"], "--starts"),
        (["solve", "pendulum", "--starts", "-1"], "--starts"),
        (["solve", "pendulum", "--workers", "2"], "--starts"),
        (["solve", "pendulum", "--first-success"], "--starts"),
        (["solve", "pendulum", "--dask"], "--starts"),
        (["solve", "pendulum", "--starts", "2", "--smoothing", "none"], "starts"),
        (["solve", "pendulum", "--starts", "2", "--workers", "0"], "--workers"),
        (["solve", "pendulum", "--starts", "2", "--connect-timeout", "0"], "--connect-timeout"),
        (["solve", "missing.py:make"], "missing.py"),
        (["solve", "user.py:nosuch"], "nosuch"),
        (["solve", "user.py:returns_int"], "returns_int"),
        (["solve", "user.py:plain", "--param", "nosuch=1"], "nosuch"),
        (["solve", "user.py:broken"], r"user\.py:broken raised ZeroDivisionError"),
        (["solve", "user.py:touchy", "--smoothing", "none"], r"user\.py:Touchy\.derivatives .* raised ZeroDivision"),
        (["solve", "user.py:fussy", "--smoothing", "none"], r"user\.py:fussy\.<locals>\.<lambda> .* raised IndexErr"),
        (["solve", "user.py:vague", "--smoothing", "none"], r"returned float"),
        (["compare", "pendulum", "--seeds", "3-1"], "--seeds"),
        (["compare", "pendulum", "--seeds", "1,1"], "--seeds"),
        (["compare", "pendulum", "--seeds", "1.5"], "--seeds"),
        (["compare", "pendulum", "--seeds", ""], "--seeds"),
        (["compare", "pendulum", "--starts", "0"], "--starts"),
        (["compare", "pendulum", "--samples", "-1"], "samples"),
        (["compare", "cube-fly"], "unknown problem name"),
        (["compare", "user.py:broken", "--seeds", "1"], r"user\.py:broken raised ZeroDivisionError"),
        (["compare", "user.py:picky", "--variants", "none,fixed", "--seeds", "1", "--workers", "1"],
         r"1 of 2 runs not solved, user code raised .*picky ddp-fixed seed=0; the first: user\.py:picky"),
        (["study", "sample-count", "--max-samples", "1"], "--max-samples"),
        (["study", "starts", "--starts", "1"], "--starts"),
        (["study", "estimator", "--seeds", "0"], "--seeds"),
        (["study", "schedule", "--problems", "pendulum,,cube-fly"], "cube-fly"),
        (["benchmark", "pendulum", "--rounds", "-1"], "--rounds"),
        (["benchmark", "quadrotor-takeoff", "--iterations", "-2"], "--iterations"),
        (["benchmark", "user.py:plain", "--contact"], "--contact"),
        (["list", "--bogus"], "--bogus"),
        (["frobnicate"], "frobnicate"),
        (["solve"], "problem"),
        ([], "command"),
    ]
    out += [Case(f"cli {' '.join(argv)}", cli(*argv), pattern) for argv, pattern in bad_cli]

    long_name = "n" * 300
    other_params, other_params_kept = keeping(compared)
    used_folder, used_folder_kept = keeping(solved)
    live_owner, live_owner_kept = keeping(locked_by_a_live_process)
    prepared = [   # (name, argv, setup, pattern, kept)
        ("solve into a file", ["solve", "pendulum", "--out", "afile"], file_in, "--out: afile is a file", None),
        ("solve under a file", ["solve", "pendulum", "--out", "afile/sub"], file_in, "--out: .*under afile", None),
        ("solve into a 300-byte name", ["solve", "pendulum", "--out", long_name], None, "--out: the folder name", None),
        ("solve under a dangling link", ["solve", "pendulum", "--out", "link/sub"], dangling, "--out: link is a "
         "symbolic link", None),
        ("solve into a used folder", ["solve", "pendulum", *QUICK, "--out", "used"], used_folder, "--overwrite",
         used_folder_kept),
        ("init from a missing folder", ["solve", "pendulum", "--init", "nowhere"], None, "--init", None),
        ("init from a garbled folder", ["solve", "pendulum", "--init", "garbled"], garbled, "--init: .*result.json",
         None),
        ("init of another horizon", ["solve", "pendulum", "--init", "short"], other_horizon, "--init: .*shape", None),
        ("init from a file", ["solve", "pendulum", "--init", "afile"], file_in, "--init", None),
        ("user file with a syntax error", ["solve", "syntax.py:make"], broken_syntax, "syntax.py", None),
        ("compare into a folder made with other parameters",
         ["compare", "pendulum-friction", *QUICK, "--param", "mass=2", "--variants", "fixed", "--seeds", "1",
          "--workers", "1", "--out", "job"], other_params, "--out: .*other parameters .*mass", other_params_kept),
        ("compare into a folder a live job owns",
         ["compare", "pendulum-friction", *QUICK, "--variants", "fixed", "--seeds", "1", "--workers", "1", "--out",
          "job"], live_owner, "in use by process", live_owner_kept),
        ("compare into a file", ["compare", "pendulum", "--out", "afile"], file_in, "--out: afile is a file", None),
    ]
    out += [Case(f"cli {name}", cli(*argv, setup=setup), pattern, kept)
            for name, argv, setup, pattern, kept in prepared]

    out += [Case(f"api Result.load of a result with {kind}", _with_setup(api(lambda f: Result.load(f / "d")),
                                                                          damaged(kind)),
                 r"d/(result\.json|trajectory\.npz)") for kind in ("truncated json", "empty npz", "wrong type",
                                                                   "missing npz")]
    out.append(Case("api Result.load of a missing folder", api(lambda f: Result.load(f / "nowhere")),
                    r"nowhere/result\.json"))

    p, cube = pendulum(), problems.make("cube-lift")
    space = p.dynamics.state
    bad_api = [
        ("solve of a problem name", lambda f: solve("pendulum"), "problem must be"),
        ("solve with an unknown method", lambda f: solve(p, method="sqp"), "method"),
        ("solve with a number as smoothing", lambda f: solve(p, smoothing=4), "smoothing"),
        ("Smoothing(samples=0)", lambda f: Smoothing(samples=0), "samples"),
        ("Smoothing(samples=-2)", lambda f: Smoothing(samples=-2), "samples"),
        ("Smoothing(samples=2.5)", lambda f: Smoothing(samples=2.5), "samples"),
        ("Smoothing(estimator='third')", lambda f: Smoothing(estimator="third"), "estimator"),
        ("Smoothing(samples=4, max_samples=2)", lambda f: Smoothing(samples=4, max_samples=2), "max_samples"),
        ("solve with an unknown schedule", lambda f: solve(p, schedule="sometimes"), "schedule"),
        ("solve with seed -1", lambda f: solve(p, seed=-1), "seed"),
        ("solve with seed 1.5", lambda f: solve(p, seed=1.5), "seed"),
        ("solve with max_iter 0", lambda f: solve(p, max_iter=0), "max_iter"),
        ("solve with us_init of a wrong shape", lambda f: solve(p, us_init=np.zeros((3, 1))), "us_init"),
        ("solve with NaN in us_init", lambda f: solve(p, us_init=np.full((20, 1), np.nan)), "us_init"),
        ("solve ddp with xs_init", lambda f: solve(p, xs_init=np.zeros((21, 2))), "xs_init"),
        ("solve ipopt with xs_init of a wrong shape", lambda f: solve(p, method="ipopt", xs_init=np.zeros((2, 2))),
         "xs_init"),
        ("solve with init=5", lambda f: solve(p, init=5), "init"),
        ("solve with starts=0", lambda f: solve(p, starts=0), "starts"),
        ("solve with workers and no starts", lambda f: solve(p, workers=2), "workers"),
        ("solve with starts and no smoothing", lambda f: solve(p, starts=2), "starts"),
        ("solve on an unknown backend", lambda f: solve(p, backend="gpu"), "backend"),
        ("solve ddp with Ipopt's options", lambda f: solve(p, options=IpoptOptions()), "options"),
        ("solve with a callback that is not callable", lambda f: solve(p, callback=3), "callback"),
        ("problems.make of an unknown name", lambda f: problems.make("nope"), "unknown problem"),
        ("problems.make with mass -1", lambda f: pendulum(mass=-1.0), "mass"),
        ("problems.make with an unknown parameter", lambda f: pendulum(masss=1.0), "masss"),
        ("problems.make with horizon 0", lambda f: problems.make("pendulum", horizon=0), "horizon"),
        ("AdaptiveSchedule with a negative alpha0", lambda f: AdaptiveSchedule(1.0, -1.0, 0.1, 0.1), "alpha0"),
        ("AdaptiveSchedule with a NaN eps0", lambda f: AdaptiveSchedule(float("nan"), 1.0, 0.1, 0.1), "eps0"),
        ("AdaptiveSchedule with rho 1", lambda f: AdaptiveSchedule(1.0, 1.0, 0.1, 0.1, rho=1.0), "rho"),
        ("FixedSchedule with a negative eps", lambda f: FixedSchedule(-1.0, 1e-3), "eps"),
        ("DDPOptions with resample 'never'", lambda f: DDPOptions(resample="never"), "resample"),
        ("DDPOptions with true_growth 0.5", lambda f: DDPOptions(true_growth=0.5), "true_growth"),
        ("IpoptOptions with hessian 'magic'", lambda f: IpoptOptions(hessian="magic"), "hessian"),
        ("a step from a state of the wrong shape", lambda f: p.dynamics.step(np.zeros(3), np.zeros(1)), "x"),
        ("a cube's step from a state one entry short", lambda f: cube.dynamics.step(cube.x0[:-1], np.zeros(cube.nu)),
         r"x must have shape \(13,\)"),
        ("a batched step under controls of the wrong shape", lambda f: p.dynamics.step_batch(np.zeros(2),
                                                                                              np.zeros((4, 2))), "us"),
        ("a step under a control of the wrong shape", lambda f: p.dynamics.step(np.zeros(2), np.zeros(2)), "u"),
        ("a state bound on component 5 of 2", lambda f: solve(_constrained(StateBound(space, [5], upper=1.0))),
         "components: index 5"),
        ("a state bound with a NaN bound", lambda f: StateBound(space, [1], upper=float("nan")), "upper|bound"),
        ("a state bound with lower > upper", lambda f: StateBound(space, [1], lower=2.0, upper=1.0), "lower"),
        ("a smoothed dynamics of noise -1", lambda f: rs_ocp.SmoothedDynamics(p.dynamics, Smoothing(4), -1.0, None),
         "eps"),
        ("a smoothed dynamics of noise NaN", lambda f: rs_ocp.SmoothedDynamics(p.dynamics, Smoothing(4), np.nan, None),
         "eps"),
    ]
    out += [Case(f"api {name}", api(call), pattern) for name, call, pattern in bad_api]

    valid = [   # (name, run, kept): exit 0 and the check holds
        ("cli list", cli("list"), None),
        ("cli --version", cli("--version"), None),
        ("cli solve, smoothing none", cli("solve", "pendulum", *QUICK, "--smoothing", "none", "--max-iter", "3",
                                          "--quiet", "--out", "out"), loads("out", method="ddp")),
        ("cli solve with a parameter", cli("solve", "pendulum", *QUICK, "--param", "mass=2", "--smoothing", "none",
                                           "--max-iter", "2", "--quiet", "--out", "out"), loads("out")),
        ("cli solve of a relative user file", cli("solve", "user.py:plain", "--smoothing", "none", "--max-iter", "2",
                                                  "--quiet", "--out", "out"), loads("out", method="ddp")),
        ("cli compare of a relative user file", cli("compare", "user.py:plain", "--variants", "none", "--seeds", "1",
                                                    "--workers", "1", "--out", "out"),
         lambda f: (f / "out" / "summary.md").stat().st_size > 0),
        ("cli solve --overwrite", cli("solve", "pendulum", *QUICK, "--smoothing", "none", "--max-iter", "2", "--quiet",
                                      "--out", "used", "--overwrite", "--method", "ipopt", setup=solved),
         loads("used", method="ipopt")),
        ("a step from a NaN state gives NaN", api(lambda f: None),
         lambda f: bool(np.all(np.isnan(p.dynamics.step(np.array([np.nan, 0.0]), np.zeros(1)))))),
        ("files readable by others under umask 022", _under_umask(cli("solve", "pendulum", *QUICK, "--smoothing",
                                                                      "none", "--max-iter", "2", "--quiet", "--out",
                                                                      "out")), the_umask_applies),
    ]
    out += [Case(name, run, None, kept) for name, run, kept in valid]

    limited = [   # a file-size limit: the system refuses writes beyond it, as a full disk does
        ("solve --overwrite on a full disk", subprocess_cli("solve", "pendulum", *QUICK, "--smoothing", "none",
                                                            "--quiet", "--out", "used", "--overwrite", "--method",
                                                            "ipopt", limit=1500, setup=solved),
         r"cannot write \S+ in used: File too large; the folder's earlier result, if any, is unchanged",
         loads("used", method="ddp")),
        ("compare on a full disk", subprocess_cli("compare", "pendulum", *QUICK, "--variants", "fixed", "--seeds",
                                                  "1", "--workers", "1", "--out", "job", limit=1500),
         r"cannot write \S+ in job/ddp-fixed/seed0: File too large; .* is lost, the 0 runs", None),
    ]
    out += [Case(f"cli {name}", run, pattern, kept) for name, run, pattern, kept in limited]
    return out


def _with_setup(run, setup):
    def wrapped(folder):
        setup(folder)
        return run(folder)
    return wrapped


def _under_umask(run):
    def wrapped(folder):
        old = os.umask(0o022)
        try:
            return run(folder)
        finally:
            os.umask(old)
    return wrapped


def _constrained(constraint):
    problem = pendulum()
    problem.constraints = [constraint]
    return problem


def classify(case: Case, folder: Path) -> tuple[str, str]:
    """(outcome, what was seen) of ``case`` run in ``folder``."""
    try:
        code, stdout, stderr = case.run(folder)
    except Exception as exc:   # noqa: BLE001 - what escapes is the finding
        return "traceback", f"{type(exc).__name__}: {exc}"[:200]
    message = stderr.strip().splitlines()[-1] if stderr.strip() else ""
    if "Traceback" in stderr:
        return "traceback", message[:200]
    if case.kept is not None:
        try:
            intact = case.kept(folder)
        except Exception as exc:   # noqa: BLE001
            intact, message = False, f"{message} / check: {type(exc).__name__}: {exc}"
        if not intact:
            return "loss", message[:200]
    if case.refused is None:
        return ("clean", "") if code == 0 else ("refused", message[:200])
    if code == 0:
        return "silent", stdout.strip().splitlines()[-1][:200] if stdout.strip() else "exit 0"
    if not re.search(case.refused, stderr):
        return "unnamed", message[:200]
    return "clean", ""


def sweep(log=print) -> dict[str, list[tuple[str, str]]]:
    """Every case in a fresh folder; {outcome: [(case, what was seen)]}."""
    outcomes: dict[str, list[tuple[str, str]]] = {k: [] for k in OUTCOMES}
    for case in cases():
        with tempfile.TemporaryDirectory() as tmp:
            outcome, seen = classify(case, Path(tmp))
        outcomes[outcome].append((case.name, seen))
        if outcome != "clean":
            log(f"{outcome.upper():9s} {case.name}: {seen}")
    return outcomes


def main() -> int:
    outcomes = sweep()
    total = sum(len(v) for v in outcomes.values())
    print(f"{total} cases: " + ", ".join(f"{len(outcomes[k])} {k}" for k in OUTCOMES))
    return 0 if len(outcomes["clean"]) == total else 1


if __name__ == "__main__":
    raise SystemExit(main())
