"""Noise schedules: the sequence of sub-problems (eps_k, alpha_k) that the outer loop solves.

A sub-problem is the smoothed problem with noise eps_k, solved until the stopping measure (||Q_u||_inf for DDP)
drops below the precision alpha_k. Every schedule is a plain iterable of (eps, alpha) pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

from .validation import positive_int, real_number


class Schedule:
    """Base class: iterate to get the (eps, alpha) of each sub-problem in order."""

    name = "schedule"
    warmup_iters = 1
    redraws = 0     # the most sub-problems redrawn per solve (see redraw): 0, never

    def __iter__(self) -> Iterator[tuple[float, float]]:
        raise NotImplementedError

    def redraw(self, start_cost: float, end_cost: float, redraws_done: int) -> bool:
        """Whether the sub-problem that just ended is solved again, from the controls it started from, under a
        new draw of the samples, given the true cost of the initial guess (start_cost), that of the
        sub-problem's solution (end_cost) and the number of redraws so far. The base class never redraws."""
        return False

    @property
    def smoothed(self) -> bool:
        return any(eps > 0 for eps, _ in self)


@dataclass(frozen=True)
class AdaptiveSchedule(Schedule):
    """Algorithm 1 of the paper: after each solved sub-problem, eps <- eps / rho and alpha <- alpha / gamma,
    until eps < eps_min and alpha < alpha_min.

    eps is in the units of the controls (the standard deviation of the noise on u). ``warmup_iters`` is the
    least number of iterations of the first sub-problem (Algorithm 1's repeat-until takes one): from a start
    that is stationary in expectation (zero controls under dry friction or on a contact), ||Q_u|| is tiny
    before the Monte-Carlo noise has moved the iterate, and one iteration per level would shrink the noise
    before it has acted.

    ``redraws`` (0: Algorithm 1 as published) lets a sub-problem whose solution has not improved the true cost
    of the initial guess by a fraction ``redraw_tol`` be solved again, from the controls it started from and
    with the first sub-problem's warm-up, under a new draw of the samples, at most ``redraws`` times per solve.
    It is for starts that are stationary in expectation, where whether one draw moves the iterate out of the
    start's basin is a matter of chance (a leg standing on its knee stop, see problems.solo_leg): a solution
    still at, or worse than, the initial guess is that case, and a new draw at the same noise is a new chance
    (the paper's closing section proposes detecting when the noise or the sample count must grow).

    ``polish`` (False: Algorithm 1 as published) ends the schedule with one more sub-problem, the true problem
    (eps = 0, precision alpha_min), warm-started from the last smoothed solution, or from the best true iterate seen
    so far where that one's true cost is lower (a smoothed sub-problem's optimum is not the true one's, and a later,
    smaller noise can move the iterate away from a better true trajectory that a larger noise had found): classical
    DDP (or Ipopt) from the best point the continuation knows. At eps_min the sub-problem is still an average over M
    samples, a frozen draw of them when the backend freezes them, and its solution can stop short of the true
    problem's local optimum (the Solo leg: jumps that end 26 cm up, which the true problem's gradient takes to 29
    cm, see problems.solo_leg). The continuation gives that last sub-problem the rest of the iteration budget.
    """

    eps0: float
    alpha0: float
    eps_min: float
    alpha_min: float
    rho: float = 2.0
    gamma: float = 2.0
    warmup_iters: int = 1
    redraws: int = 0
    redraw_tol: float = 0.01
    polish: bool = False
    name = "adaptive"

    def __post_init__(self):
        real_number("eps0", self.eps0, minimum=0.0, strict=True)
        real_number("alpha0", self.alpha0, minimum=0.0, strict=True)
        real_number("eps_min", self.eps_min, minimum=0.0, strict=True)
        real_number("alpha_min", self.alpha_min, minimum=0.0, strict=True)
        real_number("rho", self.rho, minimum=1.0, strict=True)
        real_number("gamma", self.gamma, minimum=1.0, strict=True)
        positive_int("warmup_iters", self.warmup_iters)
        positive_int("redraws", self.redraws, minimum=0)
        if real_number("redraw_tol", self.redraw_tol, minimum=0.0) >= 1.0:
            raise ValueError(f"redraw_tol must be in [0, 1), got {self.redraw_tol}")
        if not isinstance(self.polish, bool):
            raise TypeError(f"polish must be a bool, got {type(self.polish).__name__}")

    def redraw(self, start_cost: float, end_cost: float, redraws_done: int) -> bool:
        return redraws_done < self.redraws and not end_cost < (1.0 - self.redraw_tol) * start_cost

    def __iter__(self):
        eps, alpha = float(self.eps0), float(self.alpha0)
        while True:
            yield eps, alpha
            eps, alpha = eps / self.rho, alpha / self.gamma
            if eps < self.eps_min and alpha < self.alpha_min:
                break
        if self.polish:
            yield 0.0, float(self.alpha_min)


@dataclass(frozen=True)
class FixedSchedule(Schedule):
    """One sub-problem with constant noise eps, solved to precision alpha."""

    eps: float
    alpha: float
    name = "fixed"

    def __post_init__(self):
        real_number("eps", self.eps, minimum=0.0, strict=True)
        real_number("alpha", self.alpha, minimum=0.0, strict=True)

    def __iter__(self):
        yield float(self.eps), float(self.alpha)


@dataclass(frozen=True)
class NoSmoothing(Schedule):
    """The true problem (eps = 0), solved to precision alpha: classical DDP / multiple shooting."""

    alpha: float
    name = "none"

    def __post_init__(self):
        real_number("alpha", self.alpha, minimum=0.0, strict=True)

    def __iter__(self):
        yield 0.0, float(self.alpha)
