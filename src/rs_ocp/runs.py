"""The runs of a multi-run job (``compare``, the studies) and where they execute.

A run is one solve: a registered problem with its parameters, a variant (solver, schedule, M, estimator) and a
seed, described by a picklable ``Run`` so that it can execute in this process, in a pool of local processes or
on a Dask cluster. Wherever it executes, its Result is returned to this process, which saves it in the run's
folder as soon as it arrives (atomically, see Result.save): the workers need no shared file system, a job
killed at any point keeps every run that had come back, and the same job run again loads the saved runs
(complete, and of the same settings: run_fingerprint) and solves only the others. The summaries are built
from the Results afterwards, so a job gives the same tables whatever executed it and in whatever order the runs
ended (wall times aside: they are measured).

Where the runs execute (``execute_runs``, on the engine of rs_ocp.workers):

- ``workers=1``: in this process, one after another. A Ctrl-C (or a SIGTERM, ``kill``) stops the solve at
  the end of its iteration; that run is saved as stopped and the job ends (StudyInterrupted).
- ``workers=N > 1``: a pool of N local processes (concurrent.futures.ProcessPoolExecutor, started with
  "spawn": forking a process that has loaded Pinocchio, CasADi and their threads is unsafe). A Ctrl-C reaches
  the workers too: each stops its solve at the end of the iteration, the runs not started are cancelled, the
  stopped runs are saved, and the job ends. A SIGTERM reaches only the job's own process, which ends its
  workers at once (their runs in flight are lost, as stopped runs are re-solved anyway) and then itself. A
  worker that dies (killed, out of memory) breaks the pool: the
  finished runs are kept and a fresh pool re-runs the unfinished ones, at most ``workers.MAX_POOL_RESTARTS`` times.
- ``executor=``: any concurrent.futures.Executor, or a dask.distributed Client (its executor is used). Dask's
  scheduler re-runs the task of a worker that dies on another worker; a Ctrl-C cancels the runs on the
  cluster that have not come back (they are solved again by the next run of the job).

A run whose user code raises (a success criterion, a cost of a user's problem) is reported by name and the
job goes on with the other runs; at its end a UserCodeError names every such run (the others are saved). A
run whose Result cannot be written (a full disk) ends the job with RunNotSaved, saying which runs are kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import socket
import sys
import tempfile
import time
from concurrent.futures import Executor
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

import problems

from .validation import UserCodeError, positive_int
from .problem import Problem
from .result import Result, ResultFileError, WriteError, write_text_atomic
from .smoothing import Smoothing
from .solvers import METHODS, SCHEDULES, solve
from .workers import StudyInterrupted, as_executor, execute, executor_workers

CROCODDYL_METHODS = {"crocoddyl-ddp": "ddp", "crocoddyl-fddp": "fddp"}   # run method: its crocoddyl solver


@dataclasses.dataclass(frozen=True)
class Run:
    """One solve of a job. ``method``: "ddp", "ipopt", "crocoddyl-ddp" or "crocoddyl-fddp" (unsmoothed);
    ``schedule``: "none", "fixed" or "adaptive" (the problem's defaults); ``samples``: M (None: the problem's
    default); ``params``: the problem's parameters as sorted (name, value) pairs (``Run.of`` takes a dict);
    ``max_iter``: the iteration budget (None: the problem's default); ``max_samples``: a variance-driven M up
    to that many (Smoothing.max_samples; None: M fixed); ``starts``: a multi-start of that many solves from the
    seed (solve's ``starts``; its starts run one after another in the run's process)."""

    problem: str
    variant: str
    seed: int
    method: str = "ddp"
    schedule: str = "adaptive"
    samples: int | None = None
    estimator: str = "first-order"
    params: tuple = ()
    max_iter: int | None = None
    max_samples: int | None = None
    starts: int = 1

    def __post_init__(self):
        if self.method not in (*METHODS, *CROCODDYL_METHODS):
            raise ValueError(f"method must be one of {(*METHODS, *CROCODDYL_METHODS)}, got {self.method!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        Smoothing(self.samples, self.estimator, self.max_samples)   # checks samples, estimator and max_samples
        positive_int("seed", self.seed, minimum=0)
        positive_int("starts", self.starts)
        if self.starts > 1 and (self.schedule == "none" or self.method in CROCODDYL_METHODS):
            raise ValueError(f"starts={self.starts}: a multi-start needs a smoothed schedule (its starts differ by "
                             f"their noise streams only)")

    @classmethod
    def of(cls, problem: str, variant: str, seed: int, params: dict | None = None, **fields) -> "Run":
        """A Run with ``params`` as a dict; a user's factory ``file.py:function`` by its absolute path."""
        problem, params = problems.normalized(problem, params or {})
        return cls(problem, variant, seed, params=params, **fields)

    @property
    def label(self) -> str:
        return f"{self.problem} {self.variant} seed={self.seed}"

    def make_problem(self) -> Problem:
        """The run's problem, built once per process (runs of one problem share it, as a sequential job does)."""
        return _problem(self.problem, self.params)

    def execute(self) -> Result:
        """Solve the run here and return its Result (also for a failed solve: its status says why)."""
        problem = self.make_problem()
        if self.method in CROCODDYL_METHODS:
            from .baselines import solve_crocoddyl

            return solve_crocoddyl(problem, CROCODDYL_METHODS[self.method])
        smoothing = None if self.schedule == "none" else Smoothing(self.samples, self.estimator, self.max_samples)
        return solve(problem, method=self.method, smoothing=smoothing, schedule=self.schedule, seed=self.seed,
                     max_iter=self.max_iter, starts=self.starts)


class RunNotSaved(WriteError):
    """A run's Result that could not be written into its folder (a full disk): the message names the folder,
    the system's reason, and how many runs of the job are saved."""


@dataclasses.dataclass(frozen=True)
class _Guarded:
    """A run whose user code's exception comes back as its outcome instead of ending the job."""

    run: Run

    @property
    def label(self) -> str:
        return self.run.label

    def execute(self) -> Result | UserCodeError:
        try:
            return self.run.execute()
        except UserCodeError as exc:
            return exc


@functools.lru_cache(maxsize=16)
def _problem(name: str, params: tuple) -> Problem:
    return problems.make(name, **dict(params)).with_defaults()


def run_fingerprint(run: Run, problem: Problem) -> str:
    """What a saved run must match to be loaded instead of re-solved, hashed: everything the run was asked for
    (the problem's name or file and factory, the keywords given to it, the variant, method, schedule, M,
    estimator, budget and seed: the Run's fields, with those left to the problem's defaults resolved, so that
    two descriptions of one solve match) and what the problem made of them (its name, its own record of its
    parameters and its solver defaults). A factory that does not copy a keyword into Problem.params is still
    told apart by the keywords it was called with."""
    asked = dataclasses.asdict(run)
    if run.method in METHODS:   # the settings a run leaves to the problem's defaults, as they resolve
        d = problem.defaults.for_method(run.method)
        asked["max_iter"] = d.max_iter if run.max_iter is None else run.max_iter
        if run.schedule == "none":
            asked.update(samples=None, estimator=None, max_samples=None)   # no smoothing: unused
        elif run.samples is None:
            asked["samples"] = d.samples
    doc = {"run": asked, "problem": problem.name, "params": problem.params,
           "defaults": dataclasses.asdict(problem.defaults)}
    text = json.dumps(doc, sort_keys=True, default=lambda o: np.asarray(o).tolist())
    return hashlib.sha256(text.encode()).hexdigest()[:16]


LOCK = ".rs_ocp.lock"
MANIFEST = "job.json"
_HELD: dict[Path, int] = {}   # folders this process owns, and how many nested jobs hold them


@contextlib.contextmanager
def owned_folder(root: Path, problem_params: dict[str, dict], overwrite: bool = False):
    """Own the output folder ``root`` for a job: a lock file holding this process's pid (another live owner on
    this machine: ValueError naming it; a dead one's lock is taken over), and the folder's manifest
    (job.json: each problem's parameters), which refuses runs of a problem made there with other parameters
    unless ``overwrite``, naming the parameters that differ. ``problem_params``: {problem: {name: value}}."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    key = root.resolve()
    if key not in _HELD:
        _take_lock(root / LOCK)
    _HELD[key] = _HELD.get(key, 0) + 1
    try:
        _check_manifest(root / MANIFEST, problem_params, overwrite)
        yield root
    finally:
        _HELD[key] -= 1
        if not _HELD[key]:
            del _HELD[key]
            (root / LOCK).unlink(missing_ok=True)


def _take_lock(lock: Path) -> None:
    me = f"{os.getpid()} {socket.gethostname()}"
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            owner = lock.read_text(errors="replace").split() if lock.exists() else []
            if len(owner) == 2 and owner[1] == socket.gethostname() and owner[0].isdigit() and \
                    _alive(int(owner[0])):
                raise ValueError(f"--out: {lock.parent} is in use by process {owner[0]} (lock file {lock}); wait "
                                 f"for that job to end, or choose another folder") from None
            if len(owner) == 2 and owner[1] != socket.gethostname():
                raise ValueError(f"--out: {lock.parent} is locked by process {owner[0]} on {owner[1]} (lock file "
                                 f"{lock}); remove the lock if that job is over") from None
            lock.unlink(missing_ok=True)   # its owner is gone: taken over
            continue
        with os.fdopen(fd, "w") as f:
            f.write(me)
        return
    raise ValueError(f"--out: cannot take the lock {lock}")


def writable_folder(path: Path, flag: str = "--out", overwrite: bool = True) -> Path:
    """Check, before any solve and without creating anything, that ``path`` can hold results: an existing
    folder in which a file can be written, or a new one under a writable folder; with ``overwrite`` False,
    one without a saved result; every folder still to be made has a name the file system takes and is not a
    dangling symbolic link. ValueError naming ``flag``."""
    for name in path.parts:   # before any lookup: the system refuses to look a too-long name up
        if len(os.fsencode(name)) > 255:
            raise ValueError(f"{flag}: the folder name {name[:40]}... is {len(os.fsencode(name))} bytes long, "
                             f"above the file systems' limit of 255")
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag}: {path} is a file, not a folder")
    parent = path
    while not parent.exists():
        if parent.is_symlink():
            raise ValueError(f"{flag}: {parent} is a symbolic link to {os.readlink(parent)}, which does not exist")
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{flag}: {path} is under {parent}, which is a file")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise ValueError(f"{flag}: cannot write into {parent} ({exc.strerror or exc})") from None
    if not overwrite and (path / "result.json").exists():
        raise ValueError(f"{flag}: {path} already holds a result; pass --overwrite to replace it, or choose "
                         f"another folder")
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _check_manifest(path: Path, problem_params: dict[str, dict], overwrite: bool) -> None:
    def normal(params):
        return json.loads(json.dumps(params, sort_keys=True, default=lambda o: np.asarray(o).tolist()))

    recorded = {}
    if path.exists():
        try:
            recorded = json.loads(path.read_text()).get("params", {})
        except (OSError, ValueError, AttributeError):
            recorded = {}
    merged = dict(recorded)
    for problem, params in problem_params.items():
        new, old = normal(params), recorded.get(problem)
        if old is not None and old != new and not overwrite:
            names = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise ValueError(f"--out: {path.parent} holds runs of {problem} made with other parameters ("
                             + ", ".join(f"{k}: {old.get(k, '(default)')} there, {new.get(k, '(default)')} now"
                                         for k in names)
                             + "); pass --overwrite to replace them, or choose another folder")
        merged[problem] = new
    if merged != recorded or not path.exists():
        write_text_atomic(path, json.dumps({"params": merged}, indent=1, sort_keys=True))


def _saved_run(directory: Path, fingerprint: str) -> tuple[Result | None, str]:
    """The Result saved in ``directory`` if it is complete and of these settings, else (None, why not)."""
    if not (directory / "result.json").exists():
        return None, ""
    try:
        result = Result.load(directory)
    except ResultFileError as exc:
        return None, f"re-solving {directory}: {exc}"
    if result.extra.get("interrupted"):
        return None, f"re-solving {directory}: that run was interrupted"
    if result.extra.get("fingerprint") != fingerprint:
        return None, f"re-solving {directory}: the saved run has other settings (problem parameters, defaults, " \
                     f"variant or seed)"
    return result, ""


class Progress:
    """Reports each run of a job of ``total`` runs as one line: [k/total], the run, its outcome, the time
    elapsed and an estimate of the time left (from the solve times of the runs solved so far, not the ones
    loaded, shared among ``workers``); on a terminal, also a progress bar (tqdm) on stderr."""

    def __init__(self, total: int, log: Callable[[str], None] | None = None, workers: int = 1):
        from tqdm import tqdm

        self.total, self.workers = total, max(1, workers)
        self.done = self.solved = 0
        self.solve_time = 0.0
        self.start = time.perf_counter()
        self.bar = tqdm(total=total, unit="run", file=sys.stderr, disable=True if log is not None else None,
                        leave=False, dynamic_ncols=True)
        self.log = log if log is not None else self.bar.write

    def report(self, what: str, result: Result, loaded: bool) -> None:
        self.done += 1
        if not loaded:
            self.solved += 1
            self.solve_time += result.wall_time
        elapsed = time.perf_counter() - self.start
        per_run = self.solve_time / self.solved if self.solved else 0.0
        left = (self.total - self.done) * per_run / self.workers
        self.log(f"[{self.done}/{self.total}] {what}: {'loaded' if loaded else 'solved'} "
                 f"success={result.success!s:5s} cost={result.cost:.6g} iterations={result.iterations} "
                 f"status={result.status} ({result.wall_time:.1f} s); elapsed {_clock(elapsed)}, "
                 f"about {_clock(left)} left")
        self.bar.update(1)

    def report_failure(self, what: str, error: Exception) -> None:
        self.done += 1
        self.log(f"[{self.done}/{self.total}] {what}: not solved: {error}")
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _clock(seconds: float) -> str:
    minutes, secs = divmod(int(round(seconds)), 60)
    return f"{minutes}m{secs:02d}s" if minutes else f"{secs}s"


def execute_runs(jobs: Sequence[tuple[Run, Path]], *, resume: bool = True, workers: int = 1,
                 executor: Executor | None = None, log: Callable[[str], None] | None = None) -> list[Result]:
    """Execute (or, with ``resume``, load) every run, saving each Result in its folder; returns the Results in
    the order of ``jobs``. ``jobs``: (run, folder) pairs. ``workers``: 1 runs them in this process, N > 1 in a
    pool of N processes; ``executor``: a concurrent.futures.Executor or a dask.distributed Client instead (see
    the module docstring and rs_ocp.workers). ``log``: where the progress lines go (default: stdout, with a
    progress bar on a terminal). StudyInterrupted after a Ctrl-C, once the runs in flight are saved; a run's
    exception is raised once the runs in flight are saved; RuntimeError when the local pool broke more than
    workers.MAX_POOL_RESTARTS times."""
    workers = positive_int("workers", workers)
    executor = as_executor(executor)
    progress = Progress(len(jobs), log, workers=executor_workers(executor) if executor is not None else workers)
    results: list[Result | None] = [None] * len(jobs)
    fingerprints: dict[int, str] = {}
    for index, (run, directory) in enumerate(jobs):
        try:
            problem = run.make_problem()
        except UserCodeError as exc:
            raise UserCodeError(f"{run.label}: {exc} (before any run of this job was solved)") from None
        fingerprint = run_fingerprint(run, problem)
        saved, why = _saved_run(directory, fingerprint) if resume else (None, "")
        if why:
            progress.log(why)
        if saved is not None:
            results[index] = saved
            progress.report(run.label, saved, loaded=True)
        else:
            fingerprints[index] = fingerprint
    for index in fingerprints:   # every run folder to be written, checked before any solve
        writable_folder(jobs[index][1])

    failed: dict[int, UserCodeError] = {}   # by the run's index in the job

    def keep(index: int, result: Result | UserCodeError) -> None:
        run, directory = jobs[index]
        if isinstance(result, UserCodeError):
            failed[index] = result
            progress.report_failure(run.label, result)
            return
        result.extra["fingerprint"] = fingerprints[index]
        try:
            result.save(directory)
        except WriteError as exc:
            saved = sum(r is not None for r in results)
            raise RunNotSaved(f"{exc}; {run.label} is lost, the {saved} runs of this job saved or loaded before it "
                              f"are kept in their folders: the same command again, with room, resumes from them"
                              ) from None
        results[index] = result
        progress.report(run.label, result, loaded=False)
        if result.extra.get("interrupted"):
            sigterm = result.extra["interrupted"] == "SIGTERM"
            raise StudyInterrupted(f"interrupted ({'SIGTERM' if sigterm else 'Ctrl-C'}): {run.label} saved as "
                                   f"stopped in {directory}; run the same command again to resume",
                                   143 if sigterm else 130)

    try:
        execute([_Guarded(run) for run, _ in jobs], keep, indices=list(fingerprints), workers=workers,
                executor=executor, log=progress.log)
    finally:
        progress.close()
    if failed:
        raise UserCodeError(f"{len(failed)} of {len(jobs)} runs not solved, user code raised (the other runs are "
                            f"saved): {', '.join(jobs[i][0].label for i in sorted(failed))}; the first: "
                            f"{failed[min(failed)]}")
    return results   # type: ignore[return-value]
