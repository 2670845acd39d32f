"""Benchmarks measured side by side in one run (ratios, since absolute times drift on shared machines)."""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from .problem import Problem
from .schedule import FixedSchedule, NoSmoothing
from .smoothing import Smoothing
from .solvers import solve


def iteration_times(problem: Problem, samples: Sequence[int] = (1, 4, 8, 16), iterations: int = 5,
                    rounds: int = 3, seed: int = 0) -> list[dict]:
    """Seconds per DDP iteration of classical DDP and of RDDP with each sample count M.

    Every variant runs ``iterations`` iterations from the same controls (a short RDDP warm-up, so that the
    line search has real work), ``rounds`` times, interleaved; the minimum over rounds is kept. Returns one
    row per variant: {"variant", "samples", "seconds_per_iteration", "ratio_to_ddp"}.
    """
    d = problem.defaults
    warm = solve(problem, smoothing=Smoothing(samples=4), schedule=FixedSchedule(d.eps0, d.alpha_min),
                 seed=seed, max_iter=3)
    variants = [("ddp", 0)] + [("rddp", m) for m in samples]
    best = {v: np.inf for v in variants}
    for _ in range(rounds):
        for name, m in variants:
            if name == "ddp":
                kwargs = dict(schedule=NoSmoothing(1e-300))
            else:
                kwargs = dict(smoothing=Smoothing(samples=m), schedule=FixedSchedule(d.eps_min, 1e-300))
            start = time.perf_counter()
            res = solve(problem, us_init=warm.us, seed=seed, max_iter=iterations, max_iter_per_level=iterations,
                        **kwargs)
            elapsed = time.perf_counter() - start
            best[(name, m)] = min(best[(name, m)], elapsed / max(res.iterations, 1))
    base = best[("ddp", 0)]
    return [dict(variant="DDP" if n == "ddp" else f"RDDP M={m}", samples=m, seconds_per_iteration=best[(n, m)],
                 ratio_to_ddp=best[(n, m)] / base) for n, m in variants]
