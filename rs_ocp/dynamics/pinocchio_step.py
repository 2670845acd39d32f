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
solver. Jacobians: ``derivatives.step_jacobians``.

x = (q, v), nx = nq + nv, ndx = 2 nv; u (nu,) with generalised forces B u.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .._validation import real_number
from .base import Dynamics
from .derivatives import identify_modes, step_jacobians
from .pinocchio_smooth import MultibodyStateSpace, actuation_matrix


@dataclass(frozen=True)
class ContactPoint:
    """A point of a body that touches the ground plane z = ground_height, with Coulomb friction mu.

    frame: an existing frame of the model; offset (3,): the point's position in that frame."""

    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mu: float = 0.5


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


@dataclass
class _Configuration:
    """Everything that depends on (q, v) only, shared by all the controls of one node."""

    q: np.ndarray
    v: np.ndarray
    minv: np.ndarray        # (nv, nv)
    nle: np.ndarray         # (nv,)
    J: np.ndarray           # (nc, nv)
    G: np.ndarray           # (nc, nc) Delassus J M^-1 J^T
    b: np.ndarray           # (nc,) gap law
    db_dgap: np.ndarray     # (nc,) its slope
    delassus: object        # pin.DelassusOperatorDense(G)


@dataclass
class StepSolution:
    """One step: next state, impulses lambda (nc,), constraint velocities c (nc,), solver report."""

    x_next: np.ndarray
    v_next: np.ndarray
    impulses: np.ndarray
    velocities: np.ndarray
    converged: bool
    iterations: int


