"""The non-smooth time step: rigid bodies with ground contacts, Coulomb friction, joint dry friction and joint
limits, velocity level, semi-implicit Euler, impulses from the Coulomb NCP solved by Pinocchio's PGS (or ADMM).

    v_free = v + dt M(q)^-1 (B u - nle(q, v))
    find lambda:  c = J(q) v+ + b(q),  v+ = v_free + M^-1 J^T lambda,  lambda in K,  c in K* (De Saxce), c . lambda = 0
    q+ = integrate(q, dt v+)

Rows of lambda, in order: 3 per contact point (tangential x, y, normal z, in world axes; the cone
||lambda_T|| <= mu lambda_N), one per degree of freedom of each joint with dry friction (the box
|lambda| <= F dt), two per joint with limits (lower, upper; lambda >= 0). b is the gap law of ``gap_law``:
y = (baumgarte / dt) * gap for a separated or slightly penetrating row, one law for both signs of the gap so the
step is smooth at rest: a separated contact (gap > 0) may close its gap in one step, a penetrating one is pushed
out. A deep penetration (which the linearised gap lets the curved path of a fast point make) is pushed out no
faster than ``max_recovery_speed``: pushed out at gap / dt, a foot 14 mm in the ground after a 40 rad/s swing
left it at 2.8 m/s and powered a 29 cm Solo-leg jump with energy from nowhere (the cap is PhysX's "max depenetration
velocity"). Every constraint stays in the set all the time; a separated contact gets lambda = 0 from the
solver.

PGS's impulses are then polished (``mode_system.polish``): at the modes they show, the mode equations are
solved to machine precision, and the impulses that no velocity determines (four coplanar corners, internal
forces between sticking contacts) are fixed by a rule, so that the step is a smooth function of (x, u) within
each mode and ``derivatives.step_jacobians`` differentiates that same function. Where no consistent mode set
is found from PGS's impulses (PGS stalled between several solutions of the Coulomb problem, sliding contacts at
the stick/slip boundary), Pinocchio's ADMM is run and the polish tried from its impulses; where that fails too,
the step keeps PGS's impulses and says so (``StepSolution.fallback``); ``mode_report`` gives each constraint's
distance to its mode's boundary.

x = (q, v), nx = nq + nv, ndx = 2 nv; u (nu,) with generalised forces B u.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..validation import flag, positive_int, real_number
from . import mode_system
from .base import BackendDynamics
from .constraints import ContactPoint, JointFriction, JointLimit, PointContact, check_contact, joint_friction_levels
from .derivatives import StepDerivatives, step_jacobians
from .pinocchio_smooth import MultibodyStateSpace, actuation_matrix
from .step_data import Configuration, ContactCounts, StepSolution

SEARCH_ROUND = 8   # the round of the verified early stop after which the polish's whole search is tried, once

__all__ = ["ContactPoint", "NCPDynamics", "StepSolution", "gap_law"]


def gap_law(y: np.ndarray, max_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """b(y) and db/dy for the linear law y = baumgarte * gap / dt (nc,): b = y down to y = -max_speed / 2, then
    -h + h tanh((y + h) / h), h = max_speed / 2, which meets it with the same slope and tends to -max_speed."""
    h = 0.5 * max_speed
    deep = y < -h
    if not deep.any():
        return y, np.ones_like(y)
    b, slope = y.copy(), np.ones_like(y)
    t = np.tanh((y[deep] + h) / h)
    b[deep] = -h + h * t
    slope[deep] = 1.0 - t * t
    return b, slope


_NCP_SOLVERS = {"pgs": (pin.PGSConstraintSolver, pin.PGSSolverSettings, pin.PGSSolverResult),
                "admm": (pin.ADMMConstraintSolver, pin.ADMMSolverSettings, pin.ADMMSolverResult)}


def _ncp_solver(name: str, nc: int, tol: float, max_iter: int) -> tuple:
    """Pinocchio's solver ``name`` ("pgs" or "admm") of the Coulomb NCP (solve_ncp) on nc rows: (solver, its
    settings at tolerance tol and at most max_iter iterations, a result)."""
    solver_type, settings_type, result_type = _NCP_SOLVERS[name]
    settings = settings_type()
    settings.solve_ncp = True
    settings.max_iterations = int(max_iter)
    for attr in ("absolute_feasibility_tol", "relative_feasibility_tol", "absolute_complementarity_tol",
                 "relative_complementarity_tol"):
        setattr(settings, attr, float(tol))
    return solver_type(nc), settings, result_type()


class NCPDynamics(BackendDynamics):
    """Non-smooth multibody dynamics of a Pinocchio model (see the module docstring).

    The constraints are typed pieces (``pieces``: PointContact, JointFriction, JointLimit, in row order); the
    solver's impulses are polished on the mode system of their modes (rs_ocp.dynamics.mode_system), so that the
    step is a smooth function of (x, u) within a mode and its Jacobians are those of the same function.

    Parameters
    ----------
    model : pin.Model (copied; contact frames are added to the copy).
    dt : time step > 0.
    contacts : ContactPoint list.
    joint_friction : {joint name: dry friction torque/force >= 0 (float, or one value per joint dof)}.
    joint_limits : {joint name: (lower, upper)} for one-dof joints; a side at -inf / +inf has no stop.
    actuated_joints : joint names whose dofs receive the controls (all dofs when None).
    actuation : B (nv, nu), controls to generalised forces; overrides actuated_joints when given.
    baumgarte : gain of the gap law in (0, 1].
    max_recovery_speed : > 0, the fastest a penetration is pushed out (m/s on contacts, the joint's unit / s on
        limits); gap laws with less than half of it are untouched.
    solver : "pgs" or "admm" (Pinocchio's solvers of the Coulomb NCP; the compiled backend has PGS only, so
        "admm" runs on the reference); tol, max_iter: its settings.
    verify_every : the verified early stop, every ``verify_every`` PGS iterations short of its tolerance
        (0: never; not for ADMM, whose state a restart would lose): the exact solution at the modes of PGS's
        current impulses is tried (once per mode set; after SEARCH_ROUND rounds, once, the polish's whole
        search), and where it meets every condition of the NCP (the polish's test) PGS stops there; else it
        goes on from where it stopped, as one uninterrupted run would (to rounding). It changes only steps on
        which PGS was still iterating after ``verify_every`` iterations, and those only within the polish's
        tolerance where they were exact (a contact at the stick/slip boundary may change its label); see
        docs/performance.md.
    admm_polish : where the polish finds no exact mode set from PGS's impulses, run Pinocchio's ADMM and try
        the polish from its impulses, once: after SEARCH_ROUND rounds of the verified early stop, where the
        polish's whole search has failed (a step ADMM makes exact ends there instead of at PGS's cap), else at
        the cap (True, the default; False: PGS alone, and such a step keeps PGS's impulses).
    warm_start : "zero" (every step from lambda = 0: the step is a function of (x, u) alone) or "previous"
        (from the last impulses computed, whatever state they were for: fewer solver iterations in a
        simulation loop, but the result then depends on the call history, within the solver tolerance, and
        near an impact that difference grows; an optimiser that re-evaluates a trajectory can then see another
        cost for the same controls, so it is not the default).
    backend : "auto" (default: the compiled core when it is built and can run these settings), "compiled"
        (rs_ocp._core) or "reference" (this module's Python); see rs_ocp.backends.
    """

    backends = ("compiled", "reference")

    def __init__(self, model: pin.Model, dt: float, contacts=(), joint_friction: dict | None = None,
                 joint_limits: dict | None = None, actuated_joints: list[str] | None = None,
                 actuation: np.ndarray | None = None,
                 baumgarte: float = 1.0, solver: str = "pgs", tol: float = 1e-10, max_iter: int = 2000,
                 ground_height: float = 0.0, warm_start: str = "zero", max_recovery_speed: float = 0.1,
                 verify_every: int = 25, admm_polish: bool = True, backend: str = "auto"):
        from ..backends import bind

        self._arguments = dict(model=pin.Model(model), dt=dt, contacts=tuple(contacts), joint_friction=joint_friction,
                               actuated_joints=actuated_joints, actuation=actuation, baumgarte=baumgarte,
                               solver=solver, ground_height=ground_height, max_recovery_speed=max_recovery_speed)
        self.model = pin.Model(model)
        self.dt = real_number("dt", dt, minimum=0.0, strict=True)
        self.baumgarte = real_number("baumgarte", baumgarte, minimum=0.0, strict=True)
        if self.baumgarte > 1.0:
            raise ValueError(f"baumgarte must be in (0, 1], got {baumgarte}")
        self.max_recovery_speed = real_number("max_recovery_speed", max_recovery_speed, minimum=0.0, strict=True)
        self.ground_height = real_number("ground_height", ground_height)
        if solver not in ("pgs", "admm"):
            raise ValueError(f"solver must be 'pgs' or 'admm', got {solver!r}")
        if warm_start not in ("previous", "zero"):
            raise ValueError(f"warm_start must be 'previous' or 'zero', got {warm_start!r}")
        self.warm_start = warm_start
        self.B = actuation_matrix(self.model, actuated_joints) if actuation is None else np.asarray(actuation, float)
        if self.B.ndim != 2 or self.B.shape[0] != self.model.nv:
            raise ValueError(f"actuation must have shape (nv={self.model.nv}, nu), got {self.B.shape}")
        self.nu = self.B.shape[1]
        self.contacts = list(contacts)
        self.pieces = self._contact_pieces()
        self.state = MultibodyStateSpace(self.model)
        self.data = self.model.createData()
        if joint_friction:
            self.pieces.append(JointFriction(self.model, joint_friction_levels(self.model, joint_friction)))
        self.joint_limits: dict[str, tuple[float, float]] = {}   # {joint: (lower, upper)}, as given
        if joint_limits:
            self.pieces.append(JointLimit(self._set_limits(joint_limits)))
        self._cmodels, self._cdatas = pin.StdVec_ConstraintModel(), pin.StdVec_ConstraintData()
        row = 0
        for piece in self.pieces:
            self._cmodels.append(pin.ConstraintModel(piece.bind(self.model, row, self.dt)))
            row += piece.size
        self.nc = row
        for cm in self._cmodels:
            self._cdatas.append(cm.createData())
        self._cmodel_list, self._cdata_list = list(self._cmodels), list(self._cdatas)
        self.solver_name = solver
        self.verify_every = positive_int("verify_every", verify_every, minimum=0)
        self.admm_polish = flag("admm_polish", admm_polish)
        self._set_solver(tol, max_iter)
        self._last_impulses = np.zeros(self.nc)
        self._contact_counts = [0, 0, 0]   # the reference's ContactCounts: steps, at_cap, fallbacks
        self._lower = np.tril_indices(self.model.nv, -1)
        self._has_gaps = any(p.has_gaps for p in self.pieces)
        self.backend = bind(self, backend)

    # -- construction ---------------------------------------------------------------------------------------
    def _contact_pieces(self) -> list:
        pieces = []
        for k, contact in enumerate(self.contacts):
            check_contact(k, contact)
            if not self.model.existFrame(contact.frame):
                raise ValueError(f"contacts[{k}]: the model has no frame named {contact.frame!r}")
            parent = self.model.frames[self.model.getFrameId(contact.frame)]
            placement = parent.placement * pin.SE3(np.eye(3), np.asarray(contact.offset, dtype=float))
            fid = self.model.addFrame(pin.Frame(f"contact_{k}_{contact.frame}", parent.parentJoint, 0, placement,
                                                pin.FrameType.OP_FRAME))
            pieces.append(PointContact(contact, k, fid, parent.parentJoint, placement, self.ground_height))
        return pieces

    @property
    def contact_frames(self) -> list[int]:
        """The frame ids of the contact points, in contact order."""
        return [p.frame_id for p in self.pieces if isinstance(p, PointContact)]

    def _set_limits(self, joint_limits: dict) -> list[str]:
        """Write the limits into the model's position limits (an infinite side: no stop there) and keep them in
        ``joint_limits``; returns the joint names in q order."""
        names = []
        for name in joint_limits:
            if not self.model.existJointName(name):
                raise ValueError(f"joint_limits: the model has no joint named {name!r}")
        lower, upper = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()
        for name, bounds in sorted(joint_limits.items(),
                                   key=lambda kv: self.model.joints[self.model.getJointId(kv[0])].idx_q):
            joint = self.model.joints[self.model.getJointId(name)]
            if joint.nq != 1 or joint.nv != 1:
                raise ValueError(f"joint_limits[{name!r}]: only one-dof joints are supported")
            lo, hi = (float(b) for b in bounds)
            if not lo < hi or np.isnan(lo) or np.isnan(hi) or (np.isinf(lo) and np.isinf(hi)):
                raise ValueError(f"joint_limits[{name!r}] must be (lower, upper) with lower < upper and one of "
                                 f"them finite, got {bounds!r}")
            lower[joint.idx_q], upper[joint.idx_q] = lo, hi
            self.joint_limits[name] = (lo, hi)
            names.append(name)
        self.model.lowerPositionLimit, self.model.upperPositionLimit = lower, upper
        return names

    def with_joint_limits(self, joint_limits: dict) -> "NCPDynamics":
        """The same dynamics (model, contacts, friction, actuation, solver settings as they are now, backend)
        with other joint limits, {joint name: (lower, upper)} as the constructor takes them."""
        return NCPDynamics(**self._arguments, joint_limits=joint_limits, tol=self.tol, max_iter=self.max_iter,
                           warm_start=self.warm_start, verify_every=self.verify_every, admm_polish=self.admm_polish,
                           backend=self.backend.name)

    def configure_solver(self, tol: float | None = None, max_iter: int | None = None,
                         warm_start: str | None = None, verify_every: int | None = None,
                         admm_polish: bool | None = None) -> None:
        """Change the NCP solver's tolerance, iteration cap, warm start, verified early stop (e.g. tight and
        frozen for finite differences) or ADMM's polish where PGS's modes are not exact."""
        if verify_every is not None:
            self.verify_every = positive_int("verify_every", verify_every, minimum=0)
        if admm_polish is not None:
            self.admm_polish = flag("admm_polish", admm_polish)
        if warm_start is not None:
            if warm_start not in ("previous", "zero"):
                raise ValueError(f"warm_start must be 'previous' or 'zero', got {warm_start!r}")
            self.warm_start = warm_start
        self._set_solver(self.tol if tol is None else real_number("tol", tol, minimum=0.0, strict=True),
                         self.max_iter if max_iter is None else max_iter)
        self.backend.refresh()

    def _set_solver(self, tol: float, max_iter: int):
        self._solver, self._settings, self._result = _ncp_solver(self.solver_name, self.nc, tol, max_iter)
        self.tol, self.max_iter = float(tol), int(max_iter)

    # -- shared per-configuration work ----------------------------------------------------------------------
    def configuration(self, x: np.ndarray) -> Configuration:
        """The (q, v)-only quantities of one node."""
        model, data = self.model, self.data
        nq, nv = model.nq, model.nv
        q, v = x[:nq], x[nq:]
        mass = pin.crba(model, data, q, pin.Convention.WORLD).copy()
        mass[self._lower] = mass.T[self._lower]          # crba fills the upper triangle
        minv = np.linalg.inv(mass)
        nle = pin.nonLinearEffects(model, data, q, v)
        if self.nc == 0:
            empty = np.zeros((0, nv))
            return Configuration(q, v, minv, nle, empty, np.zeros((0, 0)), np.zeros(0), np.zeros(0), None)
        data.q_in = q
        if self.contacts:
            pin.framesForwardKinematics(model, data, q)
        for cm, cd in zip(self._cmodel_list, self._cdata_list):
            cm.calc(model, data, cd)
        jac = np.asarray(pin.getConstraintsJacobian(model, data, self._cmodels, self._cdatas)).reshape(self.nc, nv)
        gap = self._gaps() if self._has_gaps else np.zeros(self.nc)
        G = jac @ minv @ jac.T
        G = 0.5 * (G + G.T)
        # a row the model cannot move (a zero Jacobian row, e.g. the lateral direction of a planar leg) has
        # G_ii = 0, on which Gauss-Seidel divides by zero. Any positive diagonal there gives lambda_i = -g_i = 0;
        # it must be the largest one: with a smaller value Pinocchio 4.1's PGS stalled on the cone (2000
        # iterations, a spurious sliding impulse) where the correct impulse is plainly inside it. The mode
        # system uses G itself (that row is then one the selection sets to zero).
        diag = np.diag(G)
        scale = float(diag.max(initial=0.0))
        degenerate = diag <= 1e-12 * max(1.0, scale)
        G_solver = G.copy()
        G_solver[degenerate, degenerate] = max(scale, 1.0)
        b, db_dgap = gap_law((self.baumgarte / self.dt) * gap, self.max_recovery_speed)
        return Configuration(q, v, minv, nle, jac, G, b, (self.baumgarte / self.dt) * db_dgap,
                             pin.DelassusOperatorDense(G_solver), G_solver)

    def _gaps(self) -> np.ndarray:
        """Signed gap per row (nc,): height above the ground on normal rows, distance to the limit on limit
        rows, zero elsewhere (data must hold the frame placements at q)."""
        gap = np.zeros(self.nc)
        for piece, cd in zip(self.pieces, self._cdata_list):
            values = piece.gaps(self.model, self.data, cd)
            if values is not None:
                gap[piece.rows] = values
        return gap

    # -- the step ---------------------------------------------------------------------------------------------
    def _impulse_guess(self) -> np.ndarray:
        """The solver's starting impulses (nc,), as ``warm_start`` says."""
        return self._last_impulses if self.warm_start == "previous" else np.zeros(self.nc)

    def solve_step(self, cfg: Configuration, u: np.ndarray) -> StepSolution:
        """The step from a prepared configuration under control u (nu,): PGS, then the mode system's polish."""
        dt, model = self.dt, self.model
        v_free = cfg.v + dt * cfg.minv @ (self.B @ u - cfg.nle)
        if self.nc == 0:
            q_next = pin.integrate(model, cfg.q, dt * v_free)
            return StepSolution(np.concatenate([q_next, v_free]), v_free, np.zeros(0), np.zeros(0), True, 0)
        g = cfg.J @ v_free + cfg.b
        lam, converged, iterations, modes, selection, fallback = self._contact_impulses(cfg, g)
        counts = self._contact_counts
        counts[0] += 1
        counts[1] += iterations >= self.max_iter
        counts[2] += bool(fallback)
        if np.all(np.isfinite(lam)):
            self._last_impulses = lam
        v_next = v_free + cfg.minv @ (cfg.J.T @ lam)
        q_next = pin.integrate(model, cfg.q, dt * v_next)
        velocities = cfg.J @ v_next + cfg.b
        return StepSolution(np.concatenate([q_next, v_next]), v_next, lam, velocities, converged, iterations,
                            modes, selection is not None, fallback, selection)

    def _contact_impulses(self, cfg: Configuration, g: np.ndarray):
        """The solver in rounds of ``verify_every`` iterations (one round to the cap when 0), the exact solution
        at its current modes tried after each round that ends short of the tolerance (one mode system, a mode
        set once; after round SEARCH_ROUND, once, the polish's whole search and then, with admm_polish, ADMM's),
        taken where it meets every condition of the NCP; at the tolerance or the cap the whole polish (and
        ADMM's, where not tried yet; a stop at the tolerance whose impulses contradict their own modes is not
        taken: PGS goes on where the polish finds nothing exact).
        Returns (lam (nc,), converged, iterations, modes, selection, fallback)."""
        settings, guess, total, checks, tried = self._settings, self._impulse_guess(), 0, 0, None
        every = self.verify_every if self.solver_name == "pgs" else 0   # ADMM's state does not survive a restart
        rescue = self.admm_polish and self.solver_name == "pgs"   # ADMM's, once: at SEARCH_ROUND or the cap
        while True:
            settings.max_iterations = min(every, self.max_iter - total) if every else self.max_iter - total
            self._result.setConstraintImpulseGuess(guess)
            converged = bool(self._solver.solve(cfg.delassus, g, self._cmodels, self._cdatas, settings,
                                                self._result))
            lam = np.array(self._result.retrieveConstraintImpulses())
            iterations = int(self._result.iterations)
            total += iterations
            if not np.all(np.isfinite(lam)):
                return lam, converged, total, [], None, ""
            c = cfg.G @ lam + g
            modes = mode_system.identify(self.pieces, lam, c, self.tol)
            if converged and mode_system.contradicted(self.pieces, lam, c, modes, self.tol):
                # Pinocchio's PGS tests each block's conditions as it updates it, so a later block of the
                # sweep that stops can leave an earlier one violated. The polish's search from there, as at
                # convergence; where it finds no exact modes, PGS goes on (that sweep counted: each such
                # restart is progress towards the cap)
                polished, _, exact_modes, selection, fallback = mode_system.polish(self.pieces, cfg, g, lam, modes,
                                                                                   self.tol)
                if not fallback:
                    return polished, converged, total, exact_modes, selection, ""
                converged, total, guess = False, total + 1, lam
                if total >= self.max_iter:
                    break
                continue
            if converged or total >= self.max_iter or iterations == 0:
                break
            checks += 1
            search = checks == SEARCH_ROUND
            if search or modes != tried:   # a mode set that failed fails again: tried once
                tried = modes
                polished, _, exact_modes, selection, fallback = mode_system.polish(
                    self.pieces, cfg, g, lam, modes, self.tol, max_solves=mode_system.MAX_MODE_SYSTEMS if search else 1)
                if not fallback:
                    return polished, converged, total, exact_modes, selection, ""
            if search and rescue:   # ADMM's rescue here rather than after PGS's run to the cap
                rescue, rescued = False, self._polish_from_admm(cfg, g)
                if rescued is not None:
                    return rescued[0], converged, total, rescued[1], rescued[2], ""
            guess = lam
        polished, _, exact_modes, selection, fallback = mode_system.polish(self.pieces, cfg, g, lam, modes, self.tol)
        rescued = self._polish_from_admm(cfg, g) if fallback and rescue else None
        if rescued is not None:
            return rescued[0], converged, total, rescued[1], rescued[2], ""
        return polished, converged, total, exact_modes, selection, fallback

    def _polish_from_admm(self, cfg: Configuration, g: np.ndarray):
        """Where the polish found no exact mode set from PGS's impulses: Pinocchio's ADMM from zero impulses (at
        most max_iter iterations, on a copy of the node's Delassus operator, which ADMM damps), and the polish
        from ADMM's impulses; ADMM converges where PGS stalls on some of these steps (sliding contacts at the
        stick/slip boundary; started from PGS's impulses it found exact modes on 4 of 16 such quadrotor steps,
        from zero on 12). Returns the exact solution (lam (nc,), modes, selection), or None where ADMM's modes
        are not exact either."""
        solver, settings, result = _ncp_solver("admm", self.nc, self.tol, self.max_iter)
        result.setConstraintImpulseGuess(np.zeros(self.nc))
        solver.solve(pin.DelassusOperatorDense(cfg.G_solver), g, self._cmodels, self._cdatas, settings, result)
        lam_admm = np.array(result.retrieveConstraintImpulses())
        if not np.all(np.isfinite(lam_admm)):
            return None
        start = mode_system.identify(self.pieces, lam_admm, cfg.G @ lam_admm + g, self.tol)
        exact, _, exact_modes, selection, reason = mode_system.polish(self.pieces, cfg, g, lam_admm, start, self.tol)
        return None if reason else (exact, exact_modes, selection)

    def reference_step(self, x, u):
        return self.solve_step(self.configuration(x), u).x_next

    def reference_step_batch(self, x, us):
        cfg = self.configuration(x)
        return np.array([self.solve_step(cfg, u).x_next for u in us])

    def derivatives(self, cfg: Configuration, u: np.ndarray, sol: StepSolution) -> StepDerivatives:
        """The step's derivatives (impulses, constraint velocities, Fx, Fu) at a solved step (reference)."""
        return step_jacobians(self.model, self.data, self.pieces, self.B, self.dt, cfg, u, sol)

    def reference_linearize(self, x, u):
        cfg = self.configuration(x)
        sol = self.solve_step(cfg, u)
        d = self.derivatives(cfg, u, sol)
        return sol.x_next, d.fx, d.fu

    def reference_linearize_batch(self, x, us):
        cfg = self.configuration(x)
        xs, fxs, fus = [], [], []
        for u in us:
            sol = self.solve_step(cfg, u)
            d = self.derivatives(cfg, u, sol)
            xs.append(sol.x_next)
            fxs.append(d.fx)
            fus.append(d.fu)
        return np.array(xs), np.array(fxs), np.array(fus)

    # -- inspection -----------------------------------------------------------------------------------------
    def solution(self, x, u) -> StepSolution:
        """The full step solution at (x, u): impulses, constraint velocities, modes, solver report."""
        return self.backend.solution(x, u)

    def reference_solution(self, x, u) -> StepSolution:
        return self.solve_step(self.configuration(x), u)

    def reference_contact_counts(self) -> ContactCounts | None:
        """The ContactCounts of every step the reference has solved (NCPDynamics.solve_step); None without
        constraints."""
        return ContactCounts(*self._contact_counts) if self.nc else None

    def reference_mode_derivatives(self, x, u) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.configuration(x)
        d = self.derivatives(cfg, u, self.solve_step(cfg, u))
        return d.dlam, d.dc

    def modes(self, x, u) -> list[tuple[str, str]]:
        """The identified mode of each constraint unit at (x, u): [(name, mode)], mode in separated / sticking /
        sliding (contacts), stuck / slipping (joint friction, per dof), active / inactive (limit rows): a Mode
        (rs_ocp.dynamics.modes), which compares equal to its name."""
        return [(name, mode) for name, mode, _ in self.mode_report(x, u)]

    def mode_report(self, x, u) -> list[tuple[str, str, float]]:
        """[(name, mode, margin)] per constraint unit: margin is the first-order distance in (dq, dv, u) (the
        tangent coordinates of x and the control) to the nearest boundary of that unit's mode, from the step's
        derivatives; 0 where the step kept the solver's impulses (``StepSolution.fallback``). A unit whose
        margin is below a perturbation h is ambiguous at that scale: a finite difference of size h may cross
        its boundary, where the step is continuous but not differentiable."""
        if self.nc == 0:
            return []
        sol = self.solution(x, u)
        dlam, dc = self.backend.mode_derivatives(x, u)
        dist = mode_system.margins(self.pieces, sol.impulses, sol.velocities, sol.modes, dlam, dc)
        out = []
        for piece, modes, margins in zip(self.pieces, sol.modes, dist):
            for name, mode, margin in zip(piece.unit_names(self.model), modes, margins):
                out.append((name, mode, margin if sol.polished else 0.0))
        return out
