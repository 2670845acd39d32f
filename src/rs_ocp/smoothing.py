"""Randomized smoothing of dynamics on the control: f_eps(x, u) = E[f(x, u + eps Z)], Z ~ N(0, I).

``Smoothing`` says how (samples M, estimator); ``SmoothedDynamics`` is the smoothed dynamics of one
sub-problem, what the solvers call: it owns the noise eps, the sample set Z (N, M, nu) (frozen for the
sub-problem, or redrawn at every iteration) and the evaluation counts, and hands the arrays to the dynamics'
backend (rs_ocp.backends), which computes the Monte-Carlo estimates with the M samples z (M, nu) of a node
(common random numbers):

- value:        f_eps(x, u) ~ mean_i f(x, u + eps z_i)             (a tangent-space mean on manifolds)
- first-order:  d f_eps / du ~ mean_i Fu(x, u + eps z_i)            (eq. MC_first_order of the paper)
- zero-order:   d f_eps / du ~ mean_i (f(x, u + eps z_i) - f(x, u)) z_i^T / eps
                (eq. MC_RS, variance-reduced, with grad log mu(z) = -z for the Gaussian)

d f_eps / dx is always the first-order estimate mean_i Fx(x, u + eps z_i): the noise is on u only. With
eps = 0 the same interface is the true dynamics (one zero sample, no averaging).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validation import positive_int
from .backends.base import Estimate
from .dynamics.base import Dynamics

ESTIMATORS = ("first-order", "zero-order")
RESAMPLING = ("iteration", "sub-problem")


@dataclass(frozen=True)
class Smoothing:
    """How to smooth: the number of samples M per node and the gradient estimator.

    Parameters
    ----------
    samples : M >= 1, Monte-Carlo samples per node; None (the default): the problem's for the backend
        (``problem.defaults.for_method(method).samples``), filled in by ``solve``.
    estimator : "first-order" (mean of sample Jacobians) or "zero-order" (variance-reduced, eq. MC_RS).
    max_samples : None (the default): M is fixed. An integer > samples: a variance-driven sample count (DDP
        backend): M starts at ``samples``, doubles (up to max_samples) while the Monte-Carlo noise floor of
        ||Q_u|| is above the sub-problem's precision, halves (down to samples) when far below it, and each
        sub-problem starts with the M the last one ended with (see rs_ocp.solvers.ddp).
    """

    samples: int | None = None
    estimator: str = "first-order"
    max_samples: int | None = None

    def __post_init__(self):
        if self.samples is not None:
            positive_int("samples", self.samples)
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.max_samples is not None:
            positive_int("max_samples", self.max_samples, minimum=2)
            if self.samples is not None and self.max_samples <= self.samples:
                raise ValueError(f"max_samples must be > samples (or None for a fixed M), got max_samples="
                                 f"{self.max_samples} and samples={self.samples}")

    @property
    def variance_driven(self) -> bool:
        """Whether M is variance-driven (max_samples given)."""
        return self.max_samples is not None

    def draw(self, rng: np.random.Generator, horizon: int, nu: int) -> np.ndarray:
        """Standard normal samples (horizon, M, nu) from ``rng``."""
        return rng.standard_normal((horizon, self.samples, nu))

    def sub_problem_samples(self, seed: int | None, level: int, horizon: int, nu: int) -> np.ndarray:
        """The frozen samples (horizon, M, nu) of sub-problem ``level``, from default_rng((seed, level)), so
        that every backend that freezes samples per sub-problem sees the same ones."""
        return self.draw(np.random.default_rng(None if seed is None else (seed, level)), horizon, nu)


class SmoothedDynamics:
    """The smoothed dynamics f_eps^Z of one sub-problem (see the module docstring).

    Shapes: per node x (nx,), u (nu,); per trajectory xs (N+1, nx) or (N, nx), us (N, nu). The counts
    ``dynamics_evals`` and ``jacobian_evals`` are per sample (M per node, + 1 for the zero-order nominal).

    Parameters
    ----------
    dynamics : the true dynamics.
    smoothing : samples and estimator (ignored when eps = 0).
    eps : noise level >= 0 in the units of the controls; 0 is the true dynamics.
    samples : Z (N, M, nu), standard normal; None when eps = 0, or when an rng draws them.
    rng : when given, every ``next_iteration`` draws Z from it (the paper's RDDP: the first draw comes with the
        first iteration); else Z stays frozen.
    """

    def __init__(self, dynamics: Dynamics, smoothing: Smoothing, eps: float, samples: np.ndarray | None,
                 rng: np.random.Generator | None = None):
        self.dynamics, self.smoothing, self.eps = dynamics, smoothing, float(eps)
        if self.eps < 0 or not np.isfinite(self.eps):
            raise ValueError(f"eps must be finite and >= 0, got {eps}")
        if smoothing.samples is None:
            raise ValueError("smoothing.samples is None: give M (solve fills in the problem's default)")
        if self.eps > 0 and samples is None and rng is None:
            raise ValueError("samples (or an rng to draw them from) are needed when eps > 0")
        self.samples = samples
        self.rng = rng if self.eps > 0 else None
        self.horizon = None if samples is None else samples.shape[0]
        self.extra_rng: np.random.Generator | None = None
        self.dynamics_evals = 0
        self.jacobian_evals = 0

    # -- construction ---------------------------------------------------------------------------------------
    @classmethod
    def true(cls, dynamics: Dynamics) -> "SmoothedDynamics":
        """The unsmoothed dynamics through the same interface."""
        return cls(dynamics, Smoothing(1), 0.0, None)

    @classmethod
    def for_sub_problem(cls, dynamics: Dynamics, smoothing: Smoothing, eps: float, horizon: int,
                        seed: int | None, level: int, rng: np.random.Generator | None = None
                        ) -> "SmoothedDynamics":
        """Sub-problem ``level`` at noise eps: its frozen samples from default_rng((seed, level)) (more, when
        ``resize`` grows M, from default_rng((seed, level, 1))), or, with ``rng``, samples drawn from it and
        redrawn at every iteration; the true dynamics when eps = 0."""
        if eps == 0.0:
            return cls.true(dynamics)
        if rng is not None:
            model = cls(dynamics, smoothing, eps, None, rng)
            model.horizon = horizon
            return model
        model = cls(dynamics, smoothing, eps, smoothing.sub_problem_samples(seed, level, horizon, dynamics.nu))
        model.extra_rng = np.random.default_rng(None if seed is None else (seed, level, 1))   # resize's samples
        return model

    @property
    def is_true(self) -> bool:
        """Whether these are the true dynamics (eps = 0)."""
        return self.eps == 0.0

    @property
    def resamples(self) -> bool:
        """Whether ``next_iteration`` draws new samples."""
        return self.rng is not None

    def next_iteration(self) -> None:
        """A solver's new iteration: draw new samples if this layer resamples, else nothing."""
        if self.rng is not None:
            self.samples = self.smoothing.draw(self.rng, self.horizon, self.dynamics.nu)

    def halves(self) -> tuple["SmoothedDynamics", "SmoothedDynamics"] | None:
        """Two layers on disjoint halves of the current samples (the first M // 2 and the rest), frozen, for
        an estimate of the Monte-Carlo noise by independent replicas; None for the true dynamics or M < 2. Their
        evaluations are added to this layer's counts by ``absorb_counts``."""
        if self.is_true or self.samples is None or self.samples.shape[1] < 2:
            return None
        m = self.samples.shape[1] // 2
        return tuple(SmoothedDynamics(self.dynamics, Smoothing(z.shape[1], self.smoothing.estimator), self.eps, z)
                     for z in (self.samples[:, :m], self.samples[:, m:]))

    def absorb_counts(self, *layers: "SmoothedDynamics") -> None:
        """Add the evaluations of other layers (halves) to this one's counts."""
        for layer in layers:
            self.dynamics_evals += layer.dynamics_evals
            self.jacobian_evals += layer.jacobian_evals

    def resize(self, samples: int) -> None:
        """Use M = ``samples`` from now on (the layer's Smoothing becomes a fixed one): a resampling layer draws
        that many at its next iteration; a frozen one keeps its first samples and draws the others from
        ``extra_rng`` (set by for_sub_problem)."""
        positive_int("samples", samples)
        if self.is_true or samples == self.smoothing.samples:
            return
        old = self.smoothing.samples
        self.smoothing = Smoothing(samples, self.smoothing.estimator)
        if self.rng is None:
            if samples < old:
                self.samples = self.samples[:, :samples]
            elif self.extra_rng is None:
                raise ValueError("a frozen layer without extra_rng cannot grow its samples")
            else:
                extra = self.extra_rng.standard_normal((self.horizon, samples - old, self.dynamics.nu))
                self.samples = np.concatenate([self.samples, extra], axis=1)

    @property
    def state(self):
        return self.dynamics.state

    # -- evaluation -----------------------------------------------------------------------------------------
    @property
    def backend(self):
        """The dynamics' backend, which computes every estimate."""
        return self.dynamics.backend

    def count(self, nodes: int, derivatives: bool) -> None:
        """Count the evaluations of ``nodes`` nodes (M samples each, + 1 for the zero-order nominal)."""
        if self.is_true:
            self.dynamics_evals += nodes
            self.jacobian_evals += nodes * derivatives
            return
        m = self.smoothing.samples
        zero_order = derivatives and self.zero_order
        self.dynamics_evals += nodes * (m + zero_order)
        self.jacobian_evals += nodes * m * derivatives

    @property
    def zero_order(self) -> bool:
        """Whether d f_eps / du is the zero-order estimate (never for the true dynamics)."""
        return self.smoothing.estimator == "zero-order" and not self.is_true

    def node_samples(self, nodes: slice) -> tuple[np.ndarray, float]:
        """(Z (K, M, nu), eps) of the nodes as the backends take them: one zero sample when true."""
        if self.is_true:
            return np.zeros((nodes.stop - nodes.start, 1, self.dynamics.nu)), 0.0
        return self.samples[nodes], self.eps

    def step(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The smoothed next state (nx,) at node t."""
        self.count(1, False)
        if self.is_true:
            return self.backend.step(x, u)
        z, eps = self.node_samples(slice(t, t + 1))
        return self.backend.smoothed(x[None], u[None], z, eps, False, False, False).x_next[0]

    def linearize(self, t: int, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_next (nx,), fx (ndx, ndx), fu (ndx, nu)) of the smoothed dynamics at node t."""
        self.count(1, True)
        if self.is_true:
            return self.backend.linearize(x, u)
        z, eps = self.node_samples(slice(t, t + 1))
        e = self.backend.smoothed(x[None], u[None], z, eps, self.zero_order, True, False)
        return e.x_next[0], e.fx[0], e.fu[0]

    def estimate(self, t: int, x: np.ndarray, u: np.ndarray, derivatives: bool = True) -> Estimate:
        """The full estimate at node t, with standard errors and the per-sample next states (K = 1 rows)."""
        self.count(1, derivatives)
        z, eps = self.node_samples(slice(t, t + 1))
        e = self.backend.sample_estimate(x, u, z[0], eps, self.zero_order, derivatives, True, keep_samples=True)
        return Estimate(*(None if v is None else v[None] for v in e._values()))

    def evaluate(self, xs: np.ndarray, us: np.ndarray, derivatives: bool = True, stderr: bool = False
                 ) -> Estimate:
        """The estimates at all N nodes from the given states xs (N, nx) and controls us (N, nu) (the
        multiple-shooting defects and their Jacobian)."""
        self.count(len(us), derivatives)
        z, eps = self.node_samples(slice(0, len(us)))
        return self.backend.smoothed(xs, us, z, eps, self.zero_order, derivatives, stderr)

    def rollout(self, x0: np.ndarray, us: np.ndarray, derivatives: bool = True, stderr: bool = False
                ) -> tuple[np.ndarray, Estimate]:
        """Roll the controls us (N, nu) out from x0 on the smoothed dynamics: (xs (N+1, nx), the estimates at
        the N nodes visited). A rollout that becomes non-finite stops there: the rest of xs is NaN and the
        estimates of the nodes not reached are NaN."""
        self.count(len(us), derivatives)
        z, eps = self.node_samples(slice(0, len(us)))
        return self.backend.smoothed_rollout(x0, us, z, eps, self.zero_order, derivatives, stderr)
