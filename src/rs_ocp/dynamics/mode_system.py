"""The mode system of the NCP step: at the modes identified from the PGS solution, solve the mode equations
exactly (``polish``) and differentiate them (``impulse_derivatives``).

With c = G lambda + g (g = J v_free + b) and the velocity rows V of the modes (constraint pieces), the unknowns
lambda (nc,) solve

    B^T c_V(lambda) = 0          r equations: the velocity rows, on the range of J_V (rank r)
    N^T lambda_V = target        k - r equations: the impulses the velocity rows leave free
    F_I(lambda) = 0              the impulse rows of each piece (separated, sliding, inactive)

The impulse rows fixed at a value (lambda_r = target_r: separated contacts, inactive limits, slipping joints)
are known, so the system is solved, and differentiated, for the other (free) impulses only.

N (k, k - r) spans the impulse combinations of the velocity rows that exert no generalised force (J_V^T N = 0):
four coplanar corners of a cube on the ground (the normal rows have rank 3), the internal forces between
sticking corners, a joint's friction and limit rows on the same dof. Those rows determine no velocity, so PGS
returns whatever combination its iterations reach, and v+ is a function of (x, u) only if that part is fixed
by a rule:
- when no sliding friction depends on it, it changes no velocity at all: PGS's own part is kept
  (``target = N^T lambda_pgs``), and the step and its derivatives do not depend on it;
- when a sliding contact's friction depends on it (a cube sliding on four corners: the split of the normal
  impulse sets the friction torque about the vertical), it changes v+, and it is set to zero (``target = 0``):
  lambda_V in the range of J_V, the minimum-norm impulse, which is also the limit of equally stiff compliant
  contacts. Where that would pull a contact (negative normal impulse), the contact is taken as separated.
Velocity rows that J_V cannot reach are solved in the least-squares sense, so the rounding of their targets
(g_V has a part outside the range of J_V only through rounding, or through a genuine misfit that the check
then reports) never enters v+.

The derivative is that of the same system: B^T (G d lambda + C)_V = 0, the impulse rows' own, and for a coupled
selection d (N^T lambda_V) = 0, where N turns with q: with xi = J_V^+ lambda_V, d N^T lambda_V =
-N^T (d J_V xi) (from N^T J_V = 0), whence N^T d lambda_V = N^T (d(J_V xi) / dq) dq.

If the polished solution contradicts its modes (an impulse outside its cone, a velocity row that cannot be
held), the step keeps PGS's impulses, says why (``StepSolution.fallback``) and the derivative is the
least-squares solution of the unselected system.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .constraints import Constraint, ImpulseEquations
from .modes import Mode
from .step_data import Configuration, Selection

# Newton on a mode system has converged where its residual is below this times (1 + max |lambda| + max |c|)
RESIDUAL_ROUNDING = 1e-14
MAX_MODE_SYSTEMS = 24   # the most mode systems one polish solves
# Newton iterations without a fall of max |residual| after which an iterate that contradicts its modes ends the
# mode system (a sliding contact pulling: its cone equation |lambda_T| = mu lambda_N has no root nearby)
STALL_WINDOW = 10


def tolerances(solver_tol: float, lam: np.ndarray) -> tuple[float, float]:
    """(impulse tolerance, velocity tolerance) for telling modes apart, from the NCP solver tolerance."""
    scale = max(1.0, float(np.max(np.abs(lam), initial=0.0)))
    return 1e3 * solver_tol * scale, 1e3 * solver_tol


def identify(pieces: Sequence[Constraint], lam: np.ndarray, c: np.ndarray, solver_tol: float) -> list[list[Mode]]:
    """The modes of every piece (one list per piece) from impulses and constraint velocities (nc,)."""
    lam_tol, vel_tol = tolerances(solver_tol, lam)
    return [p.identify(lam[p.rows], c[p.rows], lam_tol, vel_tol) for p in pieces]


def contradicted(pieces: Sequence[Constraint], lam: np.ndarray, c: np.ndarray, modes: list[list[Mode]],
                 solver_tol: float) -> bool:
    """Whether (lam, c) (nc,) contradicts ``modes`` anywhere, at the tolerances of identify."""
    return _contradicts(pieces, lam, c, modes, *tolerances(solver_tol, lam))


@dataclass
class _Rows:
    """The row types of one mode set: velocity rows V, fixed impulse rows with their targets, the pieces with
    equations of their own (sliding contacts), and the rows not fixed (free, ascending): the unknowns of the
    mode system, since a fixed impulse is known."""

    V: np.ndarray
    fixed: np.ndarray
    target: np.ndarray
    own: list
    free: np.ndarray


def _rows(pieces, lam_ref: np.ndarray, modes) -> _Rows:
    types = [p.row_types(lam_ref[p.rows], m) for p, m in zip(pieces, modes)]
    velocity = np.concatenate([t[0] for t in types])
    fixed = np.concatenate([t[1] for t in types])
    target = np.concatenate([t[2] for t in types])
    own = [(p, m) for p, m, t in zip(pieces, modes, types) if not np.all(t[0] | t[1])]
    return _Rows(np.flatnonzero(velocity), np.flatnonzero(fixed), target[fixed], own, np.flatnonzero(~fixed))


def _own_equations(rows: _Rows, lam, c, G, C=None) -> ImpulseEquations:
    nc = len(lam)
    eqs = [p.sliding_equations(lam, c, m, G, C) for p, m in rows.own]
    if not eqs:
        return ImpulseEquations(np.zeros(0, int), np.zeros(0), np.zeros((0, nc)),
                                None if C is None else np.zeros((0, C.shape[1])))
    return ImpulseEquations(np.concatenate([e.rows for e in eqs]), np.concatenate([e.F for e in eqs]),
                            np.vstack([e.H for e in eqs]), None if C is None else np.vstack([e.R for e in eqs]))


def _sliding_normal_rows(pieces, modes) -> np.ndarray:
    rows = [p.sliding_normal_row(m) for p, m in zip(pieces, modes)]
    return np.array([r for r in rows if r is not None], int)


def _selection(J: np.ndarray, V: np.ndarray, lam_ref: np.ndarray, sliding_normals: np.ndarray) -> Selection:
    k = len(V)
    if k == 0:
        return Selection(V, np.zeros((0, 0)), np.zeros((0, 0)), False, np.zeros(0))
    U, s, Wt = np.linalg.svd(J[V], full_matrices=True)
    rank = int(np.sum(s > 1e-9 * max(float(s.max(initial=0.0)), 1e-300)))
    B, N = U[:, :rank], U[:, rank:]
    coupled = False
    if N.shape[1] and len(sliding_normals):
        positions = np.flatnonzero(np.isin(V, sliding_normals))
        coupled = bool(positions.size) and float(np.abs(N[positions]).max()) > 1e-9
    target = np.zeros(N.shape[1]) if coupled else N.T @ lam_ref[V]
    return Selection(V, B, N, coupled, target, Wt[:rank], s[:rank])


def _system(sel: Selection, rows: _Rows, G: np.ndarray, own: ImpulseEquations) -> np.ndarray:
    """The square matrix of the mode system on the free impulses (n, n), n = len(rows.free):
    [B^T G_V; N^T E_V; dF_own / d lambda], restricted to the free columns (the fixed impulses are known)."""
    free = rows.free
    out = np.zeros((len(free), len(free)))
    r, k = sel.B.shape[1], len(sel.V)
    out[:r] = sel.B.T @ G[np.ix_(sel.V, free)]
    out[r:k][:, np.searchsorted(free, sel.V)] = sel.N.T
    out[k:] = own.H[:, free]
    return out


def _residual(sel: Selection, lam, c, own: ImpulseEquations) -> np.ndarray:
    return np.concatenate([sel.B.T @ c[sel.V], sel.N.T @ lam[sel.V] - sel.target, own.F])


@dataclass
class _Unsolved:
    """A mode system without a solution: why, and Newton's last iterate (lam, c (nc,)) where it ended on one."""

    reason: str
    lam: np.ndarray | None = None
    c: np.ndarray | None = None


