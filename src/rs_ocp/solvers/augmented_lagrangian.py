"""The augmented Lagrangian by which the DDP backend takes a problem's constraints (ALTRO / ProxDDP style).

For multipliers lambda >= 0 (inequalities g <= 0) and nu (equalities h = 0) per constraint row and node, and a
penalty mu > 0, DDP minimises the cost plus the Powell-Hestenes-Rockafellar terms

    inequality:  (||max(0, lambda + mu g)||^2 - ||lambda||^2) / (2 mu)
    equality:    nu . h + mu ||h||^2 / 2

on its nominal rollout (the smoothed dynamics' rollout of the iterate), with Gauss-Newton Hessians
mu J^T J (the inequality rows where lambda + mu g > 0). When DDP has solved that sub-problem to its precision
alpha, or taken DDPOptions.multiplier_every iterations without (the smoothed sub-problems of a noise schedule
often end on their budget first), or ends a sub-problem on its budget, the multipliers are updated,
lambda <- max(0, lambda + mu g), nu <- nu + mu h. The penalty is multiplied by ``factor`` (up to
``penalty_max``) where the largest violation did not fall below a quarter of that of the previous update in
the same sub-problem, after a sub-problem solved to alpha or in the schedule's final one (``update``). A noise
level's sub-problem ends once ||Q_u||_inf < alpha and the violation is at most the problem's constraint_tol.
Multipliers and penalty carry over from one noise level to the next.
"""

from __future__ import annotations

import numpy as np

from ..constraints import max_violation
from ..problem import Problem, TrajectoryCostDerivatives


class AugmentedLagrangian:
    """The multipliers (per constraint: (nodes, dim)) and penalty of a problem's constraints, and the terms
    they add to the cost along a trajectory xs (N+1, nx), us (N, nu)."""

    def __init__(self, problem: Problem, penalty: float, factor: float, penalty_max: float):
        self.constraints = problem.constraints
        self.horizon = problem.horizon
        self.nodes = [c.bound_nodes(problem.horizon) for c in self.constraints]
        self.multipliers = [np.zeros((len(nodes), c.dim)) for c, nodes in zip(self.constraints, self.nodes)]
        self.penalty, self.factor, self.penalty_max = float(penalty), float(factor), float(penalty_max)
        self._last_violation, self._final = np.inf, True

    def _rows(self, xs, us):
        n = self.horizon
        for k, (c, nodes) in enumerate(zip(self.constraints, self.nodes)):
            for j, t in enumerate(nodes):
                yield k, j, t, c, (None if t == n else us[t])

    def _weights(self, c, g: np.ndarray, lam: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(the term's value, its gradient with respect to g (dim,), its Gauss-Newton curvature (dim,))."""
        mu = self.penalty
        if c.kind == "equality":
            return float(lam @ g + 0.5 * mu * g @ g), lam + mu * g, np.full(len(g), mu)
        shifted = lam + mu * g
        s = np.maximum(shifted, 0.0)
        return float((s @ s - lam @ lam) / (2.0 * mu)), s, np.where(shifted > 0, mu, 0.0)

    def value(self, xs: np.ndarray, us: np.ndarray) -> float:
        """The sum of the terms along the trajectory."""
        total = 0.0
        for k, j, t, c, u in self._rows(xs, us):
            total += self._weights(c, c.value(xs[t], u), self.multipliers[k][j])[0]
        return float(total)

    def add_derivatives(self, d: TrajectoryCostDerivatives, xs: np.ndarray, us: np.ndarray) -> None:
        """Add the terms and their derivatives to the cost derivatives d (in place)."""
        for k, j, t, c, u in self._rows(xs, us):
            g = c.value(xs[t], u)
            value, grad, curvature = self._weights(c, g, self.multipliers[k][j])
            gx, gu = c.jacobians(xs[t], u)
            d.cost += value
            d.lx[t] += gx.T @ grad
            d.lxx[t] += gx.T @ (curvature[:, None] * gx)
            if gu is not None and u is not None:
                d.lu[t] += gu.T @ grad
                d.luu[t] += gu.T @ (curvature[:, None] * gu)
                d.lux[t] += gu.T @ (curvature[:, None] * gx)

    def violation(self, xs: np.ndarray, us: np.ndarray) -> float:
        """The largest violation of any row along the trajectory (rs_ocp.constraints.max_violation)."""
        return max_violation(self.constraints, xs, us)

    def start_sub_problem(self, final: bool) -> None:
        """A new noise level (``final``: the schedule's last): its violations are not compared with those of
        the last one."""
        self._last_violation, self._final = np.inf, final

    def update(self, xs: np.ndarray, us: np.ndarray, solved: bool) -> float:
        """The first-order multiplier update at the trajectory and, after a sub-problem ``solved`` to its
        precision or in the schedule's final sub-problem, the penalty raised where the violation did not fall
        below a quarter of that of the previous update in the same sub-problem. An update on an iteration count
        at a noise level that is not the last leaves the penalty: the smoothed rollout's violation need not
        fall at a large noise, and a penalty raised then only stiffens the next sub-problems. Returns the
        violation before the update."""
        violation = 0.0
        for k, j, t, c, u in self._rows(xs, us):
            g = c.value(xs[t], u)
            violation = max(violation, float(np.max(c.violation(g), initial=0.0)))
            lam = self.multipliers[k][j]
            self.multipliers[k][j] = lam + self.penalty * g if c.kind == "equality" else \
                np.maximum(lam + self.penalty * g, 0.0)
        if solved or self._final:
            if violation > 0.25 * self._last_violation:
                self.penalty = min(self.penalty * self.factor, self.penalty_max)
            self._last_violation = violation
        return violation

    def load(self, multipliers: list[np.ndarray]) -> None:
        """Start from given multipliers (a warm start from an earlier Result), shapes checked."""
        if len(multipliers) != len(self.multipliers) or any(
                np.shape(a) != b.shape for a, b in zip(multipliers, self.multipliers)):
            raise ValueError("init: the Result's constraint multipliers do not match this problem's constraints")
        self.multipliers = [np.array(a, float) for a in multipliers]
