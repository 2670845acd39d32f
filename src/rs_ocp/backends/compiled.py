"""The compiled backend: the C++ core (rs_ocp._core, against Pinocchio's C++ API, built by ``pip install .``).

It follows the reference (rs_ocp.backends.base and the dynamics' own Python step) line for line
(src/core/) for NCPDynamics and PinocchioDynamics: the step and its Jacobians, the smoothing sample loop, and
DDP's passes; the cost derivatives and the line-search rollout run compiled when every cost of the problem
has typed terms (Cost.compiled_terms), else in Python around the compiled step. NCPDynamics with
solver="admm" is not offered: the core's iterative solver is Pinocchio's PGS (its ADMM only where the polish
finds no exact modes from PGS's impulses, as in the reference).
"""

from __future__ import annotations

import numpy as np

from ..costs import ControlTerm, FrameTerm, StateTerm
from ..dynamics.modes import Mode
from ..dynamics.step_data import ContactCounts, Selection, StepSolution
from .base import Backend, Bounds, DDPPasses, Estimate, Policy

try:
    from .. import _core
except ImportError as exc:   # a source checkout without a build, or a failed build
    _core = None
    IMPORT_ERROR = str(exc)
else:
    IMPORT_ERROR = ""

MODES = list(Mode)   # the core's enum Mode (src/core/constraints.hpp) numbers them in this order


def available() -> bool:
    """Whether the compiled core could be imported."""
    return _core is not None


def unsupported(dynamics) -> str:
    """Why the compiled backend cannot run ``dynamics`` ("" when it can)."""
    if _core is None:
        return f"the compiled core is not built ({IMPORT_ERROR}); reinstall with `pip install .`"
    if getattr(dynamics, "solver_name", "pgs") != "pgs":
        return (f"solver={dynamics.solver_name!r}: the compiled core solves the contact problem with PGS only; "
                f"give solver='pgs' or backend='reference'")
    return ""


def backward_kernel(fx, fu, c, reg: float, us: np.ndarray, bounds: Bounds) -> Policy | None:
    """DDPPasses.backward (without Q_u) in the core (ddp_backward): arrays only, so it serves any dynamics."""
    n, ndx, nu = fx.shape[0], fx.shape[1], us.shape[1]
    ok, k, K, dv1, dv2, qu_inf = _core.ddp_backward(
        fx.reshape(n * ndx, ndx), fu.reshape(n * ndx, nu), c.lx, c.lu, c.lxx.reshape(-1, ndx),
        c.luu.reshape(-1, nu), c.lux.reshape(-1, ndx), reg, us, *bounds)
    return Policy(k, K.reshape(n, nu, ndx), dv1, dv2, qu_inf) if ok else None


