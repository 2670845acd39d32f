"""The backend protocol, with the reference algorithms as its default implementation.

A backend is one implementation of the numerical work of a solve, on plain arrays, bound to one dynamics
object: point evaluation (``step``, ``linearize`` and their batched forms over the M controls of a node),
the smoothed estimates over given samples (``smoothed`` at K nodes, ``smoothed_rollout``), and DDP's passes
(``ddp_passes``: the cost derivatives along a trajectory, the backward pass and the line-search rollout).
This class is the reference: the smoothing estimators and DDP's passes written in numpy over the point
evaluation. A fast backend (rs_ocp.backends.compiled, rs_ocp.backends.casadi) overrides what it has and is
tested against these (tests/test_backend_conformance.py).

Shapes: x (nx,), u (nu,), tangent vectors (ndx,); K nodes: xs (K, nx), us (K, nu), samples z (K, M, nu)
(standard normal, the noise is eps z); Fx (ndx, ndx), Fu (ndx, nu) per node.
The estimates of one node with samples z (M, nu) (common random numbers):

- value:        mean_i f(x, u + eps z_i)             (a tangent-space mean on manifolds)
- first-order:  d/du ~ mean_i Fu(x, u + eps z_i);    d/dx ~ mean_i Fx(x, u + eps z_i) always
- zero-order:   d/du ~ mean_i (f(x, u + eps z_i) - f(x, u)) z_i^T / eps   (variance-reduced, eq. MC_RS)

With eps = 0 and one zero sample the same calls are the true dynamics.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from ..dynamics.step_data import ContactCounts
from .box_qp import box_qp, clamped_at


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

    def node(self, t: int) -> "Estimate":
        """Node t's estimate, with the node axis dropped."""
        return Estimate(*(None if v is None else v[t] for v in self._values()))

    def _values(self) -> tuple:
        return (self.x_next, self.fx, self.fu, self.x_stderr, self.fu_stderr, self.samples_next)


def stack(nodes: list[Estimate]) -> Estimate:
    """The estimates of single nodes (unbatched shapes) stacked along a node axis."""
    columns = zip(*(e._values() for e in nodes))
    return Estimate(*(None if values[0] is None else np.array(values) for values in columns))


def standard_error(values: np.ndarray) -> np.ndarray:
    """Standard error of the mean over axis 0 of values (M, ...); NaN for M < 2."""
    m = values.shape[0]
    if m < 2:
        return np.full(values.shape[1:], np.nan)
    return values.std(axis=0, ddof=1) / np.sqrt(m)


class Bounds(NamedTuple):
    """Control bounds as DDP keeps them: bounded (whether any), lower and upper (nu,) (+-inf where none)."""

    bounded: bool
    lower: np.ndarray
    upper: np.ndarray


@dataclass
class Policy:
    """The backward pass's policy u = u_bar + a k + K (x - x_bar): k (N, nu), K (N, nu, ndx); the predicted
    change of the cost is a dv1 + a^2 dv2; qu_inf = ||Q_u||_inf over the controls no bound holds; qu (N, nu)
    Q_u (zero where a bound holds the control), when asked for."""

    k: np.ndarray
    K: np.ndarray
    dv1: float
    dv2: float
    qu_inf: float
    qu: np.ndarray | None = None