def _violations(pieces, lam, c, modes, lam_tol, vel_tol) -> list[list]:
    """Each piece's violations (one entry per unit, None where it holds) of its modes at (lam, c)."""
    return [p.violations(lam[p.rows], c[p.rows], m, lam_tol, vel_tol) for p, m in zip(pieces, modes)]


def _contradicts(pieces, lam, c, modes, lam_tol, vel_tol) -> bool:
    """Whether some unit's mode is violated at (lam, c) (see _violations)."""
    return any(r for piece in _violations(pieces, lam, c, modes, lam_tol, vel_tol) for r in piece)


def _solve_modes(pieces, cfg: Configuration, g: np.ndarray, lam_pgs: np.ndarray, modes, max_newton: int,
                 lam_tol: float, vel_tol: float):
    """Solve the mode system of ``modes`` from lam_pgs: (lam, c, selection), or _Unsolved (one solve without
    sliding contacts, Newton's method with them). Newton gives up once max |residual| has not fallen over
    STALL_WINDOW iterations at impulses that contradict their modes; then, and at its iteration cap, the
    _Unsolved holds its last iterate. A sliding contact's equations have two roots on each slip direction
    (friction against the slip, and along it); where Newton ends on one with friction along the slip, it starts
    once more from that root with those frictions turned against their slip (``Constraint.against_slip``) and
    that solution is taken if it converges."""
    rows = _rows(pieces, lam_pgs, modes)
    sel = _selection(cfg.J, rows.V, lam_pgs, _sliding_normal_rows(pieces, modes))
    lam = lam_pgs.copy()
    lam[rows.fixed] = rows.target   # known: the unknowns are the free impulses
    out = _newton(pieces, cfg, g, rows, sel, lam, modes, 1 if not rows.own else max_newton, lam_tol, vel_tol)
    if isinstance(out, _Unsolved):
        return out
    turned = [p.against_slip(out[0][p.rows], out[1][p.rows], m, vel_tol) for p, m in zip(pieces, modes)]
    if all(t is None for t in turned):
        return out
    start = out[0].copy()
    for p, t in zip(pieces, turned):
        if t is not None:
            start[p.rows] = t
    again = _newton(pieces, cfg, g, rows, sel, start, modes, max_newton, lam_tol, vel_tol)
    return out if isinstance(again, _Unsolved) else again