class CompiledBackend(Backend):
    """The protocol on rs_ocp._core.Step, the compiled twin of the dynamics (same model, actuation,
    constraint pieces and solver settings); ``core`` is that Step."""

    name = "compiled"

    def __init__(self, dynamics):
        super().__init__(dynamics)
        reason = unsupported(dynamics)
        if reason:
            raise ValueError(f"backend='compiled': {reason}")
        self.core = _make_step(dynamics)

    def step(self, x, u):
        return self.core.step(x, u)

    def linearize(self, x, u):
        return self.core.linearize(x, u)

    def step_batch(self, x, us):
        return self.core.step_batch(x, us)

    def linearize_batch(self, x, us):
        xs, fxs, fus = self.core.linearize_batch(x, us)
        ndx = self.state.ndx
        return xs, fxs.reshape(len(us), ndx, ndx), fus.reshape(len(us), ndx, self.nu)

    def rollout(self, x0, us):
        """One call of the core: its smoothed rollout with one noise-free sample (eps = 0), the same steps as
        ``step`` (a state that is not finite makes the rest of xs NaN)."""
        us = np.asarray(us, dtype=float)
        if us.ndim != 2 or us.shape[1] != self.nu:
            raise ValueError(f"us must have shape (N, {self.nu}), got {us.shape}")
        xs, _ = self.core.smoothed_rollout(x0, us, np.zeros_like(us), 1, 0.0, False, False, False)
        return xs

    def refresh(self):
        d = self.dynamics
        if self.core.threads > 1 and d.warm_start == "previous":
            self.core.set_threads(1)
        self.core.configure_solver(d.tol, d.max_iter, d.warm_start == "previous", d.verify_every)
        self.core.admm_polish = d.admm_polish

    def copy_for(self, dynamics) -> "CompiledBackend":
        twin = super().copy_for(dynamics)
        twin.core.reuse_traces = self.core.reuse_traces
        return twin

    @property
    def threads(self) -> int:
        return self.core.threads

    @property
    def can_thread(self) -> bool:
        return getattr(self.dynamics, "warm_start", "zero") != "previous"

    def set_threads(self, threads: int) -> None:
        if threads > 1 and not self.can_thread:
            raise ValueError(f"threads={threads}: warm_start='previous' starts each sample's contact solve from the "
                             f"one before, so a node's samples cannot be split over threads; give threads=1 or "
                             f"warm_start='zero'")
        if threads != self.core.threads:
            self.core.set_threads(threads)

    def solution(self, x, u):
        x_next, v_next, lam, c, converged, iterations, modes, polished, fallback, sel = self.core.solution(x, u)
        selection = Selection(np.array(sel[0], int), sel[1], sel[2], sel[3], sel[4]) if polished else None
        return StepSolution(x_next, v_next, lam, c, converged, iterations, self._piece_modes(modes), polished,
                            fallback, selection)

    def contact_counts(self) -> ContactCounts | None:
        return ContactCounts(*self.core.contact_counts()) if self.core.nc else None

    def _piece_modes(self, flat: list[int]) -> list[list[str]]:
        out, k = [], 0
        for piece in self.dynamics.pieces:
            out.append([MODES[m] for m in flat[k:k + piece.units]])
            k += piece.units
        return out

    def mode_derivatives(self, x, u):
        _, _, dlam, dc = self.core.derivatives(x, u)
        return dlam, dc

    def smoothed(self, xs, us, z, eps, zero_order, derivatives, stderr):
        k, m = z.shape[:2]
        values = self.core.smoothed_evaluate(xs, us, z.reshape(k * m, -1), m, eps, zero_order, derivatives, stderr)
        return self._unstack(values, k, derivatives, stderr)

    def smoothed_rollout(self, x0, us, z, eps, zero_order, derivatives, stderr):
        n, m = z.shape[:2]
        xs, values = self.core.smoothed_rollout(x0, us, z.reshape(n * m, -1), m, eps, zero_order, derivatives,
                                                stderr)
        return xs, self._unstack(values, n, derivatives, stderr)

    def _unstack(self, values, nodes: int, derivatives: bool, stderr: bool) -> Estimate:
        x_next, fx, fu, x_stderr, fu_stderr = values
        ndx, nu = self.state.ndx, self.nu
        if not derivatives:
            return Estimate(x_next, None, None, x_stderr if stderr else None)
        return Estimate(x_next, fx.reshape(nodes, ndx, ndx), fu.reshape(nodes, ndx, nu),
                        x_stderr if stderr else None, fu_stderr.reshape(nodes, ndx, nu) if stderr else None)

    def ddp_passes(self, problem, bounds):
        terms = [problem.running_cost.compiled_terms(), problem.terminal_cost.compiled_terms()]
        if any(t is None for t in terms):   # a user's own cost: evaluated in Python around the compiled step
            return DDPPasses(problem, self, bounds, backward_kernel,
                             {"costs": "reference", "backward": "compiled", "line_search": "reference"})
        return CompiledPasses(problem, self, bounds, *_cost_models(terms, problem))


