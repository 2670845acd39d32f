"""The casadi backend: the smoothing layer and DDP's line-search rollout of a symbolic problem
(rs_ocp.symbolic) as batched CasADi functions. The estimates are those of the reference
(rs_ocp.backends.base: first- or zero-order, standard errors with ddof = 1, NaN for M = 1)."""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..symbolic import _Evaluator
from . import compiled
from .base import Backend, DDPPasses, Estimate


class CasadiBackend(Backend):
    """The smoothed estimates at K nodes, the rollout and DDP's line-search rollout as CasADi functions of a
    SymbolicDynamics' step: the M samples of a node by ``map``, the N nodes of an evaluation by ``map`` and
    of a rollout by ``mapaccum``, so that a whole rollout with its Jacobians is one CasADi call. The point
    evaluation is the dynamics' own (CasADi functions too); DDP's backward pass runs in the compiled core when
    it is built (it takes arrays only), else in numpy."""

    name = "casadi"

    def __init__(self, dynamics):
        super().__init__(dynamics)
        if not hasattr(dynamics, "step_function"):
            raise ValueError(f"backend='casadi' needs a rs_ocp.symbolic.SymbolicDynamics, got "
                             f"{type(dynamics).__name__}")
        self._functions: dict[tuple, _Evaluator] = {}

    def _node(self, m: int, zero_order: bool) -> ca.Function:
        """(x, u, Z (nu, m), eps) -> (x_next, fx, fu, x_stderr, fu_stderr) of one node."""
        d = self.dynamics
        nx, nu = d.nx, d.nu
        x, u, z, eps = ca.SX.sym("x", nx), ca.SX.sym("u", nu), ca.SX.sym("z", nu, m), ca.SX.sym("eps")
        xs, fxs, fus = d.linearize_function.map(m)(ca.repmat(x, 1, m), ca.repmat(u, 1, m) + eps * z)
        fx_blocks = ca.horzsplit(fxs, list(range(0, nx * m + 1, nx)))
        if zero_order:
            nominal = d.step_function(x, u)
            fu_blocks = [(xs[:, i] - nominal) @ z[:, i].T / eps for i in range(m)]
        else:
            fu_blocks = ca.horzsplit(fus, list(range(0, nu * m + 1, nu)))
        x_mean, fu_mean = ca.sum2(xs) / m, sum(fu_blocks) / m

        def stderr(values, mean):
            return ca.sqrt(sum((v - mean) ** 2 for v in values) / (m - 1) / m) if m > 1 else ca.DM.nan(*mean.shape)

        outputs = [x_mean, sum(fx_blocks) / m, fu_mean, stderr([xs[:, i] for i in range(m)], x_mean),
                   stderr(fu_blocks, fu_mean)]
        return ca.Function("smoothed_node", [x, u, z, eps], [ca.densify(o) for o in outputs])

    def _evaluator(self, kind: str, nodes: int, m: int, zero_order: bool) -> _Evaluator:
        key = (kind, nodes, m, zero_order)
        if key not in self._functions:
            node = self._node(m, zero_order)
            self._functions[key] = _Evaluator(node.map(nodes) if kind == "map" else node.mapaccum(nodes))
        return self._functions[key]

    def _unpack(self, outputs, nodes: int) -> tuple[np.ndarray, ...]:
        nx, nu = self.dynamics.nx, self.dynamics.nu
        x_next, fx, fu, x_stderr, fu_stderr = outputs
        return (x_next.reshape(nodes, nx).copy(), fx.reshape(nodes, nx, nx).transpose(0, 2, 1).copy(),
                fu.reshape(nodes, nu, nx).transpose(0, 2, 1).copy(), x_stderr.reshape(nodes, nx).copy(),
                fu_stderr.reshape(nodes, nu, nx).transpose(0, 2, 1).copy())

    def smoothed(self, xs, us, z, eps, zero_order, derivatives, stderr):
        n, m = z.shape[:2]
        f = self._evaluator("map", n, m, zero_order)
        return _estimate(self._unpack(f(xs, us, z.reshape(n * m, -1), np.full(n, eps)), n), derivatives, stderr)

    def _policy_step(self, m: int) -> ca.Function:
        """(x, [u_ref, k, K, x_ref, z, eps, step, lower, upper]) -> (x_next, u): one node of DDP's line-search
        rollout on the smoothed step, u = clip(u_ref + step k + K (x - x_ref), lower, upper)."""
        d = self.dynamics
        nx, nu = d.nx, d.nu
        x, u_ref, k, K = ca.SX.sym("x", nx), ca.SX.sym("u_ref", nu), ca.SX.sym("k", nu), ca.SX.sym("K", nu, nx)
        x_ref, z, eps, step = ca.SX.sym("x_ref", nx), ca.SX.sym("z", nu, m), ca.SX.sym("eps"), ca.SX.sym("step")
        lower, upper = ca.SX.sym("lower", nu), ca.SX.sym("upper", nu)
        u = ca.fmin(ca.fmax(u_ref + step * k + K @ (x - x_ref), lower), upper)
        x_next = ca.sum2(d.step_function.map(m)(ca.repmat(x, 1, m), ca.repmat(u, 1, m) + eps * z)) / m
        return ca.Function("policy_step", [x, u_ref, k, K, x_ref, z, eps, step, lower, upper],
                           [ca.densify(x_next), ca.densify(u)])

    def policy_rollout(self, x0, xs_ref, us_ref, k, K, step, z, eps, lower, upper):
        """DDP's line-search rollout (DDPPasses.forward) in one CasADi call, samples z (N, M, nu): (xs (N+1,
        nx), us (N, nu))."""
        (n, m), nx, nu = z.shape[:2], self.dynamics.nx, self.dynamics.nu
        key = ("policy", n, m, False)
        if key not in self._functions:
            self._functions[key] = _Evaluator(self._policy_step(m).mapaccum(n))
        x_next, us = self._functions[key](
            x0, us_ref, k, np.ascontiguousarray(np.transpose(K, (0, 2, 1))), xs_ref[:n], z.reshape(n * m, nu),
            np.full(n, eps),
            np.full(n, step), np.tile(lower, n), np.tile(upper, n))
        return np.vstack([np.asarray(x0, float)[None], x_next.reshape(n, nx)]), us.reshape(n, nu).copy()

    def smoothed_rollout(self, x0, us, z, eps, zero_order, derivatives, stderr):
        n, m = z.shape[:2]
        f = self._evaluator("accumulate", n, m, zero_order)
        values = self._unpack(f(x0, us, z.reshape(n * m, -1), np.full(n, eps)), n)
        xs = np.vstack([np.asarray(x0, float)[None], values[0]])
        bad = np.flatnonzero(~np.all(np.isfinite(xs), axis=1))
        if bad.size:   # as the reference rollout: it stops at the first non-finite state
            xs[bad[0]:] = np.nan
            for v in values:
                v[bad[0]:] = np.nan
        return xs, _estimate(values, derivatives, stderr)

    def ddp_passes(self, problem, bounds):
        fast = compiled.backward_kernel if compiled.available() else None
        return CasadiPasses(problem, self, bounds, fast, {"costs": "casadi", "backward": "compiled" if fast else
                                                          "reference", "line_search": "casadi"})


class CasadiPasses(DDPPasses):
    """DDP's passes of a symbolic problem: the line-search rollout in one CasADi call (policy_rollout)."""

    def forward(self, xs_ref, us_ref, policy, step, z, eps):
        p, (bounded, lower, upper) = self.problem, self.bounds
        if not bounded:
            lower, upper = np.full_like(lower, -np.inf), np.full_like(upper, np.inf)
        with np.errstate(over="ignore", invalid="ignore"):
            xs, us_new = self.backend.policy_rollout(p.x0, xs_ref, us_ref, policy.k, policy.K, step, z, eps, lower,
                                                     upper)
            cost = p.cost(xs, us_new) if np.all(np.isfinite(xs)) else float("inf")
        return xs, us_new, float(cost) if np.isfinite(cost) else float("inf"), p.horizon


def _estimate(values, derivatives: bool, stderr: bool) -> Estimate:
    x_next, fx, fu, x_stderr, fu_stderr = values
    if not derivatives:
        fx = fu = fu_stderr = None
    return Estimate(x_next, fx, fu, x_stderr if stderr else None, fu_stderr if stderr else None)