class Backend:
    """The reference implementation of the protocol (see the module docstring) over a dynamics object's own
    Python evaluation (``Dynamics.reference_step`` and the others). ``name`` is what a Result records."""

    name = "reference"

    def __init__(self, dynamics):
        self.dynamics = dynamics
        self.state = dynamics.state
        self.nu = dynamics.nu

    # -- point evaluation -----------------------------------------------------------------------------------
    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x+ (nx,)."""
        return self.dynamics.reference_step(x, u)

    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x+ (nx,), Fx (ndx, ndx), Fu (ndx, nu))."""
        return self.dynamics.reference_linearize(x, u)

    def step_batch(self, x: np.ndarray, us: np.ndarray) -> np.ndarray:
        """Next states (M, nx) of one state and M controls us (M, nu)."""
        return self.dynamics.reference_step_batch(x, us)

    def linearize_batch(self, x: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(X+ (M, nx), Fx (M, ndx, ndx), Fu (M, ndx, nu)) of one state and M controls us (M, nu)."""
        return self.dynamics.reference_linearize_batch(x, us)

    def rollout(self, x0: np.ndarray, us: np.ndarray) -> np.ndarray:
        """States (N+1, nx) of the dynamics from x0 (nx,) under controls us (N, nu), one step after another."""
        xs = np.empty((len(us) + 1, len(x0)))
        xs[0] = x0
        for t, u in enumerate(us):
            xs[t + 1] = self.step(xs[t], u)
        return xs

    def refresh(self) -> None:
        """The dynamics' solver settings changed (NCPDynamics.configure_solver): take them up."""

    def copy_for(self, dynamics) -> "Backend":
        """A backend of this kind for ``dynamics`` (a copy of this one's), with this one's settings and no state
        shared with it (Problem.independent_copy)."""
        return type(self)(dynamics)

    # -- threads of the smoothed sample loop ----------------------------------------------------------------
    threads = 1
    can_thread = False   # whether set_threads takes more than one

    def set_threads(self, threads: int) -> None:
        """Run the smoothed sample loop (estimates, rollouts, line-search rollouts) on ``threads`` threads,
        the samples of a node split over them; the estimates are the same for any count. The reference runs
        one."""
        if threads != 1:
            raise ValueError(f"threads={threads}: the {self.name} backend runs the sample loop on one thread (the "
                             f"compiled backend runs more); give threads=1")

    # -- the contact step's inspection (NCPDynamics) ----------------------------------------------------------
    def solution(self, x: np.ndarray, u: np.ndarray):
        """The full StepSolution at (x, u) (impulses, velocities, modes, solver report)."""
        return self.dynamics.reference_solution(x, u)

    def mode_derivatives(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d lambda, d c) / d (dq, dv, u) at (x, u): (nc, ndx + nu) each."""
        return self.dynamics.reference_mode_derivatives(x, u)

    def contact_counts(self) -> ContactCounts | None:
        """Every contact solve of this backend so far, on every thread (the counts only grow: a solve's own
        are the difference of two readings); None for dynamics without a contact solve."""
        counts = getattr(self.dynamics, "reference_contact_counts", None)
        return None if counts is None else counts()

    # -- smoothing over given samples ------------------------------------------------------------------------
    def sample_estimate(self, x: np.ndarray, u: np.ndarray, z: np.ndarray, eps: float, zero_order: bool,
                        derivatives: bool, stderr: bool, keep_samples: bool = False) -> Estimate:
        """One node's estimate (unbatched shapes) from its samples z (M, nu), by the reference loop over
        the batched point evaluation; ``keep_samples``: with the per-sample next states (M, nx)."""
        state = self.state
        us = u + eps * z
        if derivatives:
            xs, fxs, fus = self.linearize_batch(x, us)
        else:
            xs, fxs, fus = self.step_batch(x, us), None, None
        x_next = state.mean(xs)
        x_stderr = standard_error(np.array([state.difference(x_next, xi) for xi in xs])) if stderr else None
        kept = xs if keep_samples else None
        if not derivatives:
            return Estimate(x_next, None, None, x_stderr, None, kept)
        if zero_order:
            nominal = self.step(x, u)
            diffs = np.array([state.difference(nominal, xi) for xi in xs])
            fus = diffs[:, :, None] * z[:, None, :] / eps
        return Estimate(x_next, fxs.mean(axis=0), fus.mean(axis=0), x_stderr,
                        standard_error(fus) if stderr else None, kept)

    def smoothed(self, xs: np.ndarray, us: np.ndarray, z: np.ndarray, eps: float, zero_order: bool,
                 derivatives: bool, stderr: bool) -> Estimate:
        """The estimates at K nodes xs (K, nx), us (K, nu) with samples z (K, M, nu)."""
        return stack([self.sample_estimate(x, u, zt, eps, zero_order, derivatives, stderr)
                      for x, u, zt in zip(xs, us, z)])

    def smoothed_rollout(self, x0: np.ndarray, us: np.ndarray, z: np.ndarray, eps: float, zero_order: bool,
                         derivatives: bool, stderr: bool) -> tuple[np.ndarray, Estimate]:
        """Roll us (N, nu) out from x0 on the smoothed dynamics: (xs (N+1, nx), the N nodes' estimates). A
        rollout that becomes non-finite stops there: the rest of xs and of the estimates is NaN."""
        n = len(us)
        xs = np.full((n + 1, len(x0)), np.nan)
        xs[0] = x0
        nodes = []
        for t in range(n):
            with np.errstate(over="ignore", invalid="ignore"):
                e = self.sample_estimate(xs[t], us[t], z[t], eps, zero_order, derivatives, stderr)
            nodes.append(e)
            if not np.all(np.isfinite(e.x_next)):
                break
            xs[t + 1] = e.x_next
        while len(nodes) < n:
            nodes.append(Estimate(*(None if v is None else np.full_like(v, np.nan) for v in nodes[0]._values())))
        return xs, stack(nodes)

    # -- DDP ---------------------------------------------------------------------------------------------------
    def ddp_passes(self, problem, bounds: Bounds) -> "DDPPasses":
        """DDP's passes for ``problem`` (whose dynamics this backend evaluates) under control ``bounds``."""
        return DDPPasses(problem, self, bounds)


BackwardKernel = Callable[..., "Policy | None"]


class DDPPasses:
    """DDP's passes on plain arrays (rs_ocp.solvers.ddp's equations), the reference implementation:
    ``cost_derivatives`` along a trajectory, the Gauss-Newton ``backward`` pass with the box QP of the bounds,
    and the line search's ``forward`` rollout of the policy on the smoothed dynamics. ``fast_backward``: a
    kernel with backward's signature (without keep_qu) that replaces the numpy pass (the compiled core's).
    ``kernels`` says what runs each pass, for the Result."""

    def __init__(self, problem, backend: Backend, bounds: Bounds, fast_backward: BackwardKernel | None = None,
                 kernels: dict | None = None):
        self.problem, self.backend, self.bounds, self.fast_backward = problem, backend, bounds, fast_backward
        self.kernels = kernels or {"costs": "reference", "backward": "reference", "line_search": "reference"}

    def cost_derivatives(self, xs: np.ndarray, us: np.ndarray):
        """The cost and its derivatives along xs (N+1, nx), us (N, nu) (a TrajectoryCostDerivatives)."""
        return self.problem.cost_derivatives(xs, us)

    def backward(self, fx: np.ndarray, fu: np.ndarray, c, reg: float, us: np.ndarray, keep_qu: bool = False
                 ) -> Policy | None:
        """Gauss-Newton backward pass on Fx (N, ndx, ndx), Fu (N, ndx, nu) and the cost derivatives c around
        the controls us (N, nu), Q_uu regularised by reg; None when Q_uu + reg I is not positive definite at
        some node. ``keep_qu``: also return Q_u (N, nu) (always by this numpy pass)."""
        if self.fast_backward is not None and not keep_qu:
            return self.fast_backward(fx, fu, c, reg, us, self.bounds)
        bounded, lower_bound, upper_bound = self.bounds
        n, nu = us.shape
        k, K = np.empty((n, nu)), np.empty((n, nu, fx.shape[1]))
        qus = np.zeros((n, nu)) if keep_qu else None
        vx, vxx = c.lx[n].copy(), c.lxx[n].copy()
        dv1 = dv2 = qu_inf = 0.0
        eye = reg * np.eye(nu)
        for t in range(n - 1, -1, -1):
            qx = c.lx[t] + fx[t].T @ vx
            qu = c.lu[t] + fu[t].T @ vx
            vxx_fx, vxx_fu = vxx @ fx[t], vxx @ fu[t]
            qxx = c.lxx[t] + fx[t].T @ vxx_fx
            qux = c.lux[t] + fu[t].T @ vxx_fx
            quu = c.luu[t] + fu[t].T @ vxx_fu
            try:
                np.linalg.cholesky(quu + eye)
            except np.linalg.LinAlgError:
                return None
            free = np.ones(nu, bool)
            if bounded:
                lower, upper = lower_bound - us[t], upper_bound - us[t]
                box = box_qp(quu + eye, qu, lower, upper)
                k[t], K[t] = box.x, 0.0
                if box.free.any():
                    K[t][box.free] = -np.linalg.solve(box.h_free, qux[box.free])
                free = ~clamped_at(np.zeros(nu), qu, lower, upper)
            else:
                sol = np.linalg.solve(quu + eye, np.column_stack([qu, qux]))
                k[t], K[t] = -sol[:, 0], -sol[:, 1:]
            if keep_qu:
                qus[t][free] = qu[free]
            quu_k = quu @ k[t]
            vx = qx + K[t].T @ (quu_k + qu) + qux.T @ k[t]
            vxx = qxx + K[t].T @ (quu @ K[t] + qux) + qux.T @ K[t]
            vxx = 0.5 * (vxx + vxx.T)
            dv1 += k[t] @ qu
            dv2 += 0.5 * k[t] @ quu_k
            if free.any():
                qu_inf = max(qu_inf, float(np.max(np.abs(qu[free]))))
        return Policy(k, K, float(dv1), float(dv2), qu_inf, qus)

    def forward(self, xs_ref: np.ndarray, us_ref: np.ndarray, policy: Policy, step: float, z: np.ndarray,
                eps: float) -> tuple[np.ndarray, np.ndarray, float, int]:
        """Roll u = u_ref + step k + K (x - x_ref) (clipped to the bounds) out from x0 on the smoothed dynamics
        with samples z (N, M, nu) at noise eps (the true dynamics when eps = 0): (xs (N+1, nx), us (N, nu),
        cost, the nodes stepped); the cost is inf once the rollout or the cost is not finite, where it stops."""
        p, backend = self.problem, self.backend
        bounded, lower, upper = self.bounds
        state = backend.state
        xs, us_new = np.empty_like(xs_ref), np.empty_like(us_ref)
        xs[0] = p.x0
        cost = 0.0
        for t in range(len(us_ref)):  # overflow on a diverging trial step is expected: it is rejected
            us_new[t] = us_ref[t] + step * policy.k[t] + policy.K[t] @ state.difference(xs_ref[t], xs[t])
            if bounded:
                us_new[t] = np.clip(us_new[t], lower, upper)
            cost += p.running_cost.at(t).value(xs[t], us_new[t])
            if eps == 0.0:
                xs[t + 1] = backend.step(xs[t], us_new[t])
            else:
                xs[t + 1] = backend.smoothed(xs[t][None], us_new[t][None], z[t:t + 1], eps, False, False,
                                             False).x_next[0]
            if not (np.isfinite(cost) and np.all(np.isfinite(xs[t + 1]))):
                return xs, us_new, float("inf"), t + 1
        cost += p.terminal_cost.value(xs[-1], None)
        return xs, us_new, float(cost) if np.isfinite(cost) else float("inf"), len(us_ref)

    def forward_beside_true(self, xs_ref: np.ndarray, us_ref: np.ndarray, policy: Policy, step: float,
                            z: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray, float, int, np.ndarray | None]:
        """``forward``, and the true rollout of its controls (N+1, nx) where the backend makes it beside the
        smoothed one, node by node on its threads (the compiled core with threads > 1), else None."""
        return (*self.forward(xs_ref, us_ref, policy, step, z, eps), None)

    def line_search_width(self, eps: float) -> int:
        """How many step lengths ``forward_steps`` rolls out at once at noise eps (1: one after the other)."""
        return 1

    def forward_steps(self, xs_ref: np.ndarray, us_ref: np.ndarray, policy: Policy, steps: tuple[float, ...],
                      z: np.ndarray, eps: float) -> list[tuple[np.ndarray, np.ndarray, float, int, np.ndarray | None]]:
        """``forward_beside_true`` for each step length of ``steps``, in their order (one after the other here;
        at once, one per thread, where ``line_search_width`` says so)."""
        return [self.forward_beside_true(xs_ref, us_ref, policy, a, z, eps) for a in steps]
