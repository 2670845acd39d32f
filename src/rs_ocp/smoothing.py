"""Randomized smoothing of dynamics on the control: f_eps(x, u) = E[f(x, u + eps Z)], Z ~ N(0, I).

``Smoothing`` says how (samples M, estimator); ``SmoothedDynamics`` is the smoothed dynamics of one
sub-problem, the only thing the solvers call: it binds the dynamics, the estimator, the noise eps and a sample
set Z (N, M, nu) (frozen for the sub-problem, or redrawn at every iteration), and counts the evaluations.
Monte-Carlo estimates with the M samples z (M, nu) of a node (common random numbers):

- value:        f_eps(x, u) ~ mean_i f(x, u + eps z_i)             (a tangent-space mean on manifolds)
- first-order:  d f_eps / du ~ mean_i Fu(x, u + eps z_i)            (eq. MC_first_order of the paper)
- zero-order:   d f_eps / du ~ mean_i (f(x, u + eps z_i) - f(x, u)) z_i^T / eps
                (eq. MC_RS, variance-reduced, with grad log mu(z) = -z for the Gaussian)

d f_eps / dx is always the first-order estimate mean_i Fx(x, u + eps z_i): the noise is on u only. With
eps = 0 the same interface is the true dynamics (M = 1, no averaging).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validation import positive_int
from .dynamics.base import Dynamics

ESTIMATORS = ("first-order", "zero-order")
RESAMPLING = ("iteration", "sub-problem")


@dataclass(frozen=True)
class Smoothing:
    """How to smooth: the number of samples M per node and the gradient estimator.

    Parameters
    ----------
    samples : M >= 1, Monte-Carlo samples per node; None (the default): the problem's for the backend
        (SolverDefaults.for_method(method).samples), filled in by ``solve``.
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


@dataclass
class Estimate:
    """Smoothed estimates at K nodes: x_next (K, nx), fx (K, ndx, ndx) and fu (K, ndx, nu) (None without
    derivatives), x_stderr (K, ndx) the standard error of x_next per tangent direction and fu_stderr
    (K, ndx, nu) that of fu (NaN for M = 1 or eps = 0; None unless asked for), samples_next (K, M, nx) the
    per-sample next states (None unless asked for)."""

    x_next: np.ndarray
    fx: np.ndarray | None = None
    fu: np.ndarray | None = None
    x_stderr: np.ndarray | None = None
    fu_stderr: np.ndarray | None = None
    samples_next: np.ndarray | None = None


def _standard_error(values: np.ndarray) -> np.ndarray:
    """Standard error of the mean over axis 0 of values (M, ...); NaN for M < 2."""
    m = values.shape[0]
    if m < 2:
        return np.full(values.shape[1:], np.nan)
    return values.std(axis=0, ddof=1) / np.sqrt(m)


