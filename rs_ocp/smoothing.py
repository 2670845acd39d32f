"""Randomized smoothing of dynamics on the control: f_eps(x, u) = E[f(x, u + eps Z)], Z ~ N(0, I).

Monte-Carlo estimates with M samples z (M, nu) held fixed by the caller (common random numbers):
- value:        f_eps(x, u) ~ mean_i f(x, u + eps z_i)             (a tangent-space mean on manifolds)
- first-order:  d f_eps / du ~ mean_i Fu(x, u + eps z_i)            (eq. MC_first_order of the paper)
- zero-order:   d f_eps / du ~ mean_i (f(x, u + eps z_i) - f(x, u)) z_i^T / eps
                (eq. MC_RS, variance-reduced, with grad log mu(z) = -z for the Gaussian)
d f_eps / dx is always the first-order estimate mean_i Fx(x, u + eps z_i): the noise is on u only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import positive_int
from .dynamics.base import Dynamics

ESTIMATORS = ("first-order", "zero-order")


@dataclass(frozen=True)
class SmoothedEstimate:
    """Monte-Carlo estimate at one node. Shapes: x_next (nx,), fx (ndx, ndx), fu (ndx, nu),
    stderr (ndx,) the standard error of x_next per tangent direction (NaN for M = 1),
    fu_stderr (ndx, nu) the standard error of fu, samples_next (M, nx) the per-sample next states."""

    x_next: np.ndarray
    fx: np.ndarray | None
    fu: np.ndarray | None
    stderr: np.ndarray
    fu_stderr: np.ndarray | None
    samples_next: np.ndarray


def _standard_error(values: np.ndarray) -> np.ndarray:
    m = values.shape[0]
    if m < 2:
        return np.full(values.shape[1:], np.nan)
    return values.std(axis=0, ddof=1) / np.sqrt(m)


@dataclass(frozen=True)
class Smoothing:
    """How to smooth: the number of samples M per node and the gradient estimator.

    Parameters
    ----------
    samples : M >= 1, Monte-Carlo samples per node.
    estimator : "first-order" (mean of sample Jacobians) or "zero-order" (variance-reduced, eq. MC_RS).
    """

    samples: int = 4
    estimator: str = "first-order"

    def __post_init__(self):
        positive_int("samples", self.samples)
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")

    def draw(self, rng: np.random.Generator, horizon: int, nu: int) -> np.ndarray:
        """Standard normal samples (horizon, M, nu) from ``rng``."""
        return rng.standard_normal((horizon, self.samples, nu))

    def sub_problem_samples(self, seed: int | None, level: int, horizon: int, nu: int, eps: float) -> np.ndarray:
        """The frozen samples (horizon, M, nu) of sub-problem ``level``, from default_rng((seed, level)), so
        every backend that freezes samples per sub-problem sees the same ones; zeros (M = 1) when eps = 0."""
        if eps == 0.0:
            return np.zeros((horizon, 1, nu))
        return self.draw(np.random.default_rng(None if seed is None else (seed, level)), horizon, nu)

    def evaluations(self, derivatives: bool, eps: float) -> tuple[int, int]:
        """(dynamics evaluations, Jacobian evaluations) for one node (one of each when eps = 0)."""
        if eps == 0.0:
            return 1, int(derivatives)
        if not derivatives:
            return self.samples, 0
        return self.samples + (self.estimator == "zero-order"), self.samples

    def step(self, dynamics: Dynamics, x: np.ndarray, u: np.ndarray, eps: float, z: np.ndarray) -> np.ndarray:
        """Smoothed next state (nx,) with noise eps and samples z (M, nu); the true step when eps = 0."""
        if eps == 0.0:
            return dynamics.step(x, u)
        return dynamics.state.mean(dynamics.step_batch(x, u + eps * z))

    def linearize(self, dynamics: Dynamics, x, u, eps: float, z: np.ndarray):
        """(x_next (nx,), fx (ndx, ndx), fu (ndx, nu)) of the smoothed dynamics (the solvers' hot path); the
        true linearization when eps = 0."""
        if eps == 0.0:
            return dynamics.linearize(x, u)
        xs, fxs, fus = dynamics.linearize_batch(x, u + eps * z)
        return dynamics.state.mean(xs), fxs.mean(axis=0), self._fu(dynamics, x, u, eps, z, xs, fus).mean(axis=0)

    def _fu(self, dynamics, x, u, eps, z, xs, fus) -> np.ndarray:
        """Per-sample terms (M, ndx, nu) whose mean is the estimate of d f_eps / du."""
        if self.estimator == "first-order" or eps == 0.0:
            return fus
        x_nominal = dynamics.step(x, u)
        diffs = np.array([dynamics.state.difference(x_nominal, xi) for xi in xs])
        return diffs[:, :, None] * z[:, None, :] / eps

    def estimate(self, dynamics: Dynamics, x, u, eps: float, z: np.ndarray, derivatives: bool = True
                 ) -> SmoothedEstimate:
        """The full estimate at (x, u), with standard errors and per-sample values."""
        us = u + eps * z
        if not derivatives:
            xs = dynamics.step_batch(x, us)
            fxs = fus = None
        else:
            xs, fxs, fus = dynamics.linearize_batch(x, us)
        x_next = dynamics.state.mean(xs)
        devs = np.array([dynamics.state.difference(x_next, xi) for xi in xs])
        stderr = _standard_error(devs)
        if not derivatives:
            return SmoothedEstimate(x_next, None, None, stderr, None, xs)
        fu_samples = self._fu(dynamics, x, u, eps, z, xs, fus)
        return SmoothedEstimate(x_next, fxs.mean(axis=0), fu_samples.mean(axis=0), stderr,
                                _standard_error(fu_samples), xs)
