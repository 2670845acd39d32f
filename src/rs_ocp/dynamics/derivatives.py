"""Exact Jacobians of the NCP time step by implicit differentiation of its mode system.

With lambda held fixed, v+ = v + dt * ABA(q, v, B u + tau_c, f_ext) where joint-space impulses (friction,
limits) enter as generalised forces tau_c = J_c^T lambda_c / dt and contact impulses as world-frame forces
lambda_k / dt at the contact points; their derivative A = d v+ / d(q, v, u) |_lambda comes from
pin.computeABADerivatives plus the term of the contact forces being fixed in the world, not in the joint frame.
The constraint velocity c = J(q) v+ + b(q) then has dc = C d(q, v, u) + G d lambda, and the mode system of the
identified modes (mode_system: velocity rows, impulse rows, the choice of the impulses that no velocity
determines) gives d lambda; then d v+ = A + M^-1 J^T d lambda and q+ = integrate(q, dt v+).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import pinocchio as pin

from . import mode_system
from .constraints import Constraint, Loads, skew
from .step_data import Configuration, StepSolution


class StepDerivatives:
    """d lambda / d theta (nc, ntheta), d c / d theta (nc, ntheta), Fx (ndx, ndx), Fu (ndx, nu) of one step;
    theta = (dq, dv, u)."""

    def __init__(self, dlam, dc, fx, fu):
        self.dlam, self.dc, self.fx, self.fu = dlam, dc, fx, fu


def step_jacobians(model: pin.Model, data: pin.Data, pieces: Sequence[Constraint], B: np.ndarray, dt: float,
                   cfg: Configuration, u: np.ndarray, sol: StepSolution) -> StepDerivatives:
    """The derivatives of the step solved in ``sol`` from configuration ``cfg`` under control u (nu,)."""
    nv, nu = model.nv, B.shape[1]
    q, v, lam, v_next = cfg.q, cfg.v, sol.impulses, sol.v_next
    ntheta = 2 * nv + nu
    if any(p.moves_with_configuration for p in pieces):
        pin.computeJointJacobians(model, data, q)
    loads = _impulse_loads(model, data, pieces, cfg.J, lam, dt, B @ u)
    da_dq, da_dv, _ = pin.computeABADerivatives(model, data, q, v, loads.tau, loads.fext)
    da_dq = np.array(da_dq) + cfg.minv @ _turning(loads, nv)
    A = np.hstack([dt * da_dq, np.eye(nv) + dt * np.asarray(da_dv), dt * cfg.minv @ B])   # (nv, ntheta)

    nc = len(lam)
    if nc:
        C = cfg.J @ A
        C[:, :nv] += cfg.db_dgap[:, None] * np.vstack([p.gap_jacobian(cfg.J[p.rows]) for p in pieces])
        C[:, :nv] += _velocity_dq(model, data, pieces, q, v_next)

        def velocity_dq_at(xi):
            return _velocity_dq(model, data, pieces, q, xi)

        def force_dq_at(w):
            return _force_dq(model, data, pieces, cfg, w)

        dlam = mode_system.impulse_derivatives(pieces, cfg, lam, sol.velocities, sol.modes, sol.selection, C,
                                               velocity_dq_at, force_dq_at)
        dv_next = A + cfg.minv @ cfg.J.T @ dlam
        dc = cfg.G @ dlam + C
    else:
        dlam = dc = np.zeros((0, ntheta))
        dv_next = A

    jq = pin.dIntegrate(model, q, dt * v_next, pin.ARG0)
    jv = pin.dIntegrate(model, q, dt * v_next, pin.ARG1)
    dq_next = dt * jv @ dv_next
    dq_next[:, :nv] += jq
    fx = np.vstack([dq_next[:, :2 * nv], dv_next[:, :2 * nv]])
    fu = np.vstack([dq_next[:, 2 * nv:], dv_next[:, 2 * nv:]])
    return StepDerivatives(dlam, dc, fx, fu)


def _velocity_dq(model, data, pieces, q, velocity) -> np.ndarray:
    """d (J(q) velocity) / dq (nc, nv) at fixed velocity (nv,)."""
    out = np.zeros((sum(p.size for p in pieces), model.nv))
    if any(p.moves_with_configuration for p in pieces):
        pin.computeForwardKinematicsDerivatives(model, data, q, velocity, np.zeros(model.nv))
        pin.updateFramePlacements(model, data)
        for p in pieces:
            rows = p.velocity_dq(model, data)
            if rows is not None:
                out[p.rows] = rows
    return out


def _impulse_loads(model, data, pieces, J, w, scale, tau) -> Loads:
    """The pieces' loads of the impulses w / scale (nc,) added to the generalized forces tau (nv,) (data holds
    the joint Jacobians at q where a piece moves with the configuration)."""
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    loads = Loads(tau, fext, [])
    for p in pieces:
        p.add_loads(model, data, J, w, scale, loads)
    return loads


def _turning(loads: Loads, nv: int) -> np.ndarray:
    """sum over the contact terms of J_i^T d f_i / dq (nv, nv): world-fixed forces whose local expression turns
    with the joint frame."""
    out = np.zeros((nv, nv))
    for p_local, f_local, jac_local in loads.terms:
        dlin = skew(f_local) @ jac_local[3:]
        out += jac_local.T @ np.vstack([dlin, skew(p_local) @ dlin])
    return out


def _force_dq(model, data, pieces, cfg, w) -> np.ndarray:
    """d (J(q)^T w) / dq (nv, nv) at fixed w (nc,): the generalised force of world-fixed contact forces w at the
    contact points (joint rows have a constant J). From RNEA's derivative with the forces held in the joint
    frames (RNEA(q, 0, 0, f) = g(q) - sum J_i^T f_i), plus the turning of their local expression."""
    nv = model.nv
    if not any(p.moves_with_configuration for p in pieces):
        return np.zeros((nv, nv))
    zero = np.zeros(nv)
    pin.computeJointJacobians(model, data, cfg.q)
    loads = _impulse_loads(model, data, pieces, cfg.J, w, 1.0, zero)
    with_forces = np.array(pin.computeRNEADerivatives(model, data, cfg.q, zero, zero, loads.fext)[0])
    without = np.array(pin.computeRNEADerivatives(model, data, cfg.q, zero, zero)[0])
    return without - with_forces + _turning(loads, nv)