def _newton(pieces, cfg: Configuration, g: np.ndarray, rows: _Rows, sel: Selection, lam: np.ndarray, modes,
            iterations: int, lam_tol: float, vel_tol: float):
    """Newton's method on the mode system from lam (nc,, changed in place): (lam, c, sel) or _Unsolved (see
    _solve_modes); one iteration is the solve of a linear system."""
    linear = not rows.own
    norms = []
    for _ in range(iterations):
        c = cfg.G @ lam + g
        with np.errstate(divide="ignore", invalid="ignore"):   # an iterate through c_T = 0: caught below
            own = _own_equations(rows, lam, c, cfg.G)
            residual = _residual(sel, lam, c, own)
            system = _system(sel, rows, cfg.G, own)
        if not (np.all(np.isfinite(residual)) and np.all(np.isfinite(system))):
            return _Unsolved("a sliding contact's tangential velocity went through zero")
        norm = np.abs(residual).max(initial=0.0)
        if not linear and len(norms) >= STALL_WINDOW and not norm < norms[-STALL_WINDOW] and _contradicts(
                pieces, lam, c, modes, lam_tol, vel_tol):
            return _Unsolved("Newton on the sliding contacts stalls at impulses that contradict their modes", lam, c)
        norms.append(norm)
        try:
            step = np.linalg.solve(system, residual)
        except np.linalg.LinAlgError:
            return _Unsolved("singular mode system")
        # converged: a step at rounding level, or equations already met to rounding (an ill-conditioned system,
        # e.g. four coplanar feet, leaves steps of 1e-13 that never shrink further)
        at_rounding = norm <= RESIDUAL_ROUNDING * (1.0 + np.abs(lam).max(initial=0.0) + np.abs(c).max(initial=0.0))
        lam[rows.free] -= step
        if not np.all(np.isfinite(lam)):
            return _Unsolved("non-finite mode-system solution")
        if linear or at_rounding or np.abs(step).max(initial=0.0) <= 1e-15 + 1e-13 * np.abs(lam).max(initial=0.0):
            return lam, cfg.G @ lam + g, sel
    return _Unsolved("Newton on the sliding contacts did not converge", lam, cfg.G @ lam + g)


