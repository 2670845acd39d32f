"""Costs l(x, u) with first and (Gauss-Newton) second derivatives in the tangent space.

Every cost answers ``value(x, u)`` and ``derivatives(x, u)``; a terminal cost is called with ``u=None``; a
running cost that varies along the horizon gives the cost of node t as ``at(t)``.
Derivatives come as a CostDerivatives tuple: l (float), lx (ndx,), lu (nu,), lxx (ndx, ndx), luu (nu, nu),
lux (nu, ndx). Residual costs w ||r||^2 use the Gauss-Newton Hessian 2 w J^T J, as Crocoddyl does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from .validation import as_finite_array, real_number
from .dynamics.base import StateSpace


class CostDerivatives(NamedTuple):
    l: float
    lx: np.ndarray
    lu: np.ndarray
    lxx: np.ndarray
    luu: np.ndarray
    lux: np.ndarray


@dataclass(frozen=True)
class ControlTerm:
    """weight ||u - reference||^2, reference (nu,): a ControlCost as a backend reads it."""

    weight: float
    reference: np.ndarray


@dataclass(frozen=True)
class StateTerm:
    """||x (-) reference||^2_W, weights (ndx,), reference (nx,), on the configuration space of ``model`` (a
    pin.Model; None for a vector state): a StateCost as a backend reads it."""

    weights: np.ndarray
    reference: np.ndarray
    model: pin.Model | None


@dataclass(frozen=True)
class FrameTerm:
    """weight ||axes * (p_frame(q) - target)||^2 for frame ``frame_id`` of ``model``: a FramePositionCost as a
    backend reads it."""

    frame_id: int
    target: np.ndarray
    weight: float
    axes: np.ndarray
    model: pin.Model


CostTerm = ControlTerm | StateTerm | FrameTerm


class Cost:
    """Base class: a cost on a state space of tangent size ndx and controls of size nu."""

    ndx: int
    nu: int

    def value(self, x: np.ndarray, u: np.ndarray | None) -> float:
        raise NotImplementedError

    def derivatives(self, x: np.ndarray, u: np.ndarray | None) -> CostDerivatives:
        raise NotImplementedError

    def _zero(self, l: float = 0.0) -> CostDerivatives:
        ndx, nu = self.ndx, self.nu
        return CostDerivatives(l, np.zeros(ndx), np.zeros(nu), np.zeros((ndx, ndx)), np.zeros((nu, nu)),
                               np.zeros((nu, ndx)))

    def at(self, t: int) -> "Cost":
        """The cost of node t: itself, unless it varies along the horizon (rs_ocp.symbolic.SymbolicCost)."""
        return self

    def trajectory_value(self, xs: np.ndarray, us: np.ndarray) -> float:
        """sum_t l_t(x_t, u_t) over the running nodes, xs (N, nx) and us (N, nu)."""
        return float(sum(self.at(t).value(x, u) for t, (x, u) in enumerate(zip(xs, us))))

    def trajectory_derivatives(self, xs: np.ndarray, us: np.ndarray) -> list[CostDerivatives]:
        """The derivatives of l_t at every running node, xs (N, nx) and us (N, nu)."""
        return [self.at(t).derivatives(x, u) for t, (x, u) in enumerate(zip(xs, us))]

    def __add__(self, other: "Cost") -> "SumCost":
        return SumCost([self, other])

    def compiled_terms(self) -> list[CostTerm] | None:
        """This cost as the typed terms a compiled backend rebuilds it from (rs_ocp._core.CostModel), or None
        when it has none (a user's own cost): then the backend evaluates it in Python."""
        return None


class SumCost(Cost):
    """The sum of several costs over the same state and control spaces."""

    def __init__(self, terms: list[Cost]):
        flat: list[Cost] = []
        for term in terms:
            flat.extend(term.terms if isinstance(term, SumCost) else [term])
        if not flat:
            raise ValueError("terms must hold at least one cost")
        if len({(t.ndx, t.nu) for t in flat}) != 1:
            raise ValueError("terms must share ndx and nu")
        self.terms = flat
        self.ndx, self.nu = flat[0].ndx, flat[0].nu

    def at(self, t):
        terms = [term.at(t) for term in self.terms]
        return self if all(a is b for a, b in zip(terms, self.terms)) else SumCost(terms)

    def value(self, x, u):
        return sum(t.value(x, u) for t in self.terms)

    def derivatives(self, x, u):
        parts = [t.derivatives(x, u) for t in self.terms]
        return CostDerivatives(*(sum(p[i] for p in parts) for i in range(6)))

    def compiled_terms(self):
        terms = [t.compiled_terms() for t in self.terms]
        return None if any(t is None for t in terms) else [term for group in terms for term in group]


class ControlCost(Cost):
    """w ||u - u_ref||^2 (zero on the terminal node, where u is None): no factor 1/2, no dt (a running cost is
    summed over the nodes as it is). ``state``: the StateSpace (or its tangent size ndx)."""

    def __init__(self, state: StateSpace | int, nu: int, weight: float, reference: np.ndarray | None = None):
        self.ndx, self.nu = (state.ndx if isinstance(state, StateSpace) else int(state)), nu
        self.weight = real_number("weight", weight, minimum=0.0)
        self.reference = np.zeros(nu) if reference is None else as_finite_array("reference", reference, (nu,))

    def value(self, x, u):
        if u is None:
            return 0.0
        r = u - self.reference
        return self.weight * float(r @ r)

    def derivatives(self, x, u):
        if u is None:
            return self._zero()
        out = self._zero(self.value(x, u))
        out.lu[:] = 2.0 * self.weight * (u - self.reference)
        out.luu[:] = 2.0 * self.weight * np.eye(self.nu)
        return out

    def compiled_terms(self):
        return [ControlTerm(self.weight, self.reference)]


class StateCost(Cost):
    """||x (-) x_ref||^2_W with a diagonal weight W (ndx,), the difference taken on the state manifold; no
    factor 1/2, no dt. For a full weight matrix or any other expression: rs_ocp.symbolic.SymbolicCost."""

    def __init__(self, state: StateSpace, nu: int, weights: np.ndarray, reference: np.ndarray):
        self.state, self.ndx, self.nu = state, state.ndx, nu
        self.weights = as_finite_array("weights", weights, (state.ndx,))
        if np.any(self.weights < 0):
            raise ValueError("weights must be non-negative")
        self.reference = as_finite_array("reference", reference, (state.nx,))

    def value(self, x, u):
        r = self.state.difference(self.reference, x)
        return float(r @ (self.weights * r))

    def derivatives(self, x, u):
        r = self.state.difference(self.reference, x)
        jac = self.state.difference_jacobian(self.reference, x)
        wj = self.weights[:, None] * jac
        out = self._zero(float(r @ (self.weights * r)))
        out.lx[:] = 2.0 * jac.T @ (self.weights * r)
        out.lxx[:] = 2.0 * jac.T @ wj
        return out

    def compiled_terms(self):
        return [StateTerm(self.weights, self.reference, getattr(self.state, "model", None))]


class FramePositionCost(Cost):
    """w ||p_frame(q) - p_ref||^2 for a frame of a Pinocchio model; x = (q, v), Gauss-Newton Hessian."""

    def __init__(self, model: pin.Model, frame: str, target: np.ndarray, weight: float, nu: int,
                 axes: np.ndarray | None = None):
        if not model.existFrame(frame):
            raise ValueError(f"frame: the model has no frame named {frame!r}")
        self.model, self.data = model, model.createData()
        self.frame_id = model.getFrameId(frame)
        self.target = as_finite_array("target", target, (3,))
        self.weight = real_number("weight", weight, minimum=0.0)
        self.axes = np.ones(3) if axes is None else as_finite_array("axes", axes, (3,))
        self.ndx, self.nu = 2 * model.nv, nu

    def position(self, q: np.ndarray) -> np.ndarray:
        """World position (3,) of the frame at configuration q (nq,)."""
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self.frame_id).translation.copy()

    def value(self, x, u):
        r = self.axes * (self.position(x[: self.model.nq]) - self.target)
        return self.weight * float(r @ r)

    def derivatives(self, x, u):
        q = x[: self.model.nq]
        r = self.axes * (self.position(q) - self.target)
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.frame_id,
                                       pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).reshape(6, -1)[:3]
        jac = self.axes[:, None] * jac
        nv = self.model.nv
        out = self._zero(self.weight * float(r @ r))
        out.lx[:nv] = 2.0 * self.weight * jac.T @ r
        out.lxx[:nv, :nv] = 2.0 * self.weight * jac.T @ jac
        return out

    def compiled_terms(self):
        return [FrameTerm(self.frame_id, self.target, self.weight, self.axes, self.model)]
