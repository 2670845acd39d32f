"""The ``rs-ocp`` command: list problems, solve one, compare solvers, benchmark iterations.

    rs-ocp list
    rs-ocp solve PROBLEM [--method ddp] [--smoothing adaptive] [--samples M] [--max-samples M'] [--seed S] [--out DIR]
                 [--overwrite] [--init DIR] [--starts K [--first-success] [--workers N | --dask | --scheduler ADDR]]
    rs-ocp compare PROBLEM [--methods ddp,ipopt] [--seeds K] [--starts K] [--out DIR]
                   [--workers N | --dask | --scheduler ADDR]
    rs-ocp study samples [--problem cartpole-friction] [--samples 1,2,4,8,16,32] [--seeds 10]
    rs-ocp study schedule|estimator|baselines [--problems a,b] [--seeds 10] [--out rs_ocp_out/studies]
    rs-ocp study sample-count [--problems a,b] [--samples 1,4,8,16] [--max-samples 32] [--seeds 10-19]
    rs-ocp study starts [--problems a,b] [--starts 4] [--seeds 10-19]
    rs-ocp benchmark PROBLEM [--samples 1,4,8,16] [--reference] [--backends] [--crocoddyl] [--solve] [--contact]

PROBLEM is a registered name (``rs-ocp list``) or a user's factory, ``path/to/file.py:function`` or
``package.module:function`` (its keyword parameters set with ``--param``); see problems.make.

Bad input is reported as ``rs-ocp: error: ...`` on stderr with exit code 2, without a traceback, before any
solve starts or any folder is written. A Ctrl-C stops the solve at the end of its iteration: ``solve`` saves the
last iterate (status "stopped"), ``compare`` and ``study`` save the stopped run and exit; all exit with code 130,
and running the same ``compare`` or ``study`` again loads the finished runs and re-solves the stopped one.
``solve`` refuses an output folder that already holds a result unless ``--overwrite`` is given; ``--init DIR``
starts it from the Result saved in DIR (its controls, states and multipliers: rs_ocp.solve's ``init``).

``compare`` and ``study`` run their runs on ``--workers`` local processes (default: the machine's cores; 1: one
after another in this process), or on a Dask cluster: ``--dask`` starts a LocalCluster of ``--workers``
processes, ``--scheduler ADDRESS`` connects to a running scheduler (see rs_ocp.runs and docs/parallel.md).
``solve --starts K`` runs a multi-start (rs_ocp.multistart) on them the same way.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import sys
import math
from pathlib import Path


import problems

from . import plotting
from .smoothing import ESTIMATORS, Smoothing
from .result import Result, ResultFileError, WriteError
from .solvers import METHODS, SCHEDULES, solve
from . import __version__
from .runs import RunNotSaved, StudyInterrupted, writable_folder
from .workers import machine_cores
from .validation import positive_int
from .studies import STUDIES, compare, format_table, seed_list

DEFAULT_OUT = Path("rs_ocp_out")


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise ValueError(message)


def parse_params(pairs: list[str] | None) -> dict:
    """Problem parameters from KEY=VALUE strings (--param): values as Python literals (int, float, tuple, ...),
    else as a float (nan, inf), else the string itself; problems.make checks them by name."""
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--param must be KEY=VALUE, got {pair!r}")
        if key in out:
            raise ValueError(f"--param: {key} is given twice; give each parameter once")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            try:
                out[key] = float(value)   # nan, inf: refused by name by problems.make
            except ValueError:
                out[key] = value
    return out


def distinct(flag: str, items: list) -> list:
    """``items`` of a comma-separated flag, or ValueError naming the flag and the entry given twice (it would
    be counted twice in a table)."""
    seen = set()
    for item in items:
        if item in seen:
            raise ValueError(f"{flag}: {item!r} is given twice")
        seen.add(item)
    return items


MAX_SEEDS = 10_000   # more runs than any study here makes: a typo, refused before a list of them is built


def parse_seeds(text: str) -> int | list[int]:
    """--seeds: a count K (seeds 0..K-1), a range A-B (A..B, both included) or a list a,b,c, checked by
    studies.seed_list, at most MAX_SEEDS of them; ValueError naming the flag."""
    try:
        if "-" in text.strip()[1:]:
            first, last = (int(v) for v in text.split("-", 1))
            if last - first + 1 > MAX_SEEDS:
                raise OverflowError
            seeds = list(range(first, last + 1))
        elif "," in text:
            seeds = [int(v) for v in text.split(",") if v.strip()]
        else:
            seeds = int(text)
            if seeds > MAX_SEEDS:
                raise OverflowError
        seed_list(seeds)
    except OverflowError:
        raise ValueError(f"--seeds: {text!r} asks for more than {MAX_SEEDS} runs") from None
    except ValueError:
        raise ValueError(f"--seeds must be a count K >= 1, a range A-B or a list a,b,c of distinct seeds >= 0, "
                         f"got {text!r}") from None
    return seeds


def _cmd_list(args) -> int:
    for name in problems.names():
        print(f"{name:28s} {problems.describe(name)}")
    return 0


def _smoothing_args(args, problem):
    if args.smoothing == "none":   # flags that would do nothing: refused, not ignored
        for flag, value in (("--samples", args.samples), ("--estimator", args.estimator)):
            if value is not None:
                raise ValueError(f"{flag}: --smoothing none solves the true problem without samples; drop "
                                 f"{flag} or choose --smoothing fixed or adaptive")
    samples = args.samples if args.samples is not None else problem.defaults.for_method(args.method).samples
    if args.max_samples is not None and args.max_samples <= samples:
        raise ValueError(f"--max-samples must be above the sample count M={samples}, got {args.max_samples}")
    if args.max_samples is not None and args.method != "ddp":
        raise ValueError("--max-samples (a variance-driven M) needs --method ddp")
    if args.max_samples is not None and args.smoothing == "none":
        raise ValueError("--max-samples (a variance-driven M) needs a smoothing schedule, not --smoothing none")
    return Smoothing(samples=samples, estimator=args.estimator or "first-order", max_samples=args.max_samples) \
        if args.smoothing != "none" else None


_PICTURES = ("convergence.png", "trajectories.png", "filmstrip.png", "motion.gif")


def _cmd_solve(args) -> int:
    problem = problems.make(args.problem, **parse_params(args.param)).with_defaults()
    smoothing = _smoothing_args(args, problem)
    out = Path(args.out) if args.out else DEFAULT_OUT / problem.name / f"{args.method}-{args.smoothing}"
    writable_folder(out, overwrite=args.overwrite)
    if args.animate and getattr(problem.dynamics, "model", None) is None:
        raise ValueError(f"--animate: problem {args.problem!r} has no Pinocchio model to draw")
    if problem.defaults.derivation is not None:   # defaults derived from the problem: say what and why
        from .defaults import describe_derivation

        print("\n".join(describe_derivation(problem.defaults.derivation)))
    init = None
    if args.init is not None:
        try:
            init = Result.load(args.init)
        except ResultFileError as exc:
            raise ValueError(f"--init: {exc}") from None
        if init.us.shape != (problem.horizon, problem.nu):
            raise ValueError(f"--init: {args.init} holds controls of shape {init.us.shape}, problem "
                             f"{problem.name!r} has (horizon, nu) = {(problem.horizon, problem.nu)}")
    starts = positive_int("--starts", args.starts)
    if starts == 1 and (args.first_success or args.dask or args.scheduler or args.workers is not None):
        raise ValueError("--workers, --dask, --scheduler and --first-success run the starts of a multi-start: "
                         "give --starts K > 1")
    with contextlib.ExitStack() as stack:
        workers, executor = stack.enter_context(_executor(args)) if starts > 1 else (1, None)
        result = solve(problem, method=args.method, smoothing=smoothing, schedule=args.smoothing, seed=args.seed,
                       max_iter=args.max_iter, verbose=not args.quiet, starts=starts,
                       workers=workers, executor=executor, first_success=args.first_success, init=init,
                       threads=None if args.threads is None else positive_int("--threads", args.threads))
    if starts > 1:
        print(_starts_table(result))
    try:
        result.save(out)
    except WriteError as exc:
        raise WriteError(f"{exc}; this solve's result (status {result.status}, true cost {result.cost:.6g}) is not "
                         f"saved") from None
    for name in _PICTURES:   # an earlier run's pictures must not stand beside this result
        (out / name).unlink(missing_ok=True)
    if result.extra.get("interrupted"):
        print(f"interrupted (Ctrl-C): the last iterate saved in {out} (status stopped, "
              f"{result.iterations} iterations, true cost {result.cost:.6g})")
        return 130
    with _kept_when_a_write_fails(f"the result is saved in {out}"):   # the figures are drawn from it
        plotting.close(plotting.convergence([result], path=out / "convergence.png"),
                       plotting.trajectories([result], problem.dt, path=out / "trajectories.png",
                                             state_names=problem.state_names, control_names=problem.control_names))
        if args.animate:
            model = problem.dynamics.model
            plotting.close(plotting.filmstrip(result, model, path=out / "filmstrip.png", target=problem.target,
                                              dt=problem.dt))
            plotting.animation(result, model, out / "motion.gif", target=problem.target)
            print(f"wrote {out}/filmstrip.png and motion.gif")
    print(f"success={result.success} ({problem.success_description}); status={result.status}; "
          f"true cost={result.cost:.6g}; iterations={result.iterations}; wall time={result.wall_time:.2f} s")
    contact = result.extra.get("contact_solve")
    if contact and (contact["at_cap"] or contact["fallbacks"]):
        print(f"contact solve: {contact['at_cap']} of {contact['steps']} steps ran PGS to its iteration cap, "
              f"{contact['fallbacks']} kept PGS's approximate impulses (no exact mode set found)")
    print(f"wrote {out}/result.json, trajectory.npz, convergence.png, trajectories.png")
    return 0


@contextlib.contextmanager
def _kept_when_a_write_fails(kept: str):
    """A summary or a figure that cannot be written (WriteError, not a run's own RunNotSaved) says, after its
    own message, what of the job is kept: ``kept``."""
    try:
        yield
    except RunNotSaved:
        raise
    except WriteError as exc:
        raise WriteError(f"{exc}; {kept}") from None


def _starts_table(result) -> str:
    """The starts of a multi-start Result, one line each, the returned one marked."""
    lines = [f"{'start':>5} {'seed':>10} {'success':>7} {'true cost':>12} {'iters':>5} {'first ok':>8} "
             f"{'time [s]':>8}  status"]
    for s in result.extra["starts"]:
        mark = " <- returned" if s["start"] == result.extra["start"] else ""
        if s["status"] == "not run":
            lines.append(f"{s['start']:>5} {s['seed']:>10} {'':>7} {'':>12} {'':>5} {'':>8} {'':>8}  not run")
            continue
        first = "-" if s["first_success"] is None else s["first_success"]
        lines.append(f"{s['start']:>5} {s['seed']:>10} {s['success']!s:>7} {s['cost']:12.6g} {s['iterations']:>5} "
                     f"{first!s:>8} {s['wall_time']:8.1f}  {s['status']}{mark}")
    return "\n".join(lines)


def _cmd_compare(args) -> int:
    methods = distinct("--methods", [m.strip() for m in args.methods.split(",") if m.strip()])
    for m in methods:
        if m not in METHODS:
            raise ValueError(f"--methods: unknown method {m!r}; known: {', '.join(METHODS)}")
    variants = distinct("--variants", [v.strip() for v in args.variants.split(",") if v.strip()])
    for v in variants:
        if v not in SCHEDULES:
            raise ValueError(f"--variants: unknown smoothing {v!r}; known: {', '.join(SCHEDULES)}")
    seeds = parse_seeds(args.seeds)
    if not methods:
        raise ValueError(f"--methods: no method in {args.methods!r}")
    if not variants:
        raise ValueError(f"--variants: no smoothing in {args.variants!r}")
    params = parse_params(args.param)
    problem = problems.make(args.problem, **params).with_defaults()   # bad parameters: refused before any write
    out = Path(args.out) if args.out else DEFAULT_OUT / problem.name
    writable_folder(out)
    with _executor(args) as (workers, executor), _kept_when_a_write_fails(
            f"every run is saved under {out}: the same command again, with room, loads them and writes the summary"):
        compare(args.problem, out, seeds, args.samples, methods, params, variants=variants, resume=True,
                workers=workers, executor=executor, overwrite=args.overwrite,
                starts=positive_int("--starts", args.starts))
    print(f"wrote {out}/summary.md, summary.json, convergence.png, trajectories.png and the results")
    return 0


def _cmd_benchmark(args) -> int:
    from . import bench
    from .backends import compiled

    if not compiled.available():
        raise ValueError("benchmark: the compiled core is not built (reinstall with `pip install .`)")
    if args.rounds < 1:
        raise ValueError(f"--rounds must be >= 1, got {args.rounds}")
    if args.iterations < 0:
        raise ValueError(f"--iterations must be >= 0, got {args.iterations}")
    params = parse_params(args.param)
    ref = bench.make_on(args.problem, "reference", **params)
    if "compiled" not in ref.dynamics.backends:
        raise ValueError(f"benchmark: {args.problem}'s dynamics ({type(ref.dynamics).__name__}) do not run on the "
                         f"compiled core, and the benchmark times the compiled step against the Pinocchio kernels "
                         f"it calls; time a solve with `rs-ocp solve` instead")
    fast = bench.make_on(args.problem, "compiled", **params)
    if args.contact and not hasattr(fast.dynamics, "verify_every"):
        raise ValueError(f"--contact: {args.problem}'s dynamics ({type(fast.dynamics).__name__}) have no contact "
                         f"solve to probe")
    m = max(_counts(args.samples))
    t = bench.sample_times(fast, ref, samples=m)
    print(f"{args.problem}: microseconds per sample at one node of M={m} samples (best of 5 rounds), the compiled "
          f"step against the bare Pinocchio kernels it calls, both timed from C++, and the Python reference")
    print(format_table(["what", "compiled [us]", "kernels [us]", "compiled / kernels", "reference [us]",
                        "reference / compiled"], [
        [name, 1e6 * t[key], 1e6 * t["kernels_" + key], t[key] / t["kernels_" + key], 1e6 * t["reference_" + key],
         t["reference_" + key] / t[key]] for name, key in [("step", "step"), ("step + Jacobian", "step_and_jacobian")]
    ]))
    if args.contact:
        c = bench.contact_probe(fast, rounds=args.rounds)
        print(f"{args.problem}: the contact solve over {c['steps']} steps from x0 under eps0-sized random controls "
              f"(restarted every 10), with the verified early stop (verify_every={fast.dynamics.verify_every}) and "
              f"without, same states; {c['mode_changes']} steps relabelled, constraint velocities of the exact "
              f"steps within {c['velocity_change']:.1e}")
        print(format_table(["PGS", "seconds", "median iterations", "mean iterations", "at the cap", "stopped early",
                            "fallbacks"],
                           [[name] + [c[key][k] for k in ("seconds", "median_iterations", "mean_iterations", "at_cap",
                                                          "stopped_early", "fallbacks")]
                            for name, key in (("with the early stop", "with"), ("without", "without"))]))
    if args.iterations > 0:
        backends = {"compiled": fast, "reference": ref} if args.reference else {"compiled": fast}
        rows = bench.iteration_times(backends, samples=_counts(args.samples), iterations=args.iterations,
                                     rounds=args.rounds)
        print(f"{args.problem}: milliseconds per iteration (min over {args.rounds} interleaved rounds of "
              f"{args.iterations} iterations)")
        head = ["variant"] + [h for b in backends for h in (f"{b} [ms]", f"{b} / DDP")]
        if args.reference:
            head.append("reference / compiled")
        print(format_table(head, [
            [r["variant"]] + [v for b in backends for v in (1e3 * r[b], r[f"{b}_ratio_to_ddp"])]
            + ([r["reference"] / r["compiled"]] if args.reference else []) for r in rows]))
    if args.backends:
        rows = bench.backend_iteration_times(fast, iterations=max(args.iterations, 1))
        print(f"{args.problem}: time per iteration of RDDP and Ipopt on the same smoothed problem "
              f"(M=4, eps={fast.defaults.schedule.eps0:g}, frozen samples), same run")
        print(format_table(["backend", "ms per iteration", "iterations", "ratio to DDP"],
                           [[r["backend"], 1e3 * r["seconds_per_iteration"], r["iterations"], r["ratio_to_ddp"]]
                            for r in rows]))
    if args.crocoddyl:
        c = bench.crocoddyl_pendulum(rounds=args.rounds)
        print("pendulum (smooth, N=400): milliseconds per classical DDP iteration, ours against Crocoddyl's "
              "SolverDDP on its native model, same run")
        print(format_table(["solver", "ms per iteration", "iterations", "ratio to Crocoddyl"], [
            ["rs_ocp DDP", 1e3 * c["ours"], c["ours_iterations"], c["ours"] / c["crocoddyl"]],
            ["Crocoddyl SolverDDP", 1e3 * c["crocoddyl"], c["crocoddyl_iterations"], 1.0]]))
    if args.threads is not None:
        n = positive_int("--threads", args.threads, minimum=2)
        for method in ("ddp", "ipopt"):
            r = bench.thread_times(args.problem, method, seed=args.seed, max_iter=args.max_iter, threads=n,
                                   rounds=args.rounds, params=params)
            print(f"{args.problem}: one {'RDDP' if method == 'ddp' else 'R-Ipopt'} solve at the problem's defaults "
                  f"(seed {args.seed}{f', {args.max_iter} iterations at most' if args.max_iter else ''}) on 1 and "
                  f"{n} threads, best of {args.rounds} alternating rounds; the same Result: {r['identical']}")
            print(format_table(["threads", "wall [s]", "iterations", "true cost", "success", "speed-up"],
                               [[k, *r[k], r[1][0] / r[k][0]] for k in (1, n)]))
    if args.solve:
        r = bench.solve_times(args.problem, seed=args.seed, params=params)
        print(f"{args.problem}: one whole RDDP solve at the problem's defaults (seed {args.seed}) on each backend")
        print(format_table(["backend", "wall [s]", "iterations", "true cost", "success", "ratio to compiled"],
                           [[b, w, it, c, ok, w / r["compiled"][0]] for b, (w, it, c, ok) in r.items()]))
    return 0


def _cmd_study(args) -> int:
    if args.name not in STUDIES:
        raise ValueError(f"study: unknown study {args.name!r}; known: {', '.join(STUDIES)}")
    out = Path(args.out) if args.out else DEFAULT_OUT / "studies"
    seeds = parse_seeds(args.seeds)
    writable_folder(out)
    if args.name == "samples":
        kwargs = dict(problem_name=args.problem, sample_counts=_counts(args.samples or "1,2,4,8,16,32"))
    else:
        names = distinct("--problems", [n.strip() for n in args.problems.split(",") if n.strip()]) \
            if args.problems else None
        kwargs = {"problem_names": names} if names else {}
    if args.name == "sample-count":
        counts = _counts(args.samples or "1,4,8,16")
        if args.max_samples < 2:
            raise ValueError(f"--max-samples must be >= 2, got {args.max_samples}")
        kwargs.update(sample_counts=counts, max_samples=args.max_samples)
    if args.name == "starts":
        kwargs.update(starts=positive_int("--starts", args.starts, minimum=2))
    with _executor(args) as (workers, executor), _kept_when_a_write_fails(
            f"every run is saved under {out / 'runs'}: the same command again, with room, loads them and writes the "
            f"summary"):
        STUDIES[args.name](out, seeds=seeds, workers=workers, executor=executor, **kwargs)
    print(f"wrote {out / args.name}/summary.md, summary.json, the figures; every Result under {out / 'runs'}")
    return 0


def _check_workers(args) -> int:
    workers = machine_cores() if args.workers is None else args.workers
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if args.dask and args.scheduler:
        raise ValueError("--dask and --scheduler: give one (--dask starts a local cluster, --scheduler connects to "
                         "a running one)")
    if args.scheduler is not None and not args.scheduler.strip():
        raise ValueError("--scheduler: give the address of a Dask scheduler (e.g. tcp://HOST:8786), got ''")
    if not (math.isfinite(args.connect_timeout) and args.connect_timeout > 0):
        raise ValueError(f"--connect-timeout must be a finite number of seconds > 0, got {args.connect_timeout}")
    return workers


@contextlib.contextmanager
def _executor(args):
    """(workers, executor) for execute_runs from --workers, --dask and --scheduler; a Dask client (and the
    LocalCluster of --dask) is closed on exit."""
    workers = _check_workers(args)
    if not (args.dask or args.scheduler):
        yield workers, None
        return
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ValueError("--dask / --scheduler need dask.distributed: pip install 'rs_ocp[cluster]'") from None
    with contextlib.ExitStack() as stack:
        if args.dask:
            cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                       dashboard_address=None))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(args.scheduler, timeout=args.connect_timeout))
            except (OSError, TimeoutError, ValueError) as exc:
                raise ValueError(f"--scheduler: cannot connect to {args.scheduler!r} ({exc})") from None
        print(f"running on the Dask cluster of {client.scheduler_info()['address']}")
        yield 1, client


def _counts(text: str) -> list[int]:
    try:
        counts = [int(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"--samples must be comma-separated integers, got {text!r}") from None
    if not counts or min(counts) < 1:
        raise ValueError(f"--samples must be positive sample counts, got {text!r}")
    return distinct("--samples", counts)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="rs-ocp", description="Randomized smoothing for optimal control of non-smooth dynamics")
    parser.add_argument("--version", action="version", version=f"rs-ocp {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    sub.add_parser("list", help="list the problems")

    def common(p):
        p.add_argument("problem")
        p.add_argument("--samples", type=int, default=None, help="Monte-Carlo samples M (problem default)")
        p.add_argument("--param", action="append", metavar="KEY=VALUE", help="problem parameter (repeatable)")
        p.add_argument("--out", default=None, help="output folder")

    def parallel(p):
        p.add_argument("--workers", type=int, default=None,
                       help="local processes running the runs (default: the machine's cores; 1: in this process)")
        p.add_argument("--dask", action="store_true", help="run on a Dask LocalCluster of --workers processes")
        p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run on the Dask cluster of this scheduler, e.g. tcp://host:8786")
        p.add_argument("--connect-timeout", type=float, default=20.0, help="seconds to wait for --scheduler")

    p = sub.add_parser("solve", help="solve one problem and write its Result")
    common(p)
    p.add_argument("--method", default="ddp", choices=METHODS)
    p.add_argument("--smoothing", default="adaptive", choices=SCHEDULES)
    p.add_argument("--estimator", default=None, choices=ESTIMATORS, help="gradient estimator (first-order)")
    p.add_argument("--max-samples", type=int, default=None,
                   help="a variance-driven M: from --samples up to this many while the noise is above alpha (ddp)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-iter", type=int, default=None)
    p.add_argument("--quiet", action="store_true",
                   help="no per-iteration table, no line per global step or per start")
    p.add_argument("--animate", action="store_true", help="also write filmstrip.png and motion.gif")
    p.add_argument("--overwrite", action="store_true", help="replace a result already in the output folder")
    p.add_argument("--init", default=None, metavar="DIR", help="start from the Result saved in DIR (controls, "
                                                              "states, multipliers)")
    p.add_argument("--starts", type=int, default=1, help="a multi-start: K solves with independent noise streams "
                                                         "from --seed, the best returned")
    p.add_argument("--first-success", action="store_true", help="end a multi-start once a start succeeds")
    p.add_argument("--threads", type=int, default=None, help="threads of the compiled sample loop and of the "
                                                             "searches' candidates (default: the machine's cores; "
                                                             "the Result is the same for any count)")
    parallel(p)

    p = sub.add_parser("compare", help="classical vs fixed-noise vs adaptive-noise smoothing")
    common(p)
    p.add_argument("--methods", default="ddp", help="comma-separated backends, e.g. ddp,ipopt")
    p.add_argument("--variants", default="none,fixed,adaptive", help="comma-separated smoothing schedules")
    p.add_argument("--seeds", default="10", help="seeds of the smoothed variants: a count K (0..K-1), a range "
                                                 "A-B or a list a,b,c")
    p.add_argument("--overwrite", action="store_true", help="replace the runs of a folder made with other "
                                                            "problem parameters (refused otherwise)")
    p.add_argument("--starts", type=int, default=1, help="each smoothed run a multi-start of K solves from its seed")
    parallel(p)

    p = sub.add_parser("study", help="one of the studies: samples, schedule, estimator, baselines, sample-count, "
                                     "starts (resumable: saved Results are loaded, not re-solved)")
    p.add_argument("name")
    p.add_argument("--problem", default="cartpole-friction", help="the problem of the samples study")
    p.add_argument("--samples", default=None, help="the sample counts of the samples study (1,2,4,8,16,32) and "
                                                   "the fixed ones of sample-count (1,4,8,16)")
    p.add_argument("--max-samples", type=int, default=32, help="the cap of sample-count's variance-driven M")
    p.add_argument("--starts", type=int, default=4, help="the starts of each multi-start of the starts study")
    p.add_argument("--problems", default=None, help="comma-separated problems of the other studies "
                                                    "(default: every non-smooth problem)")
    p.add_argument("--seeds", default="10", help="a count K (0..K-1), a range A-B or a list a,b,c")
    p.add_argument("--out", default=None, help="the studies' folder (default rs_ocp_out/studies)")
    parallel(p)

    p = sub.add_parser("benchmark", help="timings measured side by side: the step against its kernels, DDP vs "
                                         "RDDP iterations, compiled vs reference, against Crocoddyl")
    p.add_argument("problem")
    p.add_argument("--samples", default="1,4,8,16", help="the sample counts M of the RDDP iterations (the largest "
                                                         "is the node of the per-sample timings)")
    p.add_argument("--iterations", type=int, default=5, help="iterations per variant (0: per-sample timings only)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--reference", action="store_true", help="also time the iterations on the Python reference")
    p.add_argument("--backends", action="store_true", help="also time an Ipopt iteration against a DDP one")
    p.add_argument("--crocoddyl", action="store_true", help="also time our DDP against Crocoddyl's SolverDDP "
                                                            "on the smooth pendulum (needs crocoddyl)")
    p.add_argument("--solve", action="store_true", help="also time one whole solve on each backend")
    p.add_argument("--contact", action="store_true", help="also probe the contact solve: PGS iterations, steps at "
                                                          "its cap, early stops, with and without the early stop")
    p.add_argument("--threads", type=int, default=None, metavar="N", help="also time one RDDP and one R-Ipopt "
                                                                         "solve on 1 and on N threads")
    p.add_argument("--max-iter", type=int, default=None, help="the iteration budget of --threads' solves")
    p.add_argument("--seed", type=int, default=0, help="the seed of --solve and --threads")
    p.add_argument("--param", action="append", metavar="KEY=VALUE")
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        for name in ("out", "scheduler", "init"):   # an empty value would silently mean the default
            if getattr(args, name, None) == "":
                raise ValueError(f"--{name}: empty; give a folder or an address, or leave the flag out")
        return {"list": _cmd_list, "solve": _cmd_solve, "compare": _cmd_compare, "study": _cmd_study,
                "benchmark": _cmd_benchmark}[args.command](args)
    except StudyInterrupted as exc:
        print(f"rs-ocp: {exc}", file=sys.stderr)
        return exc.returncode
    except KeyboardInterrupt:
        print("rs-ocp: interrupted (Ctrl-C)", file=sys.stderr)
        return 130
    except (ValueError, TypeError) as exc:
        print(f"rs-ocp: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # a full disk, a file-size limit, a folder made read-only during the job
        said = exc if isinstance(exc, WriteError) else f"{exc.filename or 'a file'}: {exc.strerror or exc}"
        print(f"rs-ocp: error: {said}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