def polish(pieces: Sequence[Constraint], cfg: Configuration, g: np.ndarray, lam_pgs: np.ndarray,
           modes: list[list[Mode]], solver_tol: float, max_newton: int = 60,
           max_solves: int = MAX_MODE_SYSTEMS):
    """Solve the mode system from PGS's impulses lam_pgs (nc,). Returns (lam, c, modes, selection, reason):
    reason '' when lam solves the mode equations of the returned modes and agrees with them, else why PGS's
    impulses are kept (lam, c then PGS's, modes PGS's).

    Where the solution contradicts its modes in a way that releasing a unit can mend (velocity rows that cannot
    all be held: a corner above the plane of the others; a normal impulse that pulls), the releases are tried
    in turn (a contact separates, an active limit's row becomes inactive), at most ``max_solves`` mode
    systems in all: PGS at its iteration cap can leave a corner loaded that should have lifted off."""
    lam_tol, vel_tol = tolerances(solver_tol, lam_pgs)
    c_pgs = cfg.G @ lam_pgs + g
    queue, seen, first_reason = [[list(m) for m in modes]], set(), ""
    while queue and len(seen) < max_solves:
        current = queue.pop(0)
        key = tuple(tuple(m) for m in current)
        if key in seen:
            continue
        seen.add(key)
        out = _solve_modes(pieces, cfg, g, lam_pgs, current, max_newton, lam_tol, vel_tol)
        if isinstance(out, _Unsolved):
            first_reason = first_reason or out.reason
            if out.lam is not None:   # where Newton's iterate contradicts the modes, the mode sets that mend it
                queue += _repaired(pieces, current, _violations(pieces, out.lam, out.c, current, lam_tol, vel_tol))
            queue += _stuck(pieces, current, c_pgs)
            continue
        lam, c, sel = out
        V = sel.V
        if V.size and np.abs(c[V]).max() > vel_tol:
            first_reason = first_reason or "velocity rows that cannot all be held"
            queue += [_released(pieces, current, i, c, vel_tol) for i in _releasable(pieces, current, c, vel_tol)]
            queue += _slipping(pieces, current) + _stuck(pieces, current, c_pgs)
            continue
        reasons = _violations(pieces, lam, c, current, lam_tol, vel_tol)
        if not any(r for piece in reasons for r in piece):
            return lam, c, current, sel, ""
        first_reason = first_reason or "the polished impulse contradicts its modes (" + "; ".join(
            sorted({r for piece in reasons for r in piece if r})) + ")"
        queue += _repaired(pieces, current, reasons) + _stuck(pieces, current, c_pgs)
    return lam_pgs, c_pgs, [list(m) for m in modes], None, first_reason or "no consistent modes found"


def _releasable(pieces, modes, c, vel_tol) -> list[int]:
    """The pieces whose held velocity rows move away (c above vel_tol) and that can let go (a contact's normal
    row, a joint limit's active rows), fastest first."""
    speeds = [(p.release_speed(c[p.rows], m, vel_tol), i) for i, (p, m) in enumerate(zip(pieces, modes))]
    return [i for _, i in sorted(((s, i) for s, i in speeds if s is not None), reverse=True)]


def _stuck(pieces, modes, c) -> list[list[list[Mode]]]:
    """``modes`` with one sliding contact sticking, for each one, slowest first: PGS stopped at its iteration
    cap leaves tangential velocities of 1e-6 where a contact sticks, and the sliding equations then have no
    solution."""
    speeds = [(p.sliding_speed(c[p.rows], m), i) for i, (p, m) in enumerate(zip(pieces, modes))]
    sliding = sorted((s, i) for s, i in speeds if s is not None)
    return [[pieces[i].stuck(m) if j == i else list(m) for j, m in enumerate(modes)] for _, i in sliding]


def _repaired(pieces, modes, reasons) -> list[list[list[Mode]]]:
    """Mode sets that mend the violations: all violated units at once on their first alternative (a cube's
    two pulled corners let go together), then each violated unit on each of its alternatives."""
    def with_units(changes):
        out = [list(m) for m in modes]
        for i, unit, mode in changes:
            out[i][unit] = mode
        return out

    violated = [(i, unit, pieces[i].repairs[r]) for i, piece_reasons in enumerate(reasons)
                for unit, r in enumerate(piece_reasons) if r and r in pieces[i].repairs]
    children = [with_units([(i, unit, alts[0]) for i, unit, alts in violated])] if len(violated) > 1 else []
    children += [with_units([(i, unit, alt)]) for i, unit, alts in violated for alt in alts]
    return children


