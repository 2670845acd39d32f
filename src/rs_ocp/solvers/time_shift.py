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

import numpy as np

from ..problem import Problem
from ..result import Result
from ..validation import positive_int


def shift_controls(us: np.ndarray, shift: int) -> np.ndarray:
    """The controls us (N, nu) advanced by ``shift`` nodes (shift > 0: u'_t = u_{t+shift}, the last control
    repeated over the final ``shift`` nodes; shift < 0: delayed, the first control repeated over the first
    |shift| nodes). |shift| < N."""
    us = np.asarray(us, dtype=float)
    if us.ndim != 2:
        raise ValueError(f"us must have shape (N, nu), got {us.shape}")
    n = len(us)
    if not isinstance(shift, (int, np.integer)) or isinstance(shift, bool) or not -n < shift < n:
        raise ValueError(f"shift must be an integer in ({-n}, {n}), got {shift!r}")
    if shift >= 0:
        return np.concatenate([us[shift:], np.repeat(us[-1:], shift, axis=0)])
    return np.concatenate([np.repeat(us[:1], -shift, axis=0), us[:shift]])


def time_shift_polish(problem: Problem, start: Result | np.ndarray, shifts: tuple[int, int] | None = None,
                      step: int | None = None, max_iter: int = 50, threads: int | None = None) -> Result:
    """Classical DDP on the true problem from the controls of ``start`` (a Result or controls (N, nu)) shifted
    by each of a grid of shifts (``shift_controls``): every ``step`` nodes over [shifts[0], shifts[1]] (default
    [-N // 10, N // 2], step max(1, N // 25)), then the nodes within ``step`` of the best; each polish has
    ``max_iter`` iterations. Returns the best polished Result (see the module docstring); its
    ``extra["time_shift"]`` holds the shift chosen, the total iterations of all the polishes and every
    candidate's (shift, true cost, violation, success, iterations)."""
    from . import solve

    us = problem.check_controls(start.us if isinstance(start, Result) else start, "start")
    n = problem.horizon
    low, high = (-(n // 10), n // 2) if shifts is None else shifts
    for name, value in (("shifts[0]", low), ("shifts[1]", high)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not -n < value < n:
            raise ValueError(f"{name} must be an integer in ({-n}, {n}), got {value!r}")
    if low > high:
        raise ValueError(f"shifts must be (low, high) with low <= high, got {(low, high)}")
    step = positive_int("step", max(1, n // 25) if step is None else step)
    max_iter = positive_int("max_iter", max_iter)
    polished: dict[int, Result] = {}

    def key(s: int):
        r = polished[s]
        return (not r.success, problem.rank(r.cost, r.max_violation), abs(s))

    def polish(candidates) -> None:
        for s in candidates:
            if s not in polished and low <= s <= high:
                polished[s] = solve(problem, "ddp", us_init=shift_controls(us, int(s)), max_iter=max_iter,
                                    threads=threads)

    polish(range(low, high + 1, step))
    polish([0])
    best = min(polished, key=key)
    polish(range(best - step + 1, best + step))
    best = min(polished, key=key)
    result = polished[best]
    result.extra["time_shift"] = dict(
        shift=int(best), iterations=int(sum(r.iterations for r in polished.values())),
        candidates=[dict(shift=int(s), cost=float(r.cost), violation=float(r.max_violation),
                         success=bool(r.success), iterations=int(r.iterations))
                    for s, r in sorted(polished.items())])
    return result
