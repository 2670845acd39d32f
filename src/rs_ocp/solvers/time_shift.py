"""A global step on the time axis: the controls shifted in time, each shift polished on the true problem.

On contact dynamics the time of a contact event (a lift-off, a touch-down) is a decision that local methods
cannot move in one direction: on the ground below the weight, more thrust has no effect on the true dynamics
(zero gradient) and only costs, so a take-off's lift-off can move later but not earlier, and the smoothed
problem's solution at the noise levels that set the lift-off lifts off late (docs/problems/history.md). Shifting
the whole control sequence in time moves every event together; classical DDP on the true problem then
reshapes what follows the event (a smooth problem there) and keeps its time. The true cost of the polished
shifts is a function of one integer; ``time_shift_polish`` scans it on a coarse grid and refines around the
best, and returns the best polished candidate (``Problem.rank``: the violation's excess over the tolerance,
then the true cost; a candidate meeting the task's criterion before one that does not).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..problem import Problem
from ..result import Result
from ..validation import positive_int
from .ddp import DDPOptions


def _check_shift(name: str, value, n: int) -> int:
    """``value`` as an int in (-n, n), or raise naming ``name``."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not -n < value < n:
        raise ValueError(f"{name} must be an integer in ({-n}, {n}), got {value!r}")
    return int(value)


def _standing(problem: Problem, r: Result) -> tuple:
    """The order of two Results here (smaller first): meeting the task's criterion, then Problem.rank."""
    return (not r.success, problem.rank(r.cost, r.max_violation))


def shift_controls(us: np.ndarray, shift: int) -> np.ndarray:
    """The controls us (N, nu) advanced by ``shift`` nodes (shift > 0: u'_t = u_{t+shift}, the last control
    repeated over the final ``shift`` nodes; shift < 0: delayed, the first control repeated over the first
    |shift| nodes). |shift| < N."""
    us = np.asarray(us, dtype=float)
    if us.ndim != 2:
        raise ValueError(f"us must have shape (N, nu), got {us.shape}")
    shift = _check_shift("shift", shift, len(us))
    if shift >= 0:
        return np.concatenate([us[shift:], np.repeat(us[-1:], shift, axis=0)])
    return np.concatenate([np.repeat(us[:1], -shift, axis=0), us[:shift]])


