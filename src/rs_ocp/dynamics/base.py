"""The Dynamics protocol: discrete dynamics x+ = f(x, u) with Jacobians in the tangent space.

Shapes: x (nx,), u (nu,), tangent vectors dx (ndx,), Fx = df/dx (ndx, ndx), Fu = df/du (ndx, nu).
The batched forms take the M perturbed controls of one node at once, U (M, nu), and return
X+ (M, nx), Fx (M, ndx, ndx), Fu (M, ndx, nu). Smoothing perturbs only the control, so an implementation can
compute the work that depends on the state alone once per node; the defaults here simply loop.

States live on a manifold described by a StateSpace (a vector space, or a Pinocchio configuration space with
velocities); ``integrate`` / ``difference`` map between states and tangent vectors.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class StateSpace:
    """The Euclidean state space R^n: integrate is x + dx, difference is x1 - x0."""

    def __init__(self, nx: int):
        self.nx = int(nx)
        self.ndx = int(nx)

    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """x (nx,) moved along dx (ndx,): (nx,)."""
        return x + dx

    def difference(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """The tangent vector dx (ndx,) with integrate(x0, dx) = x1."""
        return x1 - x0

    def difference_jacobian(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """d difference(x0, x1) / d x1 in tangent coordinates: (ndx, ndx)."""
        return np.eye(self.ndx)

    def integrate_jacobian(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """d integrate(x, dx) / d dx in tangent coordinates at the result: (ndx, ndx)."""
        return np.eye(self.ndx)

    def mean(self, xs: np.ndarray) -> np.ndarray:
        """Mean of states xs (M, nx), taken in the tangent space at xs[0]: (nx,)."""
        return xs.mean(axis=0)

    def check(self, name: str, x: np.ndarray) -> None:
        """Raise ValueError naming ``name`` if x is not a valid state (off the manifold)."""


class Dynamics(ABC):
    """Discrete-time dynamics x+ = f(x, u).

    Subclasses set ``state`` (a StateSpace) and ``nu`` and implement ``step`` and ``linearize`` (and may
    batch ``step_batch`` / ``linearize_batch``). ``backend`` is the implementation the solvers run
    (rs_ocp.backends): for these dynamics the reference, which evaluates the methods above. ``backends``
    names the backends a class offers, the default first.
    """

    state: StateSpace
    nu: int
    backends: tuple[str, ...] = ("reference",)

    @property
    def backend(self):
        """The rs_ocp.backends.Backend bound to these dynamics (bound on first use when no constructor did)."""
        bound = self.__dict__.get("_backend")
        if bound is None:
            from ..backends import bind

            bound = self._backend = bind(self)
        return bound

    @backend.setter
    def backend(self, value) -> None:
        self._backend = value

    # the Python evaluation the reference backend runs: these dynamics' own methods
    def reference_step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        return self.step(x, u)

    def reference_linearize(self, x: np.ndarray, u: np.ndarray):
        return self.linearize(x, u)

    def reference_step_batch(self, x: np.ndarray, us: np.ndarray) -> np.ndarray:
        return self.step_batch(x, us)

    def reference_linearize_batch(self, x: np.ndarray, us: np.ndarray):
        return self.linearize_batch(x, us)

    @property
    def nx(self) -> int:
        return self.state.nx

    @property
    def ndx(self) -> int:
        return self.state.ndx

    @abstractmethod
    def step(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Next state (nx,) from state x (nx,) and control u (nu,)."""

    @abstractmethod
    def linearize(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Next state and its Jacobians: (x+ (nx,), Fx (ndx, ndx), Fu (ndx, nu))."""

    def jacobians(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fx (ndx, ndx) and Fu (ndx, nu) at (x, u)."""
        _, fx, fu = self.linearize(x, u)
        return fx, fu

    def step_batch(self, x: np.ndarray, us: np.ndarray) -> np.ndarray:
        """Next states (M, nx) from one state x (nx,) and M controls us (M, nu)."""
        return np.array([self.step(x, u) for u in us])

    def linearize_batch(self, x: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Next states (M, nx), Fx (M, ndx, ndx), Fu (M, ndx, nu) for one state and M controls (M, nu)."""
        outs = [self.linearize(x, u) for u in us]
        return (np.array([o[0] for o in outs]), np.array([o[1] for o in outs]), np.array([o[2] for o in outs]))


class BackendDynamics(Dynamics):
    """Dynamics with more than one implementation: ``step``, ``linearize`` and their batched forms run on the
    bound ``backend``; a subclass writes its Python evaluation as ``reference_step`` / ``reference_linearize``
    (and the batched forms, which default to loops), the reference backend's."""

    def step(self, x, u):
        return self.backend.step(*self._checked(x, u))

    def linearize(self, x, u):
        return self.backend.linearize(*self._checked(x, u))

    def step_batch(self, x, us):
        return self.backend.step_batch(*self._checked(x, us, batch=True))

    def linearize_batch(self, x, us):
        return self.backend.linearize_batch(*self._checked(x, us, batch=True))

    def _checked(self, x, u, batch: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """x (nx,) and u (nu,) (``batch``: us (M, nu)) as float arrays, ValueError naming the one of a wrong
        shape (a compiled backend would read past its end). NaN entries are let through: they give NaN states,
        which the solvers' line searches reject."""
        x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
        if x.shape != (self.nx,):
            raise ValueError(f"x must have shape ({self.nx},), got {x.shape}")
        if u.shape[-1:] != (self.nu,) or u.ndim != (2 if batch else 1):
            raise ValueError(f"{'us' if batch else 'u'} must have shape ({'M, ' if batch else ''}{self.nu},), got "
                             f"{u.shape}")
        return x, u

    def reference_step_batch(self, x, us):
        return np.array([self.reference_step(x, u) for u in us])

    def reference_linearize_batch(self, x, us):
        outs = [self.reference_linearize(x, u) for u in us]
        return (np.array([o[0] for o in outs]), np.array([o[1] for o in outs]), np.array([o[2] for o in outs]))
