"""Finite-difference Jacobians of any Dynamics, in the tangent space (for checks and benchmarks)."""

from __future__ import annotations

import numpy as np

from .base import Dynamics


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