def _slipping(pieces, modes) -> list[list[list[Mode]]]:
    """``modes`` with one sticking contact sliding, for each one: tangential rows that cannot be held."""
    slipped = [p.slipped(m) for p, m in zip(pieces, modes)]
    return [[new if j == i else list(m) for j, m in enumerate(modes)]
            for i, new in enumerate(slipped) if new is not None]


def _released(pieces, modes, i, c, vel_tol) -> list[list[Mode]]:
    """``modes`` with piece i released: a contact separates, a limit's rows that move away become inactive."""
    new = pieces[i].released(c[pieces[i].rows], modes[i], vel_tol)
    return [new if j == i else list(m) for j, m in enumerate(modes)]


def impulse_derivatives(pieces: Sequence[Constraint], cfg: Configuration, lam: np.ndarray, c: np.ndarray,
                        modes: list[list[Mode]], selection: Selection | None, C: np.ndarray,
                        velocity_dq_at: Callable[[np.ndarray], np.ndarray],
                        force_dq_at: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """d lambda / d theta (nc, ntheta) of the mode system at its solution. ``velocity_dq_at(xi)`` returns
    d (J(q) xi) / dq (nc, nv) at fixed xi (for a coupled selection), ``force_dq_at(w)`` d (J(q)^T w) / dq
    (nv, nv) at fixed w (nc,) (for velocity rows held in the least-squares sense: B^T c_V = 0 is
    J_V^T c_V = 0, whose derivative has the term d J_V^T c_V where c_V is not exactly zero). Without a selection
    (a fallback step), the least-squares solution of the unselected system."""
    nc, nv, ntheta = len(lam), cfg.J.shape[1], C.shape[1]
    rows = _rows(pieces, lam, modes)
    own = _own_equations(rows, lam, c, cfg.G, C)
    if selection is None:
        H, R = np.zeros((nc, nc)), np.zeros((nc, ntheta))
        H[rows.V], R[rows.V] = cfg.G[rows.V], C[rows.V]
        H[rows.fixed, rows.fixed] = 1.0
        H[own.rows], R[own.rows] = own.H, own.R
        return -np.linalg.lstsq(H, R, rcond=None)[0]
    sel = selection
    R = np.zeros((len(rows.free), ntheta))   # the rows of the mode system; the fixed impulses do not move
    r, k = sel.B.shape[1], len(sel.V)
    R[:r] = sel.B.T @ C[sel.V]
    misfit = c[sel.V]
    if r and np.abs(misfit).max() > 1e-13:   # B^T c_V = diag(s)^-1 Wt J_V^T c_V; J_V^T c_V = 0 at the solution
        w = np.zeros(nc)
        w[sel.V] = misfit
        R[:r, :nv] += (sel.Wt / sel.s[:, None]) @ force_dq_at(w)
    if sel.coupled:
        xi = np.linalg.lstsq(cfg.J[sel.V], lam[sel.V], rcond=None)[0]   # lambda_V = J_V xi (in the range)
        R[r:k, :nv] = -sel.N.T @ velocity_dq_at(xi)[sel.V]
    R[k:] = own.R
    dlam = np.zeros((nc, ntheta))
    dlam[rows.free] = -np.linalg.solve(_system(sel, rows, cfg.G, own), R)
    return dlam


def margins(pieces: Sequence[Constraint], lam: np.ndarray, c: np.ndarray, modes: list[list[Mode]],
            dlam: np.ndarray, dc: np.ndarray) -> list[list[float]]:
    """Per piece and unit, the first-order distance in theta = (dq, dv, u) to the nearest boundary of its
    mode: min over its boundary functions of phi / ||d phi / d theta|| (inf where phi does not move)."""
    out = []
    for p, m in zip(pieces, modes):
        b = p.boundaries(lam[p.rows], c[p.rows], m)
        grad = b.A @ dlam[p.rows] + b.Bc @ dc[p.rows]
        norms = np.linalg.norm(grad, axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            dist = np.where(norms > 0, np.maximum(b.phi, 0.0) / norms, np.where(b.phi > 0, np.inf, 0.0))
        units = len(m)
        out.append([float(dist[b.unit == u].min(initial=np.inf)) for u in range(units)])
    return out
