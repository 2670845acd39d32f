"""The outer loop shared by every backend: walk the noise schedule, warm-start each sub-problem from the
previous solution, keep the per-iteration history, and build the Result.

A backend provides a LevelSolver: ``solve_level(level, model, alpha, us, budget, min_iter, log) ->
LevelOutcome``, which solves the sub-problem whose dynamics are ``model`` (a SmoothedDynamics) to precision
alpha within ``budget`` iterations, taking at least ``min_iter`` (the schedule's warm-up on the first sub-problem
and on a redrawn one, else 1) before it tests alpha, calling ``log(record, us)`` after each iteration with the
iterate's controls (log returns True when the user's callback asks to stop). The continuation builds each
sub-problem's smoothed dynamics: noise eps from the schedule, samples frozen from default_rng((seed, level)) or,
for a backend whose ``resample`` is "iteration", redrawn at every iteration from one default_rng(seed) for the
whole solve.
``level`` numbers the sub-problems solved, redrawn ones included, so a redrawn sub-problem's frozen samples
are new. A sub-problem on the true problem (eps = 0, a schedule's last) gets the rest of the whole solve's
budget and is never redrawn (it has no samples); so does the schedule's last sub-problem for a backend whose
``finish_last`` is True (Ipopt: its last sub-problem is solved to convergence where the budget allows).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from ..problem import Problem, TrueEvaluations
from ..result import STATUSES, IterationRecord, Result
from ..schedule import Schedule
from ..smoothing import Smoothing, SmoothedDynamics


@dataclass
class LevelOutcome:
    """us (N, nu): the sub-problem's last accepted controls; status: 'converged' (solved to alpha),
    'max_iter' (budget spent), 'stalled', 'diverged', 'stopped' or 'solver_error'."""

    us: np.ndarray
    status: str
    message: str = ""
    detail: dict | None = None     # what the backend adds to Result.extra["sub_problems"] (DDP: qu_inf)
    best: tuple[float, float, np.ndarray] | None = None   # (true cost, max violation, us) of the best iterate
                                                           # the backend rolled out (Problem.rank)


class LevelSolver(Protocol):
    resample: str       # "iteration" or "sub-problem"
    finish_last: bool   # the schedule's last sub-problem gets the rest of the whole solve's budget
    final_sub_problem: bool   # set by the continuation before each solve_level: whether its sub-problem is the
    #                           schedule's last (DDP's augmented Lagrangian raises its penalty there)
    true_evaluation: TrueEvaluations   # set by the continuation: the solve's true rollouts, remembered

    def solve_level(self, level: int, model: SmoothedDynamics, alpha: float, us: np.ndarray, budget: int,
                    min_iter: int, log: Callable[..., bool]) -> LevelOutcome: ...


_TABLE_HEADER = f"{'iter':>5} {'level':>5} {'eps':>9} {'alpha':>9} {'cost':>12} {'true cost':>12} " \
                f"{'||Qu||inf':>10} {'step':>8} {'reg':>8} {'evals':>9}"


def _format_row(r: IterationRecord) -> str:
    return (f"{r.iteration:5d} {r.level:5d} {r.eps:9.3e} {r.alpha:9.3e} {r.smoothed_cost:12.6e} "
            f"{r.true_cost:12.6e} {r.qu_inf:10.3e} {r.step:8.4f} {r.reg:8.1e} {r.dynamics_evals:9d}")


class _Interrupt:
    """Which signal (SIGINT, or SIGTERM within stop_on_sigterm) asked the solve to stop; see sigint_stops."""

    requested = False
    signal_name = ""


_STOP_SIGNALS = [signal.SIGINT]   # the signals a solve in the main thread stops on; see stop_on_sigterm


_PENDING: list[str] = []   # a SIGTERM that came between two solves of a job (stop_on_sigterm)


@contextmanager
def stop_on_sigterm():
    """Within it, a solve in the main thread stops on SIGTERM as on a Ctrl-C (a multi-run job, so that a
    scheduler's or a user's ``kill`` saves the run in flight as stopped, see rs_ocp.runs); a SIGTERM between
    two solves (while a result is saved) is kept, and the next solve stops on it before its first iteration.
    One that no solve takes up (it came while the job's last result was saved) is delivered again as the job
    ends. Outside a job a SIGTERM keeps its default: a script looping over solves must end on it, not start
    the next solve."""
    _STOP_SIGNALS.append(signal.SIGTERM)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: _PENDING.append("SIGTERM")) \
        if in_main_thread else None
    try:
        yield
    finally:
        _STOP_SIGNALS.remove(signal.SIGTERM)
        pending = bool(_PENDING)   # one that no solve took up (the job's last result was being saved)
        _PENDING.clear()
        if in_main_thread:
            signal.signal(signal.SIGTERM, previous)
            if pending:
                os.kill(os.getpid(), signal.SIGTERM)   # delivered again, to the handler outside the job


@contextmanager
def sigint_stops():
    """While a solve runs in the main thread, a first SIGINT (or SIGTERM, within stop_on_sigterm) asks it to
    stop at the end of the current iteration (the Result keeps that iterate, with status "stopped"); a second
    one raises KeyboardInterrupt at once. A signal the process ignores (a background job's SIGINT) stays
    ignored."""
    interrupt = _Interrupt()
    if threading.current_thread() is not threading.main_thread():
        yield interrupt
        return

    def handler(signum, frame):
        if interrupt.requested:
            raise KeyboardInterrupt
        interrupt.requested, interrupt.signal_name = True, signal.Signals(signum).name

    previous = {sig: signal.getsignal(sig) for sig in set(_STOP_SIGNALS)}
    for sig, before in previous.items():
        if before is not signal.SIG_IGN:
            signal.signal(sig, handler)
    if _PENDING:   # a SIGTERM came while the job was between solves
        interrupt.requested, interrupt.signal_name = True, _PENDING.pop()
    try:
        yield interrupt
    finally:
        for sig, before in previous.items():
            signal.signal(sig, before)


def _last_finite(problem: Problem, outcome: LevelOutcome, level_start: np.ndarray, level: int) -> LevelOutcome:
    """A diverged sub-problem's outcome, with its controls replaced by those it started from (the previous
    sub-problem's solution) when the true rollout of its own is not finite and that of its start is."""
    if np.isfinite(problem.true_cost(outcome.us)):
        return outcome
    start_cost = problem.true_cost(level_start)
    if not np.isfinite(start_cost):
        return outcome
    return LevelOutcome(level_start, "diverged", f"{outcome.message}; the controls returned are those sub-problem "
                                                f"{level} started from (true cost {start_cost:.6g}), the last "
                                                f"whose true rollout is finite", outcome.detail)


BLOWN_UP = 100.0   # a sub-problem that ends above this multiple of the initial guess's true cost has blown up


def _blown_up(cost: float, start_cost: float) -> bool:
    """Whether a true cost is non-finite, or above BLOWN_UP times a finite, positive start's."""
    return not np.isfinite(cost) or (np.isfinite(start_cost) and start_cost > 0 and cost > BLOWN_UP * start_cost)


class _Continuation:
    """One run of the outer loop: the per-iteration log and the evaluation counts of its sub-problems."""

    def __init__(self, problem: Problem, schedule: Schedule, solver: LevelSolver, smoothing: Smoothing,
                 seed: int | None, callback: Callable | None, verbose: bool, printer: Callable[[str], None]):
        self.problem, self.schedule, self.solver, self.smoothing, self.seed = problem, schedule, solver, smoothing, seed
        self.callback, self.verbose, self.printer = callback, verbose, printer
        self.history: list[IterationRecord] = []
        self.ends: list[dict] = []   # how each sub-problem ended (Result.extra["sub_problems"])
        self.models: list[SmoothedDynamics] = []
        self.start = time.perf_counter()
        self.interrupt = _Interrupt()
        self.start_cost = self.start_violation = float("nan")   # of the initial guess
        self.best: tuple[float, float, np.ndarray, str] | None = None   # the best true iterate seen (Problem.rank):
        #                                                                 (cost, max violation, us, where)
        self.first_success: int | None = None   # iterations done when the true rollout first met the criterion
        self.true_evaluation = solver.true_evaluation = TrueEvaluations(problem)

    def check_success(self, us: np.ndarray, xs: np.ndarray | None = None) -> None:
        """Until the task's criterion is first met: whether the true rollout of us (xs, rolled out here when
        the solver does not give it) meets it, after the iterations logged so far (0: the initial guess)."""
        if self.first_success is None:
            xs = self.problem.rollout(us) if xs is None else xs
            if self.problem.success(xs, us):
                self.first_success = len(self.history)

    def consider(self, cost: float, violation: float, us: np.ndarray, where: str) -> None:
        """Keep (cost, violation, us) as the best true iterate if its true cost is finite and it ranks first
        so far (Problem.rank: by the violation's excess over the tolerance, then by cost)."""
        rank = self.problem.rank
        if np.isfinite(cost) and (self.best is None or rank(cost, violation) < rank(*self.best[:2])):
            self.best = (float(cost), float(violation), np.array(us, copy=True), where)

    def evaluations(self) -> tuple[int, int]:
        return sum(m.dynamics_evals for m in self.models), sum(m.jacobian_evals for m in self.models)

    def log(self, fields: dict, us: np.ndarray | None = None, xs: np.ndarray | None = None) -> bool:
        """Record one iteration, as it ends, with its controls ``us`` (N, nu) and their true rollout ``xs``
        (N+1, nx) where the solver gives them; whether the solve is asked to stop."""
        record = IterationRecord(iteration=len(self.history), time=time.perf_counter() - self.start,
                                 dynamics_evals=self.evaluations()[0], **fields)
        self.history.append(record)
        if us is not None:
            self.check_success(us, xs)
        if self.verbose:
            if record.iteration % 20 == 0:
                self.printer(_TABLE_HEADER)
            self.printer(_format_row(record))
        asked = bool(self.callback(record)) if self.callback is not None else False
        return asked or self.interrupt.requested

    def walk(self, us: np.ndarray, max_iter: int, max_iter_per_level: int) -> LevelOutcome:
        """Solve the schedule's sub-problems in order from the controls us (see the module docstring): the
        outcome of the last one solved."""
        problem, schedule, solver = self.problem, self.schedule, self.solver
        rng = np.random.default_rng(self.seed) if solver.resample == "iteration" else None
        outcome = LevelOutcome(us, "converged", "no sub-problem was solved")
        xs0, start_cost, self.start_violation = self.true_evaluation(us)
        self.start_cost = start_cost
        self.consider(start_cost, self.start_violation, us, "the initial guess")
        self.check_success(us, xs0)
        levels = iter(schedule)
        level_noise = next(levels, None)
        following = next(levels, None)   # None: level_noise is the schedule's last sub-problem
        level, redraws, redrawn = 0, 0, False
        while level_noise is not None and not self.interrupt.requested:
            eps, alpha = level_noise
            model = SmoothedDynamics.for_sub_problem(problem.dynamics, self.smoothing, eps, problem.horizon,
                                                     self.seed, level, rng)
            min_iter = schedule.warmup_iters if level == 0 or redrawn else 1
            budget = max_iter - len(self.history)
            if not model.is_true and not (following is None and solver.finish_last):
                budget = min(max(max_iter_per_level, min_iter), budget)
            if budget <= 0:
                return LevelOutcome(outcome.us, "max_iter", f"iteration budget max_iter={max_iter} spent before "
                                                            f"sub-problem {level} (eps={eps:.3g})")
            level_start = outcome.us
            started_from = None
            if model.is_true and self.best is not None and \
                    problem.rank(*self.best[:2]) < problem.rank(*self.true_evaluation(level_start)[1:]):
                level_start, started_from = self.best[2], self.best[3]   # the polish from the best true point
            self.models.append(model)
            solver.final_sub_problem = following is None
            outcome = solver.solve_level(level, model, alpha, level_start, budget, min_iter, self.log)
            self.ends.append(dict(level=level, eps=eps, alpha=alpha, status=outcome.status,
                                  iterations=len(self.history), **(outcome.detail or {})))
            if started_from is not None:
                self.ends[-1]["started_from"] = started_from
            if outcome.best is not None:
                self.consider(*outcome.best, f"an iterate of sub-problem {level}")
            if outcome.status == "diverged":
                outcome = _last_finite(problem, outcome, level_start, level)
            _, end_cost, end_violation = self.true_evaluation(outcome.us)
            self.consider(end_cost, end_violation, outcome.us, f"the end of sub-problem {level}")
            if outcome.status in ("diverged", "stopped", "solver_error"):
                return outcome
            if _blown_up(end_cost, start_cost) and self.best is not None:
                # the next noise level does not start from a blown-up iterate, but from the best one so far
                self.ends[-1]["restarted_from"] = self.best[3]
                outcome = LevelOutcome(self.best[2], outcome.status, outcome.message, outcome.detail)
            level += 1  # a redrawn sub-problem has a level of its own: its samples are drawn anew
            redrawn = bool(schedule.redraws) and not model.is_true and \
                schedule.redraw(start_cost, end_cost, redraws)
            if redrawn:
                redraws += 1
                outcome = LevelOutcome(level_start, outcome.status, outcome.message)
            else:
                level_noise, following = following, next(levels, None)
        return outcome

    def result(self, outcome: LevelOutcome, us_start: np.ndarray, method: str) -> Result:
        """The Result of the outcome's controls, rolled out on the true dynamics."""
        problem, schedule, smoothing, history = self.problem, self.schedule, self.smoothing, self.history
        wall = time.perf_counter() - self.start
        us = outcome.us
        xs, cost, violation = self.true_evaluation(us)
        status, message = outcome.status, outcome.message
        returned = "the last iterate"
        rank, start_rank = problem.rank, problem.rank(self.start_cost, self.start_violation)
        worse = not np.isfinite(cost) or (np.isfinite(self.start_cost) and rank(cost, violation) > start_rank)
        if worse and status != "stopped" and self.best is not None and rank(*self.best[:2]) < rank(cost, violation):
            # never worse than the start without saying so: the best true iterate seen, and why
            what = "true cost" if not problem.constraints else "(constraint violation, true cost)"
            message = ((message + "; " if message else "") + f"the last iterate's {what} "
                       f"{_pair(problem, cost, violation)} is worse than the initial guess's "
                       f"{_pair(problem, self.start_cost, self.start_violation)}: the best true iterate seen is "
                       f"returned, {self.best[3]} ({what} {_pair(problem, *self.best[:2])})")
            status, us, returned = "diverged", self.best[2], self.best[3]
            xs, cost, violation = self.true_evaluation(us)
        elif worse and (status != "stopped" or not np.isfinite(cost)):
            status = "diverged"   # a non-finite cost is never a success, whatever the task's test says
            above = f", above the initial guess's {self.start_cost:.6g}" if np.isfinite(cost) else ""
            message = (message + "; " if message else "") + \
                f"the true cost of the returned controls is {cost:.6g}{above}"
        message = message or f"{status}: {STATUSES.get(status, status)}"
        if status == "converged" and np.array_equal(us, us_start) and history:
            message = (f"converged at the initial guess, no step taken: ||Q_u||_inf = {history[0].qu_inf:.3g} "
                       f"there, below the precision. On non-smooth dynamics that is a stationary point of stuck "
                       f"friction or inactive contacts (zero Jacobians), not necessarily an optimum; smoothing "
                       f"moves away from it")
        success = bool(np.isfinite(cost)) and problem.success(xs, us)
        extra = {"backend": {"name": problem.backend, **getattr(self.solver, "kernels", {})},
                 "returned": returned, "start_cost": self.start_cost,
                 "problem_params": problem.params, "defaults": dataclasses.asdict(problem.defaults),
                 "sub_problems": self.ends, "first_success": self.first_success,
                 "max_samples": smoothing.max_samples if schedule.smoothed else None}
        if self.interrupt.requested:
            name = self.interrupt.signal_name
            status, extra["interrupted"] = "stopped", name
            message = (f"interrupted by {name}{' (Ctrl-C)' if name == 'SIGINT' else ''} after {len(history)} "
                       f"iterations: the last iterate is returned")
        dynamics_evals, jacobian_evals = self.evaluations()
        if self.verbose:
            self.printer(f"{method} / smoothing={schedule.name}: {message}; true cost {cost:.6e}; "
                         f"{len(history)} iterations; {dynamics_evals} dynamics evaluations; {wall:.2f} s")
        return Result(problem=problem.name, method=method, backend=problem.backend, smoothing=schedule.name,
                      samples=smoothing.samples if schedule.smoothed else 0, seed=self.seed,
                      status=status, success=success, message=message, cost=cost, xs=xs, us=us,
                      iterations=len(history), dynamics_evals=dynamics_evals, jacobian_evals=jacobian_evals,
                      wall_time=wall, history=history, estimator=smoothing.estimator,
                      max_gap=float(getattr(self.solver, "max_gap", 0.0)), extra=extra,
                      max_violation=float(violation),
                      sensitivities=dict(getattr(self.solver, "sensitivities", {})))


def _pair(problem: Problem, cost: float, violation: float) -> str:
    return f"{cost:.6g}" if not problem.constraints else f"({violation:.3g}, {cost:.6g})"


def run_continuation(problem: Problem, schedule: Schedule, solver: LevelSolver, us: np.ndarray, *,
                     method: str, smoothing: Smoothing, seed: int | None, max_iter: int,
                     max_iter_per_level: int, callback: Callable | None = None, verbose: bool = False,
                     printer: Callable[[str], None] = print) -> Result:
    """Solve the schedule's sub-problems in order and return the Result of the last iterate."""
    run = _Continuation(problem, schedule, solver, smoothing, seed, callback, verbose, printer)
    us_start = np.array(us, copy=True)
    with sigint_stops() as interrupt:
        run.interrupt = interrupt
        outcome = run.walk(us, max_iter, max_iter_per_level)
    return run.result(outcome, us_start, method)
