"""The box-constrained QP of control-limited DDP (Tassa, Mansard and Todorov, ICRA 2014, Algorithm 2):

    min_x  0.5 x^T H x + g^T x   s.t.  lower <= x <= upper      (H (n, n) positive definite)

by projected Newton: at each iteration the dimensions at a bound whose gradient pushes outwards are clamped,
a Newton step is taken on the free ones and a projected line search (Armijo) keeps the iterate in the box.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class BoxQPSolution(NamedTuple):
    x: np.ndarray          # (n,) the minimiser
    free: np.ndarray       # (n,) bool: the dimensions not clamped at the solution
    h_free: np.ndarray     # (n_free, n_free) H restricted to the free dimensions


def clamped_at(x: np.ndarray, gradient: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               tol: float = 1e-12) -> np.ndarray:
    """(n,) bool: at a bound with the gradient pushing out of the box (those dimensions cannot descend)."""
    return ((x <= lower + tol) & (gradient > 0)) | ((x >= upper - tol) & (gradient < 0))


def box_qp(H: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray, x0: np.ndarray | None = None,
           max_iter: int = 100, tol: float = 1e-12, armijo: float = 0.1) -> BoxQPSolution:
    """Solve the QP above from x0 (projected into the box; zero when None). lower <= upper (may be +-inf)."""
    x = np.clip(np.zeros_like(g) if x0 is None else x0, lower, upper)

    def value(y):
        return 0.5 * y @ H @ y + g @ y

    for _ in range(max_iter):
        grad = g + H @ x
        free = ~clamped_at(x, grad, lower, upper)
        if not free.any() or np.abs(grad[free]).max() <= tol * max(1.0, np.abs(g).max()):
            break
        direction = np.zeros_like(x)
        direction[free] = -np.linalg.solve(H[np.ix_(free, free)], grad[free])
        step, current = 1.0, value(x)
        while step > 1e-10:
            trial = np.clip(x + step * direction, lower, upper)
            if value(trial) <= current + armijo * grad @ (trial - x):
                break
            step *= 0.5
        else:
            break
        stalled = np.abs(trial - x).max() <= tol * max(1.0, np.abs(x).max())
        x = trial
        if stalled:
            break
    grad = g + H @ x
    free = ~clamped_at(x, grad, lower, upper)
    return BoxQPSolution(x, free, H[np.ix_(free, free)])
