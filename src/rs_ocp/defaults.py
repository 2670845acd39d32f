"""Solver defaults derived from a problem, for the problems that come without hand-tuned ones.

``derive_defaults(problem)`` reads the problem at its initial guess (controls u_init, cost J0, the running
cost's control Hessian luu averaged over the nodes) and chooses:

- eps0 = u_budget / 4, with u_budget the constant control whose running cost over the horizon would equal J0
  (N luu u_budget^2 / 2 = J0, the median over the controls): the noise starts at a fraction of the largest
  effort the cost can pay for, which is also the scale past which no friction threshold or contact force the
  task needs can lie; capped at half the smallest control range when the controls are bounded;
- probes of eps0 on the true dynamics: three rollouts of the initial guess plus eps0 z (z standard normal,
  default_rng(seed), clipped to the bounds) must stay finite and cost at most PROBE_GROWTH = 10 times J0;
  while one does not, eps0 is halved (at most ten times): noise that by itself blows the system up is not a
  first noise level;
- alpha0 = ||Q_u||_inf of DDP's first backward pass on the problem smoothed at eps0 (M = 4 samples, seed 0):
  the first sub-problem ends, after its warm-up, once the gradient is below its starting value;
- eps_min = eps0 / 1000, alpha_min = alpha0 / 1000 (ten halvings of each), M = 4 samples, warm-up 10
  iterations, 10 iterations per sub-problem, 200 in all.

What was chosen and why is kept in ``SolverDefaults.derivation`` (and so in every Result's
extra["defaults"]); ``rs-ocp solve`` prints it.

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
    (clipped to the control bounds), with DDPOptions' regularisation: DDPSolver's own linearization and pass."""
    from .smoothing import Smoothing, SmoothedDynamics
    from .solvers.ddp import DDPSolver

    solver = DDPSolver(problem)
    us = np.clip(problem.initial_controls(), solver.lower, solver.upper) if solver.bounded else \
        problem.initial_controls()
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(samples), eps, problem.horizon, seed, 0,
                                             np.random.default_rng(seed))
    model.next_iteration()
    lin = solver.linearize(model, us)
    if isinstance(lin, str):
        return float("nan")
    policy, _ = solver._regularised_backward(lin, solver.options.reg_init, us)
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


PROBE_GROWTH = 10.0
PROBES = 3
BACK_OFFS = 10


def probe_noise(problem: Problem, eps: float, seed: int = 0) -> float:
    """The largest true cost of PROBES rollouts of the initial guess plus eps z (clipped to the control bounds),
    divided by the initial guess's J0; inf when one is not finite."""
    rng = np.random.default_rng((seed, 7))
    us0 = problem.initial_controls()
    j0 = problem.true_cost(us0)
    lower = problem.u_lower if problem.u_lower is not None else -np.inf
    upper = problem.u_upper if problem.u_upper is not None else np.inf
    worst = 0.0
    for _ in range(PROBES):
        with np.errstate(over="ignore", invalid="ignore"):
            cost = problem.true_cost(np.clip(us0 + eps * rng.standard_normal(us0.shape), lower, upper))
        if not np.isfinite(cost):
            return float("inf")
        worst = max(worst, cost / j0)
    return worst


def derive_defaults(problem: Problem, samples: int = 4, seed: int = 0) -> SolverDefaults:
    """SolverDefaults for ``problem`` by the rule of the module docstring, with the rule's record in
    ``derivation``."""
    budget = control_budget(problem)
    eps0 = budget / 4.0
    why = {"u_budget": budget, "eps0_rule": "u_budget / 4", "eps0_rule_value": eps0}
    if problem.u_lower is not None and problem.u_upper is not None:
        cap = 0.5 * float(np.min(problem.u_upper - problem.u_lower))
        if cap < eps0:
            eps0, why["capped_by_bounds"] = cap, cap
    probes = []
    for _ in range(BACK_OFFS + 1):
        ratio = probe_noise(problem, eps0, seed)
        probes.append({"eps": eps0, "worst_cost_ratio": ratio, "passed": bool(ratio <= PROBE_GROWTH)})
        if ratio <= PROBE_GROWTH:
            break
        eps0 /= 2.0
    why["probes"] = probes
    alpha0 = gradient_at_initial_guess(problem, eps0, samples, seed)
    if not (np.isfinite(alpha0) and alpha0 > 0):
        raise ValueError(f"{problem.name}: cannot derive solver defaults: the smoothed gradient at the initial "
                         f"guess is {alpha0} at eps0 = {eps0:g}; give SolverDefaults")
    why.update(eps0=eps0, alpha0=alpha0, alpha0_rule="||Q_u||_inf of the first smoothed backward pass")
    return SolverDefaults(AdaptiveSchedule(eps0=eps0, alpha0=alpha0, eps_min=eps0 / 1000.0, alpha_min=alpha0 / 1000.0,
                                           warmup_iters=10),
                          ddp=MethodDefaults(samples=samples, max_iter=200, max_iter_per_level=10),
                          ipopt=MethodDefaults(samples=samples, max_iter=400, max_iter_per_level=30),
                          derivation=why)


def describe_derivation(derivation: dict) -> list[str]:
    """The lines ``rs-ocp solve`` prints of SolverDefaults.derivation."""
    lines = [f"derived defaults: eps0 = {derivation['eps0']:.4g} (u_budget / 4 = {derivation['eps0_rule_value']:.4g}"
             + (f", capped at half the control range {derivation['capped_by_bounds']:.4g}"
                if "capped_by_bounds" in derivation else "") + ")"]
    for probe in derivation["probes"]:
        lines.append(f"  probe eps = {probe['eps']:.4g}: noisy rollouts cost up to {probe['worst_cost_ratio']:.3g} x "
                     f"the initial guess's ({'kept' if probe['passed'] else 'too much: halved'})")
    lines.append(f"  alpha0 = {derivation['alpha0']:.4g} ({derivation['alpha0_rule']})")
    return lines