class NCPDynamics(Dynamics):
    """Non-smooth multibody dynamics of a Pinocchio model (see the module docstring).

    Parameters
    ----------
    model : pin.Model (copied; contact frames are added to the copy).
    dt : time step > 0.
    contacts : ContactPoint list.
    joint_friction : {joint name: dry friction torque/force >= 0 (float, or one value per joint dof)}.
    joint_limits : {joint name: (lower, upper)} for one-dof joints.
    actuated_joints : joint names whose dofs receive the controls (all dofs when None).
    actuation : B (nv, nu), controls to generalised forces; overrides actuated_joints when given.
    baumgarte : gain of the gap law in (0, 1].
    max_recovery_speed : > 0, the fastest a penetration is pushed out (m/s on contacts, the joint's unit / s on
        limits); gap laws with less than half of it are untouched.
    solver : "pgs" or "admm"; tol, max_iter: its settings.
    warm_start : "zero" (every step from lambda = 0: the step is a function of (x, u) alone) or "previous"
        (from the last impulses computed, whatever state they were for: fewer solver iterations in a
        simulation loop, but the result then depends on the call history, within the solver tolerance, and
        near an impact that difference grows; an optimiser that re-evaluates a trajectory can then see another
        cost for the same controls, so it is not the default).
    """

    def __init__(self, model: pin.Model, dt: float, contacts=(), joint_friction: dict | None = None,
                 joint_limits: dict | None = None, actuated_joints: list[str] | None = None,
                 actuation: np.ndarray | None = None,
                 baumgarte: float = 1.0, solver: str = "pgs", tol: float = 1e-10, max_iter: int = 2000,
                 ground_height: float = 0.0, warm_start: str = "zero", max_recovery_speed: float = 0.1):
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
        self._add_contact_frames()
        self.state = MultibodyStateSpace(self.model)
        self.data = self.model.createData()
        self.constraint_models, self.blocks = [], []
        self._build_contacts()
        self._build_joint_friction(joint_friction or {})
        self._build_joint_limits(joint_limits or {})
        self.nc = sum(block[2] for block in self.blocks)
        self._cmodels = pin.StdVec_ConstraintModel()
        for cm in self.constraint_models:
            self._cmodels.append(pin.ConstraintModel(cm))
        self._cdatas = pin.StdVec_ConstraintData()
        for cm in self._cmodels:
            self._cdatas.append(cm.createData())
        self._cmodel_list, self._cdata_list = list(self._cmodels), list(self._cdatas)
        self._solver_name = solver
        self._set_solver(tol, max_iter)
        self._last_impulses = np.zeros(self.nc)
        self._lower = np.tril_indices(self.model.nv, -1)
        self._has_gaps = any(kind in ("contact", "limit") for kind, _, _ in self.blocks)

    # -- construction ---------------------------------------------------------------------------------------
    def _add_contact_frames(self):
        self.contact_frames, self.contact_joints, self.contact_offsets = [], [], []
        for k, contact in enumerate(self.contacts):
            if not isinstance(contact, ContactPoint):
                raise TypeError(f"contacts[{k}] must be a ContactPoint, got {type(contact).__name__}")
            if not self.model.existFrame(contact.frame):
                raise ValueError(f"contacts[{k}]: the model has no frame named {contact.frame!r}")
            offset = np.asarray(contact.offset, dtype=float)
            if offset.shape != (3,) or not np.all(np.isfinite(offset)):
                raise ValueError(f"contacts[{k}].offset must be 3 finite numbers, got {contact.offset!r}")
            real_number(f"contacts[{k}].mu", contact.mu, minimum=0.0)
            parent = self.model.frames[self.model.getFrameId(contact.frame)]
            placement = parent.placement * pin.SE3(np.eye(3), offset)
            fid = self.model.addFrame(pin.Frame(f"contact_{k}_{contact.frame}", parent.parentJoint, 0, placement,
                                                pin.FrameType.OP_FRAME))
            self.contact_frames.append(fid)
            self.contact_joints.append(parent.parentJoint)
            self.contact_offsets.append(placement)

    def _build_contacts(self):
        for k, contact in enumerate(self.contacts):
            cm = pin.PointContactConstraintModel(self.model, 0, pin.SE3.Identity(), self.contact_joints[k],
                                                 self.contact_offsets[k])
            cm.setFriction(float(contact.mu))
            self.constraint_models.append(cm)
            self.blocks.append(("contact", k, 3))

    def _joint(self, kind: str, name: str):
        if not self.model.existJointName(name):
            raise ValueError(f"{kind}: the model has no joint named {name!r}")
        jid = self.model.getJointId(name)
        return jid, self.model.joints[jid]

    def _build_joint_friction(self, joint_friction: dict):
        if not joint_friction:
            return
        ids, lb, ub = pin.StdVec_Index(), [], []
        self.friction_levels = {}
        for name, level in joint_friction.items():
            jid, joint = self._joint("joint_friction", name)
            level = np.broadcast_to(np.asarray(level, dtype=float), (joint.nv,)) if np.ndim(level) <= 1 else None
            if level is None or not np.all(np.isfinite(level)) or np.any(level < 0):
                raise ValueError(f"joint_friction[{name!r}] must be >= 0 (one value or one per dof)")
            ids.append(jid)
            self.friction_levels[name] = level.copy()
        # rows are ordered by joint index inside the constraint
        order = sorted(ids, key=lambda j: self.model.joints[j].idx_v)
        ids = pin.StdVec_Index()
        for jid in order:
            ids.append(jid)
            level = self.friction_levels[self.model.names[jid]]
            lb.extend(-level)
            ub.extend(level)
        cm = pin.JointFrictionConstraintModel(self.model, ids, np.array(lb), np.array(ub))
        cm.setTimeStep(self.dt)
        self.constraint_models.append(cm)
        self.blocks.append(("friction", [self.model.names[j] for j in order], len(lb)))
        self._friction_bounds = self.dt * np.array(ub)

    def _build_joint_limits(self, joint_limits: dict):
        if not joint_limits:
            return
        ids = pin.StdVec_Index()
        lower = np.full(self.model.nq, -np.inf)
        upper = np.full(self.model.nq, np.inf)
        names = []
        for name, bounds in sorted(joint_limits.items(), key=lambda kv: self._joint("joint_limits", kv[0])[1].idx_q):
            jid, joint = self._joint("joint_limits", name)
            if joint.nq != 1 or joint.nv != 1:
                raise ValueError(f"joint_limits[{name!r}]: only one-dof joints are supported")
            lo, hi = (float(b) for b in bounds)
            if not lo < hi:
                raise ValueError(f"joint_limits[{name!r}] must be (lower, upper) with lower < upper")
            ids.append(jid)
            lower[joint.idx_q], upper[joint.idx_q] = lo, hi
            names.append(name)
        self.model.lowerPositionLimit = np.where(np.isfinite(lower), lower, self.model.lowerPositionLimit)
        self.model.upperPositionLimit = np.where(np.isfinite(upper), upper, self.model.upperPositionLimit)
        cm = pin.JointLimitConstraintModel(self.model, ids)
        self.constraint_models.append(cm)
        self.blocks.append(("limit", names, cm.lowerResidualSize() + cm.upperResidualSize()))

    def configure_solver(self, tol: float | None = None, max_iter: int | None = None,
                         warm_start: str | None = None) -> None:
        """Change the NCP solver's tolerance, iteration cap or warm start (e.g. tight and frozen for finite
        differences)."""
        if warm_start is not None:
            if warm_start not in ("previous", "zero"):
                raise ValueError(f"warm_start must be 'previous' or 'zero', got {warm_start!r}")
            self.warm_start = warm_start
        self._set_solver(self.tol if tol is None else real_number("tol", tol, minimum=0.0, strict=True),
                         self._settings.max_iterations if max_iter is None else max_iter)

    def _set_solver(self, tol: float, max_iter: int):
        if self._solver_name == "pgs":
            self._solver = pin.PGSConstraintSolver(self.nc)
            self._settings = pin.PGSSolverSettings()
            self._result = pin.PGSSolverResult()
        else:
            self._solver = pin.ADMMConstraintSolver(self.nc)
            self._settings = pin.ADMMSolverSettings()
            self._result = pin.ADMMSolverResult()
        s = self._settings
        s.solve_ncp = True
        s.max_iterations = int(max_iter)
        for name in ("absolute_feasibility_tol", "relative_feasibility_tol", "absolute_complementarity_tol",
                     "relative_complementarity_tol"):
            setattr(s, name, float(tol))
        self.tol = float(tol)

    # -- shared per-configuration work ----------------------------------------------------------------------
    def configuration(self, x: np.ndarray) -> _Configuration:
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
            return _Configuration(q, v, minv, nle, empty, np.zeros((0, 0)), np.zeros(0), np.zeros(0), None)
        data.q_in = q
        if self.contacts:
            pin.framesForwardKinematics(model, data, q)
        for cm, cd in zip(self._cmodel_list, self._cdata_list):
            cm.calc(model, data, cd)
        jac = np.asarray(pin.getConstraintsJacobian(model, data, self._cmodels, self._cdatas)).reshape(self.nc, nv)
        gap = self._gaps(q) if self._has_gaps else np.zeros(self.nc)
        G = jac @ minv @ jac.T
        G = 0.5 * (G + G.T)
        # a row the model cannot move (a zero Jacobian row, e.g. the lateral direction of a planar leg) has
        # G_ii = 0, on which Gauss-Seidel divides by zero. Any positive diagonal there gives lambda_i = -g_i = 0;
        # it must be the largest one: with a smaller value Pinocchio 4.1's PGS stalled on the cone (2000
        # iterations, a spurious sliding impulse) where the correct impulse is plainly inside it
        diag = np.diag(G)
        scale = float(diag.max(initial=0.0))
        degenerate = diag <= 1e-12 * max(1.0, scale)
        G[degenerate, degenerate] = max(scale, 1.0)
        b, db_dgap = gap_law((self.baumgarte / self.dt) * gap, self.max_recovery_speed)
        return _Configuration(q, v, minv, nle, jac, G, b, (self.baumgarte / self.dt) * db_dgap,
                              pin.DelassusOperatorDense(G))

    def _gaps(self, q) -> np.ndarray:
        """Signed gap per row (nc,): height above the ground on normal rows, distance to the limit on limit
        rows, zero elsewhere (data must hold the frame placements at q)."""
        gap = np.zeros(self.nc)
        row = 0
        for (kind, ident, size), cd in zip(self.blocks, self._cdata_list):
            if kind == "contact":
                gap[row + 2] = self.data.oMf[self.contact_frames[ident]].translation[2] - self.ground_height
            elif kind == "limit":
                gap[row:row + size] = np.asarray(cd.extract().constraint_residual).ravel()[:size]
            row += size
        return gap

    # -- the step ---------------------------------------------------------------------------------------------
    def _impulse_guess(self) -> np.ndarray:
        """The solver's starting impulses (nc,), as ``warm_start`` says."""
        return self._last_impulses if self.warm_start == "previous" else np.zeros(self.nc)

    def solve_step(self, cfg: _Configuration, u: np.ndarray) -> StepSolution:
        """The step from a prepared configuration under control u (nu,)."""
        dt, model = self.dt, self.model
        v_free = cfg.v + dt * cfg.minv @ (self.B @ u - cfg.nle)
        if self.nc == 0:
            lam, converged, iterations = np.zeros(0), True, 0
            v_next = v_free
        else:
            g = cfg.J @ v_free + cfg.b
            self._result.setConstraintImpulseGuess(self._impulse_guess())
            converged = bool(self._solver.solve(cfg.delassus, g, self._cmodels, self._cdatas, self._settings,
                                                self._result))
            lam = np.array(self._result.retrieveConstraintImpulses())
            iterations = int(self._result.iterations)
            if np.all(np.isfinite(lam)):
                self._last_impulses = lam
            v_next = v_free + cfg.minv @ (cfg.J.T @ lam)
        q_next = pin.integrate(model, cfg.q, dt * v_next)
        velocities = cfg.J @ v_next + cfg.b if self.nc else np.zeros(0)
        return StepSolution(np.concatenate([q_next, v_next]), v_next, lam, velocities, converged, iterations)

    def step(self, x, u):
        return self.solve_step(self.configuration(x), u).x_next

    def step_batch(self, x, us):
        cfg = self.configuration(x)
        return np.array([self.solve_step(cfg, u).x_next for u in us])

    def linearize(self, x, u):
        cfg = self.configuration(x)
        sol = self.solve_step(cfg, u)
        fx, fu = step_jacobians(self, cfg, u, sol)
        return sol.x_next, fx, fu

    def linearize_batch(self, x, us):
        cfg = self.configuration(x)
        xs, fxs, fus = [], [], []
        for u in us:
            sol = self.solve_step(cfg, u)
            fx, fu = step_jacobians(self, cfg, u, sol)
            xs.append(sol.x_next)
            fxs.append(fx)
            fus.append(fu)
        return np.array(xs), np.array(fxs), np.array(fus)

    # -- inspection -----------------------------------------------------------------------------------------
    def solution(self, x, u) -> StepSolution:
        """The full step solution at (x, u): impulses, constraint velocities, solver report."""
        return self.solve_step(self.configuration(x), u)

    def modes(self, x, u) -> list[tuple[str, str]]:
        """The identified mode of each constraint at (x, u): [(name, mode)], mode in separated / sticking /
        sliding (contacts), stuck / sliding (joint friction, per dof), active / inactive (limit rows)."""
        return identify_modes(self, self.solution(x, u))
