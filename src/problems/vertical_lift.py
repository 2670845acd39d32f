"""The optimal vertical lift of a body resting on the ground, in closed form up to a 1-D search: the reference
optimum of the problems whose best motion is a straight lift (cube-lift, quadrotor-takeoff).

A body of mass m [kg] rests on the ground until its lift-off node k, pushed by no force (on the ground a force
below its weight moves nothing, so any would only cost); from k on it flies as a double integrator under the
semi-implicit Euler step of the contact dynamics (v+ = v + dt (F / m - g), z+ = z + dt v+), so that

    z_N - z_0 = sum_{t >= k} dt^2 (N - t) (F_t / m - g),    v_N = sum_{t >= k} dt (F_t / m - g),

and the cost w_p (z_N - z_0 - height)^2 + w_v v_N^2 + w_f sum_t F_t^2 is a bounded linear least-squares problem
in the vertical forces F_t (within ``bounds``), solved for every k whose first force exceeds the weight
(else the body would not leave the ground at k); the best k wins.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import lsq_linear

GRAVITY = 9.81


def optimal_vertical_lift(mass: float, horizon: int, dt: float, height: float, w_p: float, w_f: float,
                          w_v: float = 0.0, bounds: tuple[float, float] = (-np.inf, np.inf)
                          ) -> tuple[float, int, np.ndarray]:
    """(cost, lift-off node k, forces (horizon - k,) [N] at nodes k..horizon-1) of the module docstring; mass
    [kg], dt [s], height [m] above the start, bounds [N] on every flight force."""
    n, g = horizon, GRAVITY
    best = None
    for k in range(n):
        cz = dt**2 * (n - np.arange(k, n))
        cv = dt * np.ones(n - k)
        a = np.vstack([np.sqrt(w_p) * cz / mass, np.sqrt(w_v) * cv / mass, np.sqrt(w_f) * np.eye(n - k)])
        b = np.concatenate([[np.sqrt(w_p) * (height + g * cz.sum())], [np.sqrt(w_v) * g * cv.sum()],
                            np.zeros(n - k)])
        forces = lsq_linear(a, b, bounds=bounds).x
        if forces[0] <= mass * g:     # does not leave the ground at node k
            continue
        cost = float(np.sum((a @ forces - b) ** 2))
        if best is None or cost < best[0]:
            best = (cost, k, forces)
    if best is None:
        raise ValueError("no vertical lift leaves the ground within the horizon (is the upper force bound at "
                         "most the weight?)")
    return best
