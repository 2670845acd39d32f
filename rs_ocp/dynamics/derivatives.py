"""Exact Jacobians of the NCP time step by implicit differentiation of the identified contact mode.

With lambda held fixed, v+ = v + dt * ABA(q, v, B u + tau_c, f_ext) where joint-space impulses (friction,
limits) enter as generalised forces tau_c = J_c^T lambda_c / dt and contact impulses as world-frame forces
lambda_k / dt at the contact points; their derivative A = d v+ / d(q, v, u) |_lambda comes from
pin.computeABADerivatives plus the term of the contact forces being fixed in the world, not in the joint frame.
The constraint velocity c = J(q) v+ + b(q) then has dc = C d(q, v, u) + G d lambda, and each constraint's mode
gives equations that fix d lambda:

    contact separated (lambda = 0)        d lambda_k = 0
    contact sticking                       d c_k = 0                                  (3 rows)
    contact sliding (cone boundary)        d c_N = 0,  d lambda_T = -mu d lambda_N t - mu lambda_N P d c_T / |c_T|
                                           (t = c_T / |c_T|, P = I - t t^T)
    joint friction stuck / sliding         d c = 0 / d lambda = 0
    joint limit active / inactive          d c = 0 / d lambda = 0

The resulting linear system H d lambda = -R d(q, v, u) is solved in the least-squares sense (lambda need not be
unique when contacts are redundant, v+ is), then d v+ = A + M^-1 J^T d lambda and q+ = integrate(q, dt v+).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:  # pragma: no cover
    from .pinocchio_step import NCPDynamics, StepSolution, _Configuration


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _tolerances(dyn: "NCPDynamics", sol: "StepSolution") -> tuple[float, float]:
    """(impulse tolerance, velocity tolerance) for telling modes apart, from the solver tolerance."""
    scale = max(1.0, float(np.max(np.abs(sol.impulses), initial=0.0)))
    return 1e3 * dyn.tol * scale, 1e3 * dyn.tol


def block_modes(dyn: "NCPDynamics", sol: "StepSolution") -> list[tuple[str, object, int, list[str]]]:
    """Per constraint block: (kind, identity, first row, modes) with one mode per contact or per row."""
    lam_tol, vel_tol = _tolerances(dyn, sol)
    lam, c = sol.impulses, sol.velocities
    out, row = [], 0
    for kind, ident, size in dyn.blocks:
        if kind == "contact":
            if lam[row + 2] <= lam_tol:
                modes = ["separated"]
            elif np.linalg.norm(c[row:row + 2]) > vel_tol:
                modes = ["sliding"]
            else:
                modes = ["sticking"]
        elif kind == "friction":
            modes = ["stuck" if abs(c[r]) <= vel_tol else "sliding" for r in range(row, row + size)]
        else:
            modes = ["active" if lam[r] > lam_tol else "inactive" for r in range(row, row + size)]
        out.append((kind, ident, row, modes))
        row += size
    return out


def identify_modes(dyn: "NCPDynamics", sol: "StepSolution") -> list[tuple[str, str]]:
    """[(constraint name, mode)] in row order."""
    names = []
    for kind, ident, _, modes in block_modes(dyn, sol):
        if kind == "contact":
            names.append((f"contact {ident} ({dyn.contacts[ident].frame})", modes[0]))
        elif kind == "friction":
            dofs = [f"{name}[{i}]" for name in ident for i in range(dyn.model.joints[dyn.model.getJointId(name)].nv)]
            names.extend((f"friction {d}", m) for d, m in zip(dofs, modes))
        else:
            rows = [f"{name} {side}" for side in ("lower", "upper") for name in ident]
            names.extend((f"limit {r}", m) for r, m in zip(rows, modes))
    return names


def step_jacobians(dyn: "NCPDynamics", cfg: "_Configuration", u: np.ndarray, sol: "StepSolution"
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Fx (ndx, ndx) and Fu (ndx, nu) of the step solved in ``sol`` from configuration ``cfg``."""
    model, data, dt = dyn.model, dyn.data, dyn.dt
    nv, nu = model.nv, dyn.nu
    q, v, lam, v_next = cfg.q, cfg.v, sol.impulses, sol.v_next
    ntheta = 2 * nv + nu

    tau = dyn.B @ u
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    contact_terms = []
    if dyn.contacts:
        pin.computeJointJacobians(model, data, q)
    row = 0
    for kind, ident, size in dyn.blocks:
        if kind == "contact":
            jid = dyn.contact_joints[ident]
            f_local = data.oMi[jid].rotation.T @ (lam[row:row + 3] / dt)
            p_local = dyn.contact_offsets[ident].translation
            fext[jid] = fext[jid] + pin.Force(f_local, _skew(p_local) @ f_local)   # (np.cross is ~50 us)
            contact_terms.append((jid, p_local, f_local, pin.getJointJacobian(model, data, jid, pin.LOCAL).copy()))
        else:
            tau = tau + cfg.J[row:row + size].T @ lam[row:row + size] / dt
        row += size

    da_dq, da_dv, _ = pin.computeABADerivatives(model, data, q, v, tau, fext)
    da_dq = np.array(da_dq)
    for jid, p_local, f_local, jac_local in contact_terms:
        # the force is fixed in the world: its local expression turns with the joint frame
        dlin = _skew(f_local) @ jac_local[3:]
        dforce = np.vstack([dlin, _skew(p_local) @ dlin])
        da_dq += cfg.minv @ jac_local.T @ dforce
    A = np.hstack([dt * da_dq, np.eye(nv) + dt * np.asarray(da_dv), dt * cfg.minv @ dyn.B])   # (nv, ntheta)

    if dyn.nc:
        C = np.zeros((dyn.nc, ntheta))
        C[:, :] = cfg.J @ A
        C[:, :nv] += cfg.db_dgap[:, None] * _gap_jacobian(dyn, cfg)
        if dyn.contacts:
            pin.computeForwardKinematicsDerivatives(model, data, q, v_next, np.zeros(nv))
            pin.updateFramePlacements(model, data)
        row = 0
        for kind, ident, size in dyn.blocks:
            if kind == "contact":
                C[row:row + 3, :nv] += _point_velocity_dq(model, data, dyn.contact_frames[ident])
            row += size
        dlam = _impulse_derivatives(dyn, cfg, sol, C)
        dv_next = A + cfg.minv @ cfg.J.T @ dlam
    else:
        dv_next = A

    jq = pin.dIntegrate(model, q, dt * v_next, pin.ARG0)
    jv = pin.dIntegrate(model, q, dt * v_next, pin.ARG1)
    dq_next = dt * jv @ dv_next
    dq_next[:, :nv] += jq
    fx = np.vstack([dq_next[:, :2 * nv], dv_next[:, :2 * nv]])
    fu = np.vstack([dq_next[:, 2 * nv:], dv_next[:, 2 * nv:]])
    return fx, fu