class CompiledPasses(DDPPasses):
    """Every DDP pass in the core (src/core/ddp.cpp): the costs as rs_ocp._core.CostModel twins."""

    def __init__(self, problem, backend: CompiledBackend, bounds: Bounds, running, terminal):
        super().__init__(problem, backend, bounds, backward_kernel,
                         {"costs": "compiled", "backward": "compiled", "line_search": "compiled"})
        self.running, self.terminal = running, terminal

    def cost_derivatives(self, xs, us):
        from ..problem import TrajectoryCostDerivatives

        n, (ndx, nu) = len(us), (self.backend.state.ndx, self.backend.nu)
        cost, lx, lu, lxx, luu, lux = _core.trajectory_costs(self.running, self.terminal, xs, us)
        return TrajectoryCostDerivatives(cost, lx, lu, lxx.reshape(n + 1, ndx, ndx), luu.reshape(n, nu, nu),
                                         lux.reshape(n, nu, ndx))

    def forward(self, xs_ref, us_ref, policy, step, z, eps):
        return self._forward(xs_ref, us_ref, policy, step, z, eps, False)[:4]

    def forward_beside_true(self, xs_ref, us_ref, policy, step, z, eps):
        # on one thread the true rollout beside would only be made for steps the line search then refuses
        return self._forward(xs_ref, us_ref, policy, step, z, eps, eps > 0 and self.backend.threads > 1)

    def line_search_width(self, eps):
        # the true dynamics' rollout has one sample a node, nothing to share: a step length per thread instead
        return self.backend.threads if eps == 0 else 1

    def forward_steps(self, xs_ref, us_ref, policy, steps, z, eps):
        if len(steps) < 2 or self.line_search_width(eps) < 2:
            return super().forward_steps(xs_ref, us_ref, policy, steps, z, eps)
        n, m = z.shape[:2]
        ndx, nu = self.backend.state.ndx, self.backend.nu
        rollouts = self.backend.core.ddp_forward_steps(
            self.running, self.terminal, self.problem.x0, xs_ref, us_ref, policy.k, policy.K.reshape(n * nu, ndx),
            list(steps), z.reshape(n * m, nu), m, eps, *self.bounds)
        return [(*r, None) for r in rollouts]

    def _forward(self, xs_ref, us_ref, policy, step, z, eps, with_true: bool):
        n, m = z.shape[:2]
        ndx, nu = self.backend.state.ndx, self.backend.nu
        return self.backend.core.ddp_forward(
            self.running, self.terminal, self.problem.x0, xs_ref, us_ref, policy.k, policy.K.reshape(n * nu, ndx),
            step, z.reshape(n * m, nu), m, eps, *self.bounds, with_true)


def _make_step(dynamics):
    """The compiled twin of an NCPDynamics (or, without constraints, of PinocchioDynamics)."""
    core = _core.Step(dynamics.model.saveToString(), dynamics.B, dynamics.dt, getattr(dynamics, "baumgarte", 1.0),
                      getattr(dynamics, "max_recovery_speed", 0.1), getattr(dynamics, "tol", 1e-10),
                      int(getattr(dynamics, "max_iter", 2000)), getattr(dynamics, "warm_start", "zero") == "previous",
                      getattr(dynamics, "verify_every", 0))
    for piece in getattr(dynamics, "pieces", []):
        piece.add_to_compiled(core, dynamics.model)
    core.admm_polish = getattr(dynamics, "admm_polish", True)
    if core.nc != getattr(dynamics, "nc", 0):
        raise RuntimeError(f"compiled step has {core.nc} constraint rows, the reference {dynamics.nc}")
    return core


def _cost_models(groups, problem) -> list:
    """rs_ocp._core.CostModel twins of groups of typed cost terms (running, terminal), all on the state model
    of the first term that has one ("": a vector state)."""
    models = [t.model for terms in groups for t in terms if isinstance(t, (FrameTerm, StateTerm))
              and t.model is not None]
    text = models[0].saveToString() if models else ""
    out = []
    for terms in groups:
        cost = _core.CostModel(text, problem.nx, problem.nu)
        for term in terms:
            if isinstance(term, ControlTerm):
                cost.add_control(term.weight, term.reference)
            elif isinstance(term, StateTerm):
                cost.add_state(term.weights, term.reference)
            else:
                cost.add_frame(term.frame_id, term.target, term.weight, term.axes)
        out.append(cost)
    return out
