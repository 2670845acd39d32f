"""Solver defaults derived from a problem, for the problems that come without hand-tuned ones.

``derive_defaults(problem)`` measures the smoothed problem at its initial guess, with M = 4 samples and a fixed
seed, and chooses (the rule is documented in docs/concepts.md, its record on the shipped problems in
docs/tutorials/symbolic.md):

- eps0: the noise must be large enough for the smoothed gradient to see past the non-smoothness (a friction
  threshold, a contact that must open). ||Q_u||_inf of the smoothed problem at the initial guess is measured
  at eps = 10^k for k = -2..2 (in the units of the controls); eps_on is the smallest eps at which it reaches
  half its largest value, and eps0 = 10 eps_on, capped at half the smallest control range when the controls
  are bounded.
- alpha0 = ||Q_u||_inf at eps0 / 10: the first sub-problem ends once the gradient has dropped tenfold.
- eps_min = eps0 / 1000 and alpha_min = alpha0 / 1000 (about ten halvings of each), M = 4 samples,
  warm-up 5 iterations, 20 iterations per sub-problem, 300 in all.
"""

from __future__ import annotations

import numpy as np

from .problem import Problem, SolverDefaults

PROBE_NOISE = tuple(10.0 ** k for k in range(-2, 3))


def gradient_at_initial_guess(problem: Problem, eps: float, samples: int = 4, seed: int = 0) -> float:
    """||Q_u||_inf of DDP's first backward pass on the problem smoothed with noise eps (M samples, seeded), at
    its initial guess."""
    from .schedule import FixedSchedule
    from .smoothing import Smoothing
    from .solvers import solve
    from .solvers.ddp import DDPOptions

    result = solve(problem, smoothing=Smoothing(samples), schedule=FixedSchedule(eps, 0.0), seed=seed, max_iter=1,
                   options=DDPOptions(resample="iteration"))
    return float(result.history[0].qu_inf) if result.history else float("nan")


def derive_defaults(problem: Problem, samples: int = 4) -> SolverDefaults:
    """SolverDefaults for ``problem`` by the rule of the module docstring."""
    saved, problem.defaults = problem.defaults, SolverDefaults(1.0, 1.0, 1e-3, 1e-3)   # placeholders while probing
    try:
        probes = np.array([gradient_at_initial_guess(problem, eps, samples) for eps in PROBE_NOISE])
        finite = np.isfinite(probes)
        if not finite.any() or np.nanmax(probes) <= 0:
            raise ValueError(f"{problem.name}: cannot derive solver defaults: the smoothed gradient at the "
                             f"initial guess is zero or not finite at every probed noise level "
                             f"{list(PROBE_NOISE)}; give SolverDefaults")
        eps_on = PROBE_NOISE[int(np.argmax(finite & (probes >= 0.5 * np.nanmax(probes))))]
        eps0 = 10.0 * eps_on
        if problem.u_lower is not None and problem.u_upper is not None:
            eps0 = min(eps0, 0.5 * float(np.min(problem.u_upper - problem.u_lower)))
        alpha0 = gradient_at_initial_guess(problem, eps0, samples) / 10.0
    finally:
        problem.defaults = saved
    return SolverDefaults(eps0=eps0, alpha0=alpha0, eps_min=eps0 / 1000.0, alpha_min=alpha0 / 1000.0,
                          samples=samples, max_iter=300, max_iter_per_level=20, warmup_iters=5)