def _point_velocity_dq(model, data, frame_id: int) -> np.ndarray:
    """d (R_f v_f) / dq (3, nv) at fixed v: the world-axes velocity of a frame's origin, differentiated in the
    local frame and rotated (R(q + dq) = R exp([J_ang dq]x)); data must hold the forward kinematics derivatives."""
    dv_dq, _ = pin.getFrameVelocityDerivatives(model, data, frame_id, pin.LOCAL)
    v_local = pin.getFrameVelocity(model, data, frame_id, pin.LOCAL).linear
    jac_local = pin.getFrameJacobian(model, data, frame_id, pin.LOCAL)
    return data.oMf[frame_id].rotation @ (np.asarray(dv_dq)[:3] - _skew(v_local) @ jac_local[3:])


def _gap_jacobian(dyn: "NCPDynamics", cfg: "_Configuration") -> np.ndarray:
    """d gap / dq (nc, nv): the normal row of a contact's velocity Jacobian, the limit rows' own rows."""
    out = np.zeros((dyn.nc, dyn.model.nv))
    row = 0
    for kind, _, size in dyn.blocks:
        if kind == "contact":
            out[row + 2] = cfg.J[row + 2]
        elif kind == "limit":
            out[row:row + size] = cfg.J[row:row + size]
        row += size
    return out


def _impulse_derivatives(dyn, cfg, sol, C) -> np.ndarray:
    """d lambda / d(q, v, u) (nc, ntheta) from the identified modes."""
    nc = dyn.nc
    H = np.zeros((nc, nc))
    R = np.zeros((nc, C.shape[1]))
    lam, c = sol.impulses, sol.velocities
    n_velocity_rows = 0
    for kind, ident, row, modes in block_modes(dyn, sol):
        if kind == "contact":
            rows = slice(row, row + 3)
            if modes[0] == "separated":
                H[rows, rows] = np.eye(3)
            elif modes[0] == "sticking":
                H[rows], R[rows] = cfg.G[rows], C[rows]
                n_velocity_rows += 3
            else:
                n_velocity_rows += 1
                mu = dyn.contacts[ident].mu
                n, tang = row + 2, slice(row, row + 2)
                H[n], R[n] = cfg.G[n], C[n]
                c_t = c[tang]
                norm = np.linalg.norm(c_t)
                t = c_t / norm
                gain = mu * lam[n] / norm * (np.eye(2) - np.outer(t, t))
                H[tang, tang] = np.eye(2)
                H[tang, n] += mu * t
                H[tang] += gain @ cfg.G[tang]
                R[tang] = gain @ C[tang]
        else:
            for r, mode in zip(range(row, row + len(modes)), modes):
                if mode in ("stuck", "active"):
                    H[r], R[r] = cfg.G[r], C[r]
                    n_velocity_rows += 1
                else:
                    H[r, r] = 1.0
    if n_velocity_rows <= dyn.model.nv:
        try:
            return -np.linalg.solve(H, R)
        except np.linalg.LinAlgError:
            pass
    # redundant constraints: lambda is not unique, v+ is; take the least-squares (minimum-norm) derivative
    return -np.linalg.lstsq(H, R, rcond=None)[0]