def time_shift_polish(problem: Problem, start: Result | np.ndarray, shifts: tuple[int, int] | None = None,
                      step: int | None = None, scan_iter: int | None = None, max_iter: int = 50,
                      options: DDPOptions | None = None, threads: int | None = None) -> Result:
    """Classical DDP on the true problem from the controls of ``start`` (a Result or controls (N, nu)) shifted
    by each of a grid of shifts (``shift_controls``): every ``step`` nodes over [shifts[0], shifts[1]] (default
    [-N // 10, N // 2], step max(1, N // 25)), the shift 0, then the shifts within ``step`` of the best, each
    polished for ``scan_iter`` iterations (None: ``max_iter``) with ``options`` (None: the problem's DDP
    options; their time_shift is ignored); the best one's polish then goes on to ``max_iter`` iterations in
    all (a short scan ranks the shifts less well: on the double pendulum, 10 iterations ended 0.10 and 0.11
    above the full scan's true costs on 2 of 3 seeds). Returns the best
    polished Result (see the module docstring); its ``extra["time_shift"]`` holds the shift chosen, the
    iterations of all the polishes, those done until the end of the first polish that met the task's
    criterion (None if none did), the dynamics and Jacobian evaluations and wall seconds of all the
    polishes, and every candidate's (shift, true cost, violation, success, iterations), in the order they
    ran."""
    from . import solve

    us = problem.check_controls(start.us if isinstance(start, Result) else start, "start")
    n = problem.horizon
    low, high = (-(n // 10), n // 2) if shifts is None else shifts
    low, high = _check_shift("shifts[0]", low, n), _check_shift("shifts[1]", high, n)
    if low > high:
        raise ValueError(f"shifts must be (low, high) with low <= high, got {(low, high)}")
    step = positive_int("step", max(1, n // 25) if step is None else step)
    max_iter = positive_int("max_iter", max_iter)
    scan_iter = max_iter if scan_iter is None else min(positive_int("scan_iter", scan_iter), max_iter)
    if options is not None and not isinstance(options, DDPOptions):
        raise TypeError(f"options must be a rs_ocp.DDPOptions or None, got {type(options).__name__}")
    options = replace(options or problem.defaults.ddp.options or DDPOptions(), time_shift=False)
    polished: dict[int, Result] = {}
    done, first_success, totals = 0, None, dict(dynamics_evals=0, jacobian_evals=0, wall_time=0.0)

    def key(s: int):
        return (*_standing(problem, polished[s]), abs(s))

    def run(us_init, budget: int) -> Result:
        nonlocal done, first_success
        r = solve(problem, "ddp", us_init=us_init, max_iter=budget, options=options, threads=threads)
        done += r.iterations
        for k in totals:
            totals[k] += getattr(r, k)
        if first_success is None and r.success:
            first_success = done
        return r

    def polish(candidates) -> None:
        for s in candidates:
            if s not in polished and low <= s <= high:
                polished[s] = run(shift_controls(us, s), scan_iter)

    polish(range(low, high + 1, step))
    polish([0])
    best = min(polished, key=key)
    polish(range(best - step + 1, best + step))
    best = min(polished, key=key)
    result = polished[best]
    if result.status == "max_iter" and max_iter > result.iterations:
        on = run(result.us, max_iter - result.iterations)
        if _standing(problem, on) <= _standing(problem, result):
            result = on
    result.extra["time_shift"] = dict(
        shift=best, iterations=done, first_success=first_success, **totals,
        candidates=[dict(shift=s, cost=float(r.cost), violation=float(r.max_violation),
                         success=bool(r.success), iterations=int(r.iterations)) for s, r in polished.items()])
    return result


def with_time_shift(problem: Problem, result: Result, options: DDPOptions | None = None,
                    threads: int | None = None) -> Result:
    """A smoothed solve's Result followed by ``time_shift_polish`` from its controls with the solve's
    ``options`` (DDPOptions.time_shift):
    the polished shift's trajectory, status and gains where it ranks before the solve's own (the task's
    criterion, then Problem.rank), else the solve's. Either way ``iterations``, ``dynamics_evals``,
    ``jacobian_evals`` and ``wall_time`` count the whole search, ``history`` is the solve's followed by the
    chosen polish's iterations (one level past the last: eps = 0), ``extra["first_success"]`` counts the
    search's iterations where the solve itself never met the criterion, and ``extra["time_shift"]`` is the
    search's record (time_shift_polish) with "improved" (whether its trajectory was taken)."""
    if not np.all(np.isfinite(result.us)):
        return result
    polished = time_shift_polish(problem, result, options=options, threads=threads)
    search = polished.extra["time_shift"]
    improved = _standing(problem, polished) < _standing(problem, result)
    out = replace(result, extra=dict(result.extra), history=list(result.history))
    out.extra["time_shift"] = dict(search, improved=improved, cost_before=float(result.cost))
    if out.extra.get("first_success") is None and search["first_success"] is not None:
        out.extra["first_success"] = result.iterations + search["first_success"]
    if improved:   # the chosen polish's records placed at the end of the search, times and evaluations cumulative
        level = 1 + max((r.level for r in result.history), default=-1)
        time0 = result.wall_time + search["wall_time"] - polished.wall_time
        evals0 = result.dynamics_evals + search["dynamics_evals"] - polished.dynamics_evals
        out.history += [replace(r, iteration=result.iterations + k, level=level, time=time0 + r.time,
                                dynamics_evals=evals0 + r.dynamics_evals)
                        for k, r in enumerate(polished.history)]
        out.us, out.xs, out.cost, out.success = polished.us, polished.xs, polished.cost, polished.success
        out.max_violation, out.status = polished.max_violation, polished.status
        out.sensitivities = dict(polished.sensitivities)
        out.extra["returned"] = f"the time-shift polish (controls shifted {search['shift']} nodes)"
        out.message = (f"{result.message}; time-shift polish: controls shifted {search['shift']} nodes, true cost "
                       f"{result.cost:.6g} -> {polished.cost:.6g}")
    else:
        out.message = f"{result.message}; time-shift polish: no shift ranks before the solve's own trajectory"
    out.iterations = result.iterations + search["iterations"]
    out.dynamics_evals += search["dynamics_evals"]
    out.jacobian_evals += search["jacobian_evals"]
    out.wall_time += search["wall_time"]
    return out