class SmoothedDynamics:
    """The smoothed dynamics f_eps^Z of one sub-problem (see the module docstring).

    Parameters
    ----------
    dynamics : the true dynamics.
    smoothing : samples and estimator (ignored when eps = 0).
    eps : noise level >= 0 in the units of the controls; 0 is the true dynamics.
    samples : Z (N, M, nu), standard normal; None when eps = 0, or when an rng draws them.
    rng : when given, every ``next_iteration`` draws Z from it (the paper's RDDP: the first draw comes with the
        first iteration); else Z stays frozen.

    Shapes: per node x (nx,), u (nu,); per trajectory xs (N+1, nx) or (N, nx), us (N, nu). The counts
    ``dynamics_evals`` and ``jacobian_evals`` are per sample (M per node, + 1 for the zero-order nominal).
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
    def _count(self, nodes: int, derivatives: bool) -> None:
        if self.is_true:
            self.dynamics_evals += nodes
            self.jacobian_evals += nodes * derivatives
            return
        m = self.smoothing.samples
        zero_order = derivatives and self.smoothing.estimator == "zero-order"
        self.dynamics_evals += nodes * (m + zero_order)
        self.jacobian_evals += nodes * m * derivatives

    @property
    def _compiled(self):
        """The dynamics' compiled core (rs_ocp.dynamics.compiled), when it has one."""
        return getattr(self.dynamics, "_core", None)

    def _zero_order(self) -> bool:
        return self.smoothing.estimator == "zero-order"

    def _samples(self, nodes: slice) -> tuple[np.ndarray, int, float]:
        """(Z stacked (K * M, nu), M, eps) of the nodes for the compiled core; one zero sample when true."""
        if self.is_true:
            return np.zeros((nodes.stop - nodes.start, self.dynamics.nu)), 1, 0.0
        z = self.samples[nodes]
        return z.reshape(-1, z.shape[-1]), z.shape[1], self.eps

    def _unstack(self, values, nodes: int, derivatives: bool, stderr: bool) -> Estimate:
        x_next, fx, fu, x_stderr, fu_stderr = values
        ndx, nu = self.dynamics.ndx, self.dynamics.nu
        if not derivatives:
            fx = fu = fu_stderr = None
        else:
            fx, fu = fx.reshape(nodes, ndx, ndx), fu.reshape(nodes, ndx, nu)
            fu_stderr = fu_stderr.reshape(nodes, ndx, nu) if stderr else None
        return Estimate(x_next, fx, fu, x_stderr if stderr else None, fu_stderr)

    def step(self, t: int, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The smoothed next state (nx,) at node t."""
        self._count(1, False)
        if self.is_true:
            return self.dynamics.step(x, u)
        if self._compiled is not None:
            z, _, eps = self._samples(slice(t, t + 1))
            return self._compiled.smoothed_node(x, u, z, eps, False, False, False)[0][0]
        return self.dynamics.state.mean(self.dynamics.step_batch(x, u + self.eps * self.samples[t]))

    def linearize(self, t: int, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_next (nx,), fx (ndx, ndx), fu (ndx, nu)) of the smoothed dynamics at node t."""
        e = self._estimate(t, x, u, derivatives=True, stderr=False)
        return e.x_next, e.fx, e.fu

    def estimate(self, t: int, x: np.ndarray, u: np.ndarray, derivatives: bool = True) -> Estimate:
        """The full estimate at node t, with standard errors and the per-sample next states (K = 1 rows)."""
        e = self._estimate(t, x, u, derivatives, stderr=True, keep_samples=True)
        return Estimate(*(None if v is None else v[None] for v in (e.x_next, e.fx, e.fu, e.x_stderr,
                                                                 e.fu_stderr, e.samples_next)))

    def _estimate(self, t, x, u, derivatives: bool, stderr: bool, keep_samples: bool = False) -> Estimate:
        """One node's estimate (unbatched shapes), by the reference loop over samples (or by the compiled core,
        unless the per-sample next states are asked for)."""
        self._count(1, derivatives)
        if self._compiled is not None and not keep_samples and not self.is_true:
            z, m, eps = self._samples(slice(t, t + 1))
            e = self._unstack(self._compiled.smoothed_node(x, u, z, eps, self._zero_order(), derivatives, stderr),
                              1, derivatives, stderr)
            return Estimate(*(None if v is None else v[0] for v in (e.x_next, e.fx, e.fu, e.x_stderr, e.fu_stderr)))
        dyn, state = self.dynamics, self.dynamics.state
        if self.is_true:
            if derivatives:
                x_next, fx, fu = dyn.linearize(x, u)
            else:
                x_next, fx, fu = dyn.step(x, u), None, None
            nan = np.full(state.ndx, np.nan)
            return Estimate(x_next, fx, fu, nan if stderr else None,
                            np.full((state.ndx, dyn.nu), np.nan) if stderr and derivatives else None,
                            x_next[None] if keep_samples else None)
        z = self.samples[t]
        us = u + self.eps * z
        if derivatives:
            xs, fxs, fus = dyn.linearize_batch(x, us)
        else:
            xs, fxs, fus = dyn.step_batch(x, us), None, None
        x_next = state.mean(xs)
        x_stderr = None
        if stderr:
            x_stderr = _standard_error(np.array([state.difference(x_next, xi) for xi in xs]))
        if not derivatives:
            return Estimate(x_next, None, None, x_stderr, None, xs if keep_samples else None)
        if self.smoothing.estimator == "zero-order":
            nominal = dyn.step(x, u)
            diffs = np.array([state.difference(nominal, xi) for xi in xs])
            fus = diffs[:, :, None] * z[:, None, :] / self.eps
        return Estimate(x_next, fxs.mean(axis=0), fus.mean(axis=0), x_stderr,
                        _standard_error(fus) if stderr else None, xs if keep_samples else None)

    def evaluate(self, xs: np.ndarray, us: np.ndarray, derivatives: bool = True, stderr: bool = False
                 ) -> Estimate:
        """The estimates at all N nodes from the given states xs (N, nx) and controls us (N, nu) (the
        multiple-shooting defects and their Jacobian)."""
        if self._compiled is not None:
            self._count(len(us), derivatives)
            z, m, eps = self._samples(slice(0, len(us)))
            return self._unstack(self._compiled.smoothed_evaluate(xs, us, z, m, eps, self._zero_order(),
                                                                  derivatives, stderr), len(us), derivatives, stderr)
        nodes = [self._estimate(t, xs[t], us[t], derivatives, stderr) for t in range(len(us))]
        return _stack(nodes, derivatives, stderr)

    def rollout(self, x0: np.ndarray, us: np.ndarray, derivatives: bool = True, stderr: bool = False
                ) -> tuple[np.ndarray, Estimate]:
        """Roll the controls us (N, nu) out from x0 on the smoothed dynamics: (xs (N+1, nx), the estimates at
        the N nodes visited). A rollout that becomes non-finite stops there: the rest of xs is NaN and the
        estimates of the nodes not reached are NaN."""
        n = len(us)
        if self._compiled is not None:
            self._count(n, derivatives)
            z, m, eps = self._samples(slice(0, n))
            xs, values = self._compiled.smoothed_rollout(x0, us, z, m, eps, self._zero_order(), derivatives, stderr)
            return xs, self._unstack(values, n, derivatives, stderr)
        xs = np.full((n + 1, len(x0)), np.nan)
        xs[0] = x0
        nodes = []
        for t in range(n):
            with np.errstate(over="ignore", invalid="ignore"):
                e = self._estimate(t, xs[t], us[t], derivatives, stderr)
            nodes.append(e)
            if not np.all(np.isfinite(e.x_next)):
                break
            xs[t + 1] = e.x_next
        while len(nodes) < n:
            nodes.append(_nan_like(nodes[0]))
        return xs, _stack(nodes, derivatives, stderr)


def _stack(nodes: list[Estimate], derivatives: bool, stderr: bool) -> Estimate:
    def stacked(name):
        values = [getattr(e, name) for e in nodes]
        return None if values[0] is None else np.array(values)

    return Estimate(stacked("x_next"), stacked("fx"), stacked("fu"), stacked("x_stderr"), stacked("fu_stderr"))


def _nan_like(e: Estimate) -> Estimate:
    return Estimate(*(None if v is None else np.full_like(v, np.nan) for v in (e.x_next, e.fx, e.fu, e.x_stderr,
                                                                            e.fu_stderr)))
