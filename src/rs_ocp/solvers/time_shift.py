"""A global step on the time axis: the controls shifted in time, each shift polished on the true problem.

On contact dynamics the time of a contact event (a lift-off, a touch-down) is a decision that local methods
cannot move in one direction: on the ground below the weight, more thrust has no effect on the true dynamics
(zero gradient) and only costs, so a take-off's lift-off can move later but not earlier, and the smoothed
problem's solution at the noise levels that set the lift-off lifts off late (docs/problems/history.md). Shifting
the whole control sequence in time moves every event together; classical DDP on the true problem then
reshapes what follows the event (a smooth problem there) and keeps its time. The true cost of the polished
shifts is a function of one integer; ``time_shift_polish`` either scans it on a coarse grid and refines
around the best (``search="grid"``, for costs with several valleys over the shifts, as the hopper's), or
brackets its minimum by a golden-section search (``search="golden"``, for a cost with one valley, as the
quadrotor's, in a fraction of the polishes), and returns the best polished candidate (``Problem.rank``: the
violation's excess over the tolerance, then the true cost; a candidate meeting the task's criterion before
one that does not).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..problem import Problem
from ..result import Result
from .ddp import DDPOptions, TimeShift
from .polish_search import Polishes, SearchStopped, fold_search, standing

GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0   # 0.618...: the fraction of a bracket kept by one golden-section step


def _check_shift(name: str, value, n: int) -> int:
    """``value`` as an int in (-n, n), or raise naming ``name``."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not -n < value < n:
        raise ValueError(f"{name} must be an integer in ({-n}, {n}), got {value!r}")
    return int(value)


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
                      options: DDPOptions | None = None, threads: int | None = None,
                      search: str = "grid") -> Result:
    """Classical DDP on the true problem from the controls of ``start`` (a Result or controls (N, nu)) shifted
    by shifts (``shift_controls``) within [shifts[0], shifts[1]] (default [-N // 10, N // 2]), each polished
    for ``scan_iter`` iterations (None: ``max_iter``) with ``options`` (None: the problem's DDP options; their
    global steps are turned off); the best one's polish then goes on to ``max_iter`` iterations in all (a short scan
    ranks the shifts less well: on the double pendulum, 10 iterations ended 0.10 and 0.11 above the full
    scan's true costs on 2 of 3 seeds). The shifts polished (``search``):

    - "grid": every ``step`` nodes over the range (default step max(1, N // 25)), the shift 0, then the
      shifts within ``step`` of the best;
    - "golden": a golden-section search of the range for the minimum of the polished shifts' standing (the
      task's criterion, then Problem.rank), which assumes one valley, until the bracket is at most ``step``
      wide (default max(2, N // 20)): about log(range / step) / log(1.618) + 2 polishes.

    Returns the best polished Result (see the module docstring); its ``extra["time_shift"]`` holds the search,
    the shift chosen, the iterations of all the polishes, those done when the true rollout of a polish's
    iterate first met the task's criterion (None if none did), the dynamics and Jacobian evaluations and wall
    seconds of all the polishes, and every candidate's (shift, true cost, violation, success, iterations, and
    the iterations after which its true rollout first met the criterion), in the order they ran."""
    us = problem.check_controls(start.us if isinstance(start, Result) else start, "start")
    n = problem.horizon
    low, high = (-(n // 10), n // 2) if shifts is None else shifts
    low, high = _check_shift("shifts[0]", low, n), _check_shift("shifts[1]", high, n)
    if low > high:
        raise ValueError(f"shifts must be (low, high) with low <= high, got {(low, high)}")
    TimeShift(search, None, step, scan_iter, max_iter)   # names a bad search, step or budget
    step = (max(1, n // 25) if search == "grid" else max(2, n // 20)) if step is None else step
    scan_iter = max_iter if scan_iter is None else min(scan_iter, max_iter)
    polished: dict[int, Result] = {}

    def key(s: int):
        return (*standing(problem, polished[s]), abs(s))

    with Polishes(problem, options, threads) as polishes:
        def polish(candidates) -> None:   # the shifts not polished yet, as one batch (Polishes.run_all)
            todo = [s for s in dict.fromkeys(candidates) if s not in polished and low <= s <= high]
            polished.update(zip(todo, polishes.run_all([shift_controls(us, s) for s in todo], scan_iter)))
            polishes.check()

        try:
            if search == "grid":
                polish([*range(low, high + 1, step), 0])
                centre = min(polished, key=key)
                polish(range(centre - step + 1, centre + step))
            else:
                _golden_section(low, high, step, polish, key)
        except SearchStopped:   # a Ctrl-C: the best of the shifts polished so far
            pass
        best = min(polished, key=key)
        result = polished[best]
        if result.status == "max_iter" and max_iter > result.iterations and not polishes.interrupted:
            on = polishes.run(result.us, max_iter - result.iterations)
            if standing(problem, on) <= standing(problem, result):
                result = on
        result.extra["time_shift"] = dict(
            search=search, shift=best, **polishes.record(),
            candidates=[dict(shift=s, cost=float(r.cost), violation=float(r.max_violation),
                             success=bool(r.success), iterations=int(r.iterations),
                             first_success=r.extra.get("first_success"))
                        for s, r in polished.items()])
    return result


def _golden_section(low: int, high: int, width: int, polish, key) -> None:
    """Narrow [low, high] around the minimum of key(shift) by golden-section steps on integer shifts until it
    is at most ``width`` wide, calling polish([shifts]) before comparing their keys (polish skips the shifts
    already polished, so each step polishes one new shift). The steps run while the bracket is wider than 3
    nodes, where both inner points lie strictly inside it and every step narrows it; a narrower bracket still
    wider than ``width`` is polished whole."""
    a, b = low, high
    c, d = b - round(GOLDEN * (b - a)), a + round(GOLDEN * (b - a))
    while b - a > max(width, 3):
        if d <= c:   # rounding: the two inner points fell on one node (a < c < b - 1 here)
            d = c + 1
        polish([c, d])
        if key(c) <= key(d):   # the minimum lies in [a, d]; c becomes the new right inner point
            b, d = d, c
            c = b - round(GOLDEN * (b - a))
        else:                  # in [c, b]; d becomes the new left inner point
            a, c = c, d
            d = a + round(GOLDEN * (b - a))
    if b - a > width:
        polish(range(a, b + 1))


def with_time_shift(problem: Problem, result: Result, options: DDPOptions | None = None,
                    threads: int | None = None) -> Result:
    """A smoothed solve's Result followed by ``time_shift_polish`` from its controls with the solve's
    ``options`` and their DDPOptions.time_shift settings, folded in by polish_search.fold_search (the polished
    shift's trajectory where it ranks before the solve's own; the search counted either way);
    ``extra["time_shift"]`` is the search's record (time_shift_polish) with "improved" and "cost_before"."""
    if not np.all(np.isfinite(result.us)):
        return result
    settings = (options or DDPOptions()).time_shift_settings or TimeShift()
    polished = time_shift_polish(problem, result, options=options, threads=threads, **asdict(settings))
    return fold_search(problem, result, polished, "time_shift",
                       f"controls shifted {polished.extra['time_shift']['shift']} nodes")
