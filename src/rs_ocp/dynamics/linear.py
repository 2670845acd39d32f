"""Linear dynamics x+ = A x + B u + c: the linear-quadratic test bed (Jacobians are A and B)."""

from __future__ import annotations

import numpy as np

from .base import Dynamics, StateSpace


class LinearDynamics(Dynamics):
    """x+ = A x + B u + c with A (nx, nx), B (nx, nu), c (nx,) (zero when None)."""

    def __init__(self, A: np.ndarray, B: np.ndarray, c: np.ndarray | None = None):
        self.A, self.B = np.atleast_2d(np.asarray(A, dtype=float)), np.atleast_2d(np.asarray(B, dtype=float))
        nx = self.A.shape[0]
        if self.A.shape != (nx, nx) or self.B.shape[0] != nx:
            raise ValueError(f"A must be (nx, nx) and B (nx, nu); got A {self.A.shape}, B {self.B.shape}")
        self.c = np.zeros(nx) if c is None else np.asarray(c, dtype=float).reshape(nx)
        self.state = StateSpace(nx)
        self.nu = self.B.shape[1]

    def step(self, x, u):
        return self.A @ x + self.B @ u + self.c

    def linearize(self, x, u):
        return self.step(x, u), self.A.copy(), self.B.copy()

    def step_batch(self, x, us):
        return (self.A @ x + self.c)[None, :] + us @ self.B.T
