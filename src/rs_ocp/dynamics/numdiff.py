"""Finite-difference Jacobians of any Dynamics, in the tangent space (for checks and benchmarks), and the
dynamics of a plain Python step function that rely on them."""

from __future__ import annotations

import warnings

import numpy as np

from .base import Dynamics, StateSpace


def finite_difference_jacobians(dynamics: Dynamics, x: np.ndarray, u: np.ndarray, h: float = 1e-6,
                                central: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Fx (ndx, ndx) and Fu (ndx, nu) by central (or forward) differences of ``step`` with step size h;
    state perturbations are taken along the tangent space with ``state.integrate``."""
    state = dynamics.state
    f0 = dynamics.step(x, u)

    def derivative(perturbed_step):
        plus = state.difference(f0, perturbed_step(h))
        if not central:
            return plus / h
        return (plus - state.difference(f0, perturbed_step(-h))) / (2 * h)

    eye_x, eye_u = np.eye(state.ndx), np.eye(dynamics.nu)
    fx = np.column_stack([derivative(lambda s, e=e: dynamics.step(state.integrate(x, s * e), u)) for e in eye_x])
    fu = np.column_stack([derivative(lambda s, e=e: dynamics.step(x, u + s * e)) for e in eye_u])
    return fx, fu


class PythonDynamics(Dynamics):
    """x+ = step(x, u) from a plain Python function on numpy arrays, x (nx,), u (nu,) -> (nx,), on a Euclidean
    state; Jacobians by central differences (step h), which costs 2 (nx + nu) extra steps per Jacobian and an
    O(h^2) error, and straddles a stick/slip or contact switch within h of it. The fallback for dynamics that
    cannot be written as CasADi expressions (rs_ocp.symbolic gives exact Jacobians at a fraction of the cost);
    constructing one warns (``why``: the reason, said in the warning)."""

    def __init__(self, step, nx: int, nu: int, h: float = 1e-6, why: str = ""):
        self._step, self.state, self.nu, self.h = step, StateSpace(nx), int(nu), float(h)
        warnings.warn(f"PythonDynamics{': ' + why if why else ''}: Jacobians by central differences, "
                      f"{2 * (nx + nu)} extra steps each (and an O(h^2) error); write the step as a CasADi "
                      f"expression (rs_ocp.symbolic) for exact ones", RuntimeWarning, stacklevel=3)

    def step(self, x, u):
        out = np.asarray(self._step(np.asarray(x, float), np.asarray(u, float)), dtype=float).reshape(-1)
        if out.shape != (self.nx,):
            raise ValueError(f"step must return {self.nx} entries, got {out.shape}")
        return out

    def linearize(self, x, u):
        fx, fu = finite_difference_jacobians(self, x, u, self.h)
        return self.step(x, u), fx, fu
