"""Checks of a dynamics' Jacobians against central differences at arbitrary states (the property tests of
tests/test_jacobian_properties.py use them): random states near and in contact, off any rollout.

A state is a node of a rollout of random controls (the problem's noise level around its initial guess), moved
by a random perturbation of every tangent coordinate, optionally pushed into the ground (a free-flyer's or a
vertical base's height lowered); the control is the rollout's, perturbed. At such a state the analytic
Jacobian J is compared with central differences D(h) and D(h/2) of ``step``: within a mode the step is smooth
(its impulses solve the mode system to machine precision), so D(h/2) has a truncation error of about
|D(h) - D(h/2)| / 3 and a rounding error of about eps |x+| / h. The check asks

    |J - D(h/2)| <= |D(h) - D(h/2)| + 1e-8 max(1, |J|)        (elementwise)

i.e. agreement within three times the differences' own error estimate plus rounding. A state is *ambiguous*
(not checked) when the step kept the solver's impulses (StepSolution.fallback), when a constraint's mode
boundary lies within 10 h of it (NCPDynamics.mode_report), or when the differences themselves have not
converged (|D(h) - D(h/2)| above 1e-3 max(1, |J|): a boundary the first-order margin did not see).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .numdiff import finite_difference_jacobians


@dataclass
class JacobianCheck:
    """One state's comparison: ambiguous (why, '' when checked), agrees (the elementwise test above), the
    relative error max|J - D(h/2)| / max(1, |J|), the differences' own error estimate max|D(h) - D(h/2)| on
    the same scale, and the modes of the constraint units."""

    ambiguous: str
    agrees: bool
    error: float
    fd_error: float
    modes: tuple

    @property
    def passed(self) -> bool:
        return bool(self.ambiguous) or self.agrees


def random_state(problem, rng: np.random.Generator, xs: np.ndarray, us: np.ndarray):
    """(x, u): a node of the rollout xs (N+1, nx) / us (N, nu), every tangent coordinate perturbed by
    sigma in {0, 1e-4, 1e-3, 1e-2} (drawn) and, one time in three on a problem with contacts, the base pushed
    up to 2 cm into the ground; the control perturbed by {0, 0.3, 1} x the problem's eps0."""
    dyn = problem.dynamics
    t = int(rng.integers(problem.horizon))
    sigma = float(rng.choice([0.0, 1e-4, 1e-3, 1e-2]))
    x = dyn.state.integrate(xs[t], sigma * rng.standard_normal(dyn.ndx))
    if getattr(dyn, "contacts", None) and rng.random() < 1 / 3:
        x = x.copy()
        x[_height_index(dyn)] -= 0.02 * rng.random()
    u = us[t] + float(rng.choice([0.0, 0.3, 1.0])) * problem.defaults.schedule.eps0 * rng.standard_normal(problem.nu)
    return x, u


def _height_index(dyn) -> int:
    """The configuration index of the base height: z of a free flyer, else the first (vertical) joint."""
    joint = dyn.model.joints[1]
    return joint.idx_q + 2 if joint.shortname() == "JointModelFreeFlyer" else joint.idx_q


def random_rollout(problem, rng: np.random.Generator):
    """(xs, us): the true rollout of the initial guess plus eps0 noise, clipped to the control bounds."""
    eps0 = problem.defaults.schedule.eps0
    us = problem.initial_controls() + eps0 * rng.standard_normal((problem.horizon, problem.nu))
    if problem.u_lower is not None or problem.u_upper is not None:
        us = np.clip(us, problem.u_lower, problem.u_upper)
    return problem.rollout(us), us


def check_jacobians(dynamics, x: np.ndarray, u: np.ndarray, h: float = 1e-6) -> JacobianCheck:
    """Compare linearize(x, u) with central differences of step (see the module docstring)."""
    modes: tuple = ()
    if hasattr(dynamics, "mode_report"):
        report = dynamics.mode_report(x, u)
        modes = tuple(m for _, m, _ in report)
        if not dynamics.solution(x, u).polished:
            return JacobianCheck("the step kept the solver's impulses", False, np.nan, np.nan, modes)
        if report and min(m for _, _, m in report) < 10 * h:
            return JacobianCheck("a mode boundary within 10 h", False, np.nan, np.nan, modes)
    _, fx, fu = dynamics.linearize(x, u)
    J = np.hstack([fx, fu])
    D1 = np.hstack(finite_difference_jacobians(dynamics, x, u, h=h))
    D2 = np.hstack(finite_difference_jacobians(dynamics, x, u, h=h / 2))
    scale = max(1.0, float(np.abs(J).max()))
    fd_error = np.abs(D1 - D2)
    if fd_error.max() > 1e-3 * scale:
        return JacobianCheck("central differences not converged", False, np.nan, np.nan, modes)
    agrees = bool(np.all(np.abs(J - D2) <= fd_error + 1e-8 * scale))
    return JacobianCheck("", agrees, float(np.abs(J - D2).max()) / scale, float(fd_error.max()) / scale, modes)
