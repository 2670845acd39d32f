"""Solver defaults derived from a problem, for the problems that come without hand-tuned ones.

``derive_defaults(problem)`` reads the problem at its initial guess (controls u_init, cost J0, the running
cost's control Hessian luu averaged over the nodes) and chooses:

- eps0 = u_budget / 4, with u_budget the constant control whose running cost over the horizon would equal J0
  (N luu u_budget^2 / 2 = J0, the median over the controls): the noise starts at a fraction of the largest
  effort the cost can pay for, which is also the scale past which no friction threshold or contact force the
  task needs can lie; capped at half the smallest control range when the controls are bounded;
- alpha0 = ||Q_u||_inf of DDP's first backward pass on the problem smoothed at eps0 (M = 4 samples, seed 0):
  the first sub-problem ends, after its warm-up, once the gradient is below its starting value;
- eps_min = eps0 / 1000, alpha_min = alpha0 / 1000 (ten halvings of each), M = 4 samples, warm-up 10
  iterations, 10 iterations per sub-problem, 200 in all.

Hand-tuned defaults are better where someone knows the problem; how the rule does against those of the shipped
problems, over seeds, is in docs/tutorials/symbolic.md.
"""

from __future__ import annotations

import numpy as np

from .problem import MethodDefaults, Problem, SolverDefaults
from .schedule import AdaptiveSchedule



def gradient_at_initial_guess(problem: Problem, eps: float, samples: int = 4, seed: int = 0) -> float:
    """||Q_u||_inf of DDP's first backward pass on the problem smoothed with noise eps (M samples drawn from
    default_rng(seed), as the first iteration of an RDDP solve with that seed draws them), at its initial guess
    (clipped to the control bounds), with DDPOptions' regularisation."""
    from .backends import Bounds
    from .smoothing import Smoothing, SmoothedDynamics
    from .solvers.ddp import DDPOptions

    options = DDPOptions()
    bounded = problem.u_lower is not None or problem.u_upper is not None
    lower = problem.u_lower if problem.u_lower is not None else np.full(problem.nu, -np.inf)
    upper = problem.u_upper if problem.u_upper is not None else np.full(problem.nu, np.inf)
    us = np.clip(problem.initial_controls(), lower, upper)
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(samples), eps, problem.horizon, seed, 0,
                                             np.random.default_rng(seed))
    model.next_iteration()
    xs, est = model.rollout(problem.x0, us, derivatives=True)
    passes = problem.dynamics.backend.ddp_passes(problem, Bounds(bounded, lower, upper))
    costs = passes.cost_derivatives(xs, us) if np.all(np.isfinite(xs)) else None
    if costs is None or not np.isfinite(costs.cost):
        return float("nan")
    reg = options.reg_init
    policy = passes.backward(est.fx, est.fu, costs, reg, us)
    while policy is None and reg < options.reg_max:
        reg = min(max(reg * options.reg_factor, 1e-9), options.reg_max)
        policy = passes.backward(est.fx, est.fu, costs, reg, us)
    return float("nan") if policy is None else float(policy.qu_inf)


def control_budget(problem: Problem) -> float:
    """u_budget of the module docstring [units of the controls]."""
    us = problem.initial_controls()
    d = problem.cost_derivatives(problem.rollout(us), us)
    luu = np.mean([np.diag(h) for h in d.luu], axis=0)
    if not np.isfinite(d.cost) or d.cost <= 0 or not np.all(luu > 0):
        raise ValueError(f"{problem.name}: cannot derive solver defaults: they need a positive initial cost "
                         f"(got {d.cost}) and a running cost that penalises every control (d2l/du2 > 0, got "
                         f"{luu}); give SolverDefaults")
    return float(np.median(np.sqrt(2.0 * d.cost / (problem.horizon * luu))))


def derive_defaults(problem: Problem, samples: int = 4) -> SolverDefaults:
    """SolverDefaults for ``problem`` by the rule of the module docstring."""
    eps0 = control_budget(problem) / 4.0
    if problem.u_lower is not None and problem.u_upper is not None:
        eps0 = min(eps0, 0.5 * float(np.min(problem.u_upper - problem.u_lower)))
    alpha0 = gradient_at_initial_guess(problem, eps0, samples)
    if not (np.isfinite(alpha0) and alpha0 > 0):
        raise ValueError(f"{problem.name}: cannot derive solver defaults: the smoothed gradient at the initial "
                         f"guess is {alpha0} at eps0 = {eps0:g}; give SolverDefaults")
    return SolverDefaults(AdaptiveSchedule(eps0=eps0, alpha0=alpha0, eps_min=eps0 / 1000.0, alpha_min=alpha0 / 1000.0,
                                           warmup_iters=10),
                          ddp=MethodDefaults(samples=samples, max_iter=200, max_iter_per_level=10),
                          ipopt=MethodDefaults(samples=samples, max_iter=400, max_iter_per_level=30))
