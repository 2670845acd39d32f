"""Batched casadi.Callback wrappers: the whole multiple-shooting NLP's defects, cost and Gauss-Newton Hessian
each come from ONE Python call per Ipopt request, computed by an evaluator (numpy / Pinocchio) that caches its
work per iterate.

The evaluator must provide: ``n`` (variables), ``m`` (constraints), ``jac_sparsity`` and ``hess_sparsity``
(casadi.Sparsity, the Hessian upper-triangular), and ``constraints(w)``, ``constraints_jacobian(w)``,
``cost(w)``, ``cost_gradient(w)``, ``cost_hessian(w)`` returning numpy arrays (Jacobian and Hessian as the
nonzeros of their sparsity, in CasADi's column-major order).
"""

from __future__ import annotations

import casadi as ca
import numpy as np


class _Base(ca.Callback):
    def __init__(self, name: str, evaluator, n_in: int, sparsity_out: ca.Sparsity):
        ca.Callback.__init__(self)
        self.evaluator = evaluator
        self._n_in = n_in
        self._sparsity_out = sparsity_out
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return self._n_in

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.evaluator.n, 1) if i == 0 else self._input_sparsity(i)

    def _input_sparsity(self, i):
        return ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return self._sparsity_out


class _JacobianCallback(_Base):
    """(w, out) -> d out / d w, sparse."""

    def __init__(self, name, evaluator, compute, sparsity_out, nominal_out: ca.Sparsity):
        self._compute, self._nominal_out = compute, nominal_out
        super().__init__(name, evaluator, 2, sparsity_out)

    def _input_sparsity(self, i):
        return self._nominal_out

    def eval(self, args):
        w = np.asarray(args[0]).ravel()
        return [ca.DM(self._sparsity_out, self._compute(w))]


class VectorCallback(_Base):
    """w (n,) -> values (rows,) with a sparse Jacobian (one call for all nodes)."""

    def __init__(self, name, evaluator, rows: int, compute, compute_jacobian, jac_sparsity: ca.Sparsity):
        self._compute = compute
        self._jac = None
        self._jac_args = (compute_jacobian, jac_sparsity)
        super().__init__(name, evaluator, 1, ca.Sparsity.dense(rows, 1))

    def eval(self, args):
        return [ca.DM(self._compute(np.asarray(args[0]).ravel()))]

    def has_jacobian(self):
        return True

    def has_jac_sparsity(self, oind, iind):
        return True

    def get_jac_sparsity(self, oind, iind, symmetric):
        # declared, or CasADi probes the pattern with many evaluations
        return self._jac_args[1]

    def get_jacobian(self, name, inames, onames, opts):
        compute_jacobian, sparsity = self._jac_args
        # keep a reference: CasADi does not own Python callbacks
        self._jac = _JacobianCallback(name, self.evaluator, compute_jacobian, sparsity, self.get_sparsity_out(0))
        return self._jac


class HessianCallback(_Base):
    """hess_lag (w, p, lam_f, lam_g) -> lam_f * H_GN(w), upper triangular: the Gauss-Newton Hessian of the cost
    (second derivatives of the constraints dropped)."""

    def __init__(self, name, evaluator, n_constraints: int):
        self._m = n_constraints
        super().__init__(name, evaluator, 4, evaluator.hess_sparsity)

    def _input_sparsity(self, i):
        return {1: ca.Sparsity.dense(0, 1), 2: ca.Sparsity.dense(1, 1), 3: ca.Sparsity.dense(self._m, 1)}[i]

    def eval(self, args):
        w = np.asarray(args[0]).ravel()
        return [ca.DM(self.evaluator.hess_sparsity,
                      self.evaluator.lagrangian_hessian(w, float(args[2]), np.asarray(args[3]).ravel()))]


def csc_pattern(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[ca.Sparsity, np.ndarray]:
    """A casadi.Sparsity for the triplets (rows, cols) and the permutation that puts values given in triplet
    order into CasADi's column-major order."""
    order = np.lexsort((rows, cols))
    rows_s, cols_s = rows[order], cols[order]
    colind = np.searchsorted(cols_s, np.arange(shape[1] + 1))
    return ca.Sparsity(shape[0], shape[1], colind.astype(int).tolist(), rows_s.astype(int).tolist()), order


class IterationCallback(ca.Callback):
    """Ipopt's iteration_callback: after every iteration, ``on_iteration(w)`` with the iterate w (n,); a True
    return stops Ipopt (User_Requested_Stop). The solver's statistics (nlpsol.stats()) already hold the
    iteration then."""

    def __init__(self, name: str, n: int, m: int, on_iteration):
        ca.Callback.__init__(self)
        self._n, self._m, self._on_iteration = n, m, on_iteration
        self.construct(name, {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        size = {"x": self._n, "lam_x": self._n, "f": 1, "g": self._m, "lam_g": self._m}.get(ca.nlpsol_out(i), 0)
        return ca.Sparsity.dense(size, 1)

    def eval(self, args):
        return [1 if self._on_iteration(np.asarray(args[0]).ravel()) else 0]
