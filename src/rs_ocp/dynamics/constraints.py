"""The constraint kinds of the NCP time step as typed pieces: each owns its rows of the impulse vector lambda,
the Pinocchio constraint model behind them, their gaps, their modes and their mode equations.

Rows, in the order of the pieces: a PointContact has 3 (tangential x, y and normal z, in world axes), a
JointFriction one per degree of freedom of its joints, a JointLimit one per lower and one per upper limit.

At an identified mode every row is either a *velocity row*, which holds its constraint velocity at zero
(c_r = 0: a sticking contact, the normal row of a sliding contact, a stuck joint, an active limit), or an
*impulse row*, whose impulse obeys an equation of its own, F_r(lambda) = 0:

    separated contact / inactive limit      lambda_r = 0
    sliding contact, tangential rows        lambda_T + mu lambda_N t = 0,   t = c_T / |c_T|
    sliding joint friction                  lambda_r = -F_r dt sign(c_r)

``row_types`` says which rows are velocity rows and which impulse rows are fixed at a value (all but the
sliding contacts' tangential rows); ``sliding_equations`` gives F, dF/dlambda and dF/dtheta at fixed lambda
(theta = (dq, dv, u)) for the rest. rs_ocp.dynamics.mode_system solves and differentiates the whole system.

A mode is one branch of a piecewise-smooth map: ``boundaries`` gives, per unit (a contact, or a row), the
functions phi of (lambda, c) that are positive inside the mode and vanish on its boundary, as linear forms in
(d lambda, d c), so that the distance to the nearest boundary can be estimated from the step's derivatives.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..validation import real_number
from .modes import Mode, Violation


@dataclass(frozen=True)
class ContactPoint:
    """A point of a body that touches the ground plane z = ground_height, with Coulomb friction mu.

    frame: an existing frame of the model; offset (3,): the point's position in that frame."""

    frame: str
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mu: float = 0.5


@dataclass
class ImpulseEquations:
    """The impulse rows of one piece: global row indices (n,), residuals F (n,), dF/dlambda (n, nc) and
    dF/dtheta at fixed lambda (n, ntheta) (None when not asked for)."""

    rows: np.ndarray
    F: np.ndarray
    H: np.ndarray
    R: np.ndarray | None


@dataclass
class Boundaries:
    """Mode-boundary functions of one piece: phi (n,) > 0 inside the mode, with d phi = A d lambda_block +
    Bc d c_block (A, Bc: (n, size)); unit (n,) says which unit (contact or row) each belongs to."""

    phi: np.ndarray
    A: np.ndarray
    Bc: np.ndarray
    unit: np.ndarray


@dataclass
class Loads:
    """Impulses w / scale as the loads of the dynamics: generalized forces tau (nv,), forces on the joints fext
    (pin.StdVec_Force, one per joint, local frame) and, per contact, (p_local (3,), f_local (3,), the joint's
    local Jacobian (6, nv)): its force is fixed in the world, so its local expression turns with the joint."""

    tau: np.ndarray
    fext: object
    terms: list


def skew(w: np.ndarray) -> np.ndarray:
    """The cross-product matrix [w]x (3, 3) of w (3,)."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


class Constraint(ABC):
    """One constraint piece. ``bind`` gives it its first row and builds its Pinocchio constraint model;
    ``repairs`` maps each reason ``violations`` can give to the modes a unit may take instead."""

    kind: str
    size: int
    start: int = 0
    repairs: dict[Violation, tuple[Mode, ...]] = {}
    moves_with_configuration: bool = False   # its rows of J depend on q
    has_gaps: bool = False                   # ``gaps`` gives values

    @property
    def rows(self) -> slice:
        return slice(self.start, self.start + self.size)

    @abstractmethod
    def bind(self, model: pin.Model, start: int, dt: float):
        """Set the first row and return the pin constraint model (its data is created by the caller)."""

    @abstractmethod
    def unit_names(self, model: pin.Model) -> list[str]:
        """One name per mode unit (a contact, or a row)."""

    @abstractmethod
    def identify(self, lam: np.ndarray, c: np.ndarray, lam_tol: float, vel_tol: float) -> list[Mode]:
        """The mode of each unit from this piece's impulses and constraint velocities (size,)."""

    @abstractmethod
    def row_types(self, lam: np.ndarray, modes: list[Mode]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(velocity, fixed, target), each (size,): the rows that hold c_r = 0, the impulse rows fixed at
        lambda_r = target_r in these modes (given this piece's impulses lam); any other row has an equation of
        its own (``sliding_equations``)."""

    def sliding_equations(self, lam: np.ndarray, c: np.ndarray, modes: list[Mode], G: np.ndarray,
                          C: np.ndarray | None) -> ImpulseEquations | None:
        """The equations of the rows that are neither velocity nor fixed rows (lam, c: the full (nc,)
        vectors; G (nc, nc); C (nc, ntheta)); None when there are none."""
        return None

    @abstractmethod
    def violations(self, lam: np.ndarray, c: np.ndarray, modes: list[Mode], lam_tol: float, vel_tol: float
                   ) -> list[Violation | None]:
        """Why the solution (lam, c of this piece) contradicts each unit's mode: a Violation, or None."""

    @abstractmethod
    def boundaries(self, lam: np.ndarray, c: np.ndarray, modes: list[Mode]) -> Boundaries:
        """The mode-boundary functions (see Boundaries) at this piece's (lam, c)."""

    @property
    def units(self) -> int:
        """The number of mode units (a contact, or a row)."""
        return self.size

    def against_slip(self, lam: np.ndarray, c: np.ndarray, modes: list[Mode], vel_tol: float) -> np.ndarray | None:
        """This piece's impulses (size,) with a sliding unit's friction turned against its slip (faster than
        vel_tol), where lam, c (this piece's) has it along the slip; None where there is no such unit."""
        return None

    def sliding_normal_row(self, modes: list[Mode]) -> int | None:
        """The global row whose null-space coefficient couples the mode system to a slip direction (a sliding
        contact's normal row), or None."""
        return None

    # The moves of the mode search (mode_system.polish); c: this piece's constraint velocities (size,)
    def sliding_speed(self, c: np.ndarray, modes: list[Mode]) -> float | None:
        """The tangential speed of a sliding unit (the search may make it stick: ``stuck``), else None."""
        return None

    def stuck(self, modes: list[Mode]) -> list[Mode]:
        """``modes`` with the sliding unit sticking."""
        return list(modes)

    def slipped(self, modes: list[Mode]) -> list[Mode] | None:
        """``modes`` with a sticking unit sliding instead, or None where there is none."""
        return None

    def release_speed(self, c: np.ndarray, modes: list[Mode], vel_tol: float) -> float | None:
        """The fastest held velocity row that moves away (above vel_tol) and can let go, else None."""
        return None

    def released(self, c: np.ndarray, modes: list[Mode], vel_tol: float) -> list[Mode]:
        """``modes`` with the units that move away let go."""
        return list(modes)

    def gaps(self, model: pin.Model, data: pin.Data, cdata) -> np.ndarray | None:
        """Signed gap per row (size,) (data holds the frame placements), or None for a piece without gaps."""
        return None

    def gap_jacobian(self, J: np.ndarray) -> np.ndarray:
        """d gap / dq (size, nv) from this piece's rows of the constraint Jacobian J (size, nv)."""
        return np.zeros_like(J)

    def velocity_dq(self, model: pin.Model, data: pin.Data) -> np.ndarray | None:
        """d (J(q) v) / dq (size, nv) at fixed v, from the forward kinematics derivatives held in data (computed
        at that v); None where J does not depend on q."""
        return None

    @abstractmethod
    def add_to_compiled(self, core, model: pin.Model) -> None:
        """Add this piece's twin (src/core/constraints.hpp) to a compiled step ``core`` (rs_ocp._core.Step)."""

    @abstractmethod
    def add_loads(self, model: pin.Model, data: pin.Data, J: np.ndarray, w: np.ndarray, scale: float,
                  loads: Loads) -> None:
        """Add this piece's impulses w[rows] / scale (w (nc,)) to loads (data holds the joint placements and
        Jacobians at q; J (nc, nv) the constraint Jacobian)."""


class PointContact(Constraint):
    """A ContactPoint against the ground: rows (t_x, t_y, n) in world axes, the Coulomb cone
    ||lambda_T|| <= mu lambda_N. Modes: separated, sticking, sliding."""

    kind = "contact"
    size = 3
    moves_with_configuration = has_gaps = True
    repairs = {Violation.APPROACHING: (Mode.STICKING, Mode.SLIDING),
               Violation.NEGATIVE_NORMAL: (Mode.SEPARATED,),
               Violation.OUTSIDE_CONE: (Mode.SLIDING,),
               Violation.CONTACT_NOT_OPPOSED: (Mode.STICKING,)}

    def __init__(self, contact: ContactPoint, index: int, frame_id: int, joint_id: int, placement: pin.SE3,
                 ground_height: float = 0.0):
        self.contact, self.index, self.ground_height = contact, index, ground_height
        self.mu = float(contact.mu)
        self.frame_id, self.joint_id, self.placement = frame_id, joint_id, placement

    def bind(self, model, start, dt):
        self.start = start
        cm = pin.PointContactConstraintModel(model, 0, pin.SE3.Identity(), self.joint_id, self.placement)
        cm.setFriction(self.mu)
        return cm

    @property
    def units(self):
        return 1

    def unit_names(self, model):
        return [f"contact {self.index} ({self.contact.frame})"]

    def identify(self, lam, c, lam_tol, vel_tol):
        if lam[2] <= lam_tol:
            return [Mode.SEPARATED]
        if np.linalg.norm(lam[:2]) < self.mu * lam[2] - lam_tol:   # inside the cone: it sticks
            return [Mode.STICKING]
        return [Mode.SLIDING if np.linalg.norm(c[:2]) > vel_tol else Mode.STICKING]

    def row_types(self, lam, modes):
        mode = modes[0]
        velocity = np.array({Mode.SEPARATED: [False] * 3, Mode.STICKING: [True] * 3,
                             Mode.SLIDING: [False, False, True]}[mode])
        frictionless = mode == Mode.SLIDING and self.mu == 0.0          # lambda_T = 0
        separated = mode == Mode.SEPARATED
        return velocity, np.array([separated or frictionless] * 2 + [separated]), np.zeros(3)

    def sliding_equations(self, lam, c, modes, G, C):
        """On the cone's boundary, against the slip: |lambda_T| - mu lambda_N = 0 and c_T x lambda_T = 0 (the
        sign, c_T . lambda_T < 0, is checked by ``violations``). This is lambda_T = -mu lambda_N c_T / |c_T|
        without the division by |c_T|, which a slow slip makes ill-conditioned."""
        if modes[0] != Mode.SLIDING or self.mu == 0.0:
            return None
        x, y, n = self.start, self.start + 1, self.start + 2
        norm = np.hypot(lam[x], lam[y])
        H = np.zeros((2, len(lam)))
        H[0, x], H[0, y], H[0, n] = lam[x] / norm, lam[y] / norm, -self.mu
        H[1] = lam[y] * G[x] - lam[x] * G[y]
        H[1, x] -= c[y]
        H[1, y] += c[x]
        F = np.array([norm - self.mu * lam[n], c[x] * lam[y] - c[y] * lam[x]])
        R = None if C is None else np.vstack([np.zeros(C.shape[1]), lam[y] * C[x] - lam[x] * C[y]])
        return ImpulseEquations(np.array([x, y]), F, H, R)

    def violations(self, lam, c, modes, lam_tol, vel_tol):
        mode = modes[0]
        if mode == Mode.SEPARATED:
            return [Violation.APPROACHING if c[2] < -vel_tol else None]
        if lam[2] < -lam_tol:
            return [Violation.NEGATIVE_NORMAL]
        if mode == Mode.STICKING and np.linalg.norm(lam[:2]) > self.mu * lam[2] + lam_tol:
            return [Violation.OUTSIDE_CONE]
        if mode == Mode.SLIDING and not (np.hypot(c[0], c[1]) > vel_tol and lam[:2] @ c[:2] < 0.0):
            return [Violation.CONTACT_NOT_OPPOSED]   # no slip (identify's sticking), or friction not against it
        return [None]

    def against_slip(self, lam, c, modes, vel_tol):
        speed = np.hypot(c[0], c[1])
        if modes[0] != Mode.SLIDING or self.mu == 0.0 or not lam[2] > 0.0 or not speed > vel_tol or \
                lam[:2] @ c[:2] < 0.0:
            return None
        return np.array([-self.mu * lam[2] * c[0] / speed, -self.mu * lam[2] * c[1] / speed, lam[2]])

    def sliding_normal_row(self, modes):
        return self.start + 2 if modes[0] == Mode.SLIDING else None

    def sliding_speed(self, c, modes):
        return float(np.linalg.norm(c[:2])) if modes[0] == Mode.SLIDING else None

    def stuck(self, modes):
        return [Mode.STICKING]

    def slipped(self, modes):
        return [Mode.SLIDING] if modes[0] == Mode.STICKING else None

    def release_speed(self, c, modes, vel_tol):
        return float(c[2]) if modes[0] != Mode.SEPARATED and c[2] > vel_tol else None

    def released(self, c, modes, vel_tol):
        return [Mode.SEPARATED]

    def boundaries(self, lam, c, modes):
        mode = modes[0]
        if mode == Mode.SEPARATED:    # the normal velocity stays positive
            return Boundaries(np.array([c[2]]), np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), np.zeros(1, int))
        phi, A, Bc = [lam[2]], [[0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0]]
        if mode == Mode.STICKING:     # inside the cone: mu lambda_N - |lambda_T| > 0
            norm = np.linalg.norm(lam[:2])
            direction = lam[:2] / norm if norm > 0 else np.zeros(2)
            phi.append(self.mu * lam[2] - norm)
            A.append([-direction[0], -direction[1], self.mu])
            Bc.append([0.0, 0.0, 0.0])
        else:                      # sliding: the tangential velocity stays away from zero
            norm = np.linalg.norm(c[:2])
            phi.append(norm)
            A.append([0.0, 0.0, 0.0])
            Bc.append([c[0] / norm, c[1] / norm, 0.0])
        return Boundaries(np.array(phi), np.array(A), np.array(Bc), np.zeros(2, int))

    def gaps(self, model, data, cdata):
        return np.array([0.0, 0.0, data.oMf[self.frame_id].translation[2] - self.ground_height])

    def gap_jacobian(self, J):
        out = np.zeros_like(J)
        out[2] = J[2]
        return out

    def velocity_dq(self, model, data):
        """d (R_f v_f) / dq (3, nv): the world-axes velocity of the frame's origin, differentiated in the local
        frame and rotated (R(q + dq) = R exp([J_ang dq]x))."""
        dv_dq, _ = pin.getFrameVelocityDerivatives(model, data, self.frame_id, pin.LOCAL)
        v_local = pin.getFrameVelocity(model, data, self.frame_id, pin.LOCAL).linear
        jac_local = pin.getFrameJacobian(model, data, self.frame_id, pin.LOCAL)
        return data.oMf[self.frame_id].rotation @ (np.asarray(dv_dq)[:3] - skew(v_local) @ jac_local[3:])

    def add_to_compiled(self, core, model):
        core.add_contact(self.joint_id, self.frame_id, self.placement.homogeneous, self.mu, self.ground_height)

    def add_loads(self, model, data, J, w, scale, loads):
        """The force w / scale, fixed in the world, as a force at the parent joint's origin in its frame."""
        f_local = data.oMi[self.joint_id].rotation.T @ (w[self.rows] / scale)
        p_local = self.placement.translation
        loads.fext[self.joint_id] = loads.fext[self.joint_id] + pin.Force(f_local, skew(p_local) @ f_local)
        loads.terms.append((p_local, f_local, pin.getJointJacobian(model, data, self.joint_id, pin.LOCAL).copy()))


class _RowPiece(Constraint):
    """A piece on joints whose mode units are its rows and whose rows of J are constant (joint friction, joint
    limits)."""

    row_labels: list[str]

    def unit_names(self, model):
        return list(self.row_labels)

    def add_loads(self, model, data, J, w, scale, loads):
        """Through its constant rows of J, as the generalized forces J^T w / scale."""
        loads.tau = loads.tau + J[self.rows].T @ w[self.rows] / scale

    def _row_types(self, modes, held_mode: str, target: np.ndarray):
        held = np.array([m == held_mode for m in modes])
        return held, ~held, target


class JointFriction(_RowPiece):
    """Dry friction F (one value per dof) on a set of joints: |lambda_r| <= F_r dt. Modes per row: stuck,
    slipping."""

    kind = "friction"
    repairs = {Violation.BEYOND_FRICTION: (Mode.SLIPPING,),
               Violation.JOINT_NOT_OPPOSED: (Mode.STUCK,)}

    def __init__(self, model: pin.Model, levels: dict[str, np.ndarray]):
        order = sorted(levels, key=lambda name: model.joints[model.getJointId(name)].idx_v)
        self.joint_names = order
        self.levels = np.concatenate([levels[name] for name in order])
        self.size = len(self.levels)
        self.row_labels = [f"friction {name}[{i}]" for name in order
                           for i in range(model.joints[model.getJointId(name)].nv)]

    def bind(self, model, start, dt):
        self.start = start
        self.bound = dt * self.levels
        ids = pin.StdVec_Index()
        for name in self.joint_names:
            ids.append(model.getJointId(name))
        cm = pin.JointFrictionConstraintModel(model, ids, -self.levels, self.levels)
        cm.setTimeStep(dt)
        return cm

    def add_to_compiled(self, core, model):
        core.add_friction([model.getJointId(n) for n in self.joint_names], self.levels)

    def identify(self, lam, c, lam_tol, vel_tol):
        # inside the box it is stuck whatever residual velocity the solver left; on its edge, moving, it slides
        return [Mode.SLIPPING if abs(lam_r) >= bound - lam_tol and abs(c_r) > vel_tol else Mode.STUCK
                for lam_r, c_r, bound in zip(lam, c, self.bound)]

    def row_types(self, lam, modes):
        # a sliding row is on the edge of the box the solver's impulse chose: lambda = F dt sign(lambda)
        return self._row_types(modes, Mode.STUCK, self.bound * np.sign(lam))

    def violations(self, lam, c, modes, lam_tol, vel_tol):
        out = []
        for lam_r, c_r, bound, mode in zip(lam, c, self.bound, modes):
            if mode == Mode.STUCK and abs(lam_r) > bound + lam_tol:
                out.append(Violation.BEYOND_FRICTION)
            elif mode == Mode.SLIPPING and not (abs(c_r) > vel_tol and c_r * lam_r < 0.0):
                out.append(Violation.JOINT_NOT_OPPOSED)
            else:
                out.append(None)
        return out

    def boundaries(self, lam, c, modes):
        n = self.size
        phi, A, Bc = np.empty(n), np.zeros((n, n)), np.zeros((n, n))
        for r, mode in enumerate(modes):
            if mode == Mode.STUCK:        # inside the box
                phi[r] = self.bound[r] - abs(lam[r])
                A[r, r] = -np.sign(lam[r])
            else:                      # still moving the same way
                phi[r] = abs(c[r])
                Bc[r, r] = np.sign(c[r])
        return Boundaries(phi, A, Bc, np.arange(n))


class JointLimit(_RowPiece):
    """Position limits (lower, upper) of one-dof joints: one row per finite lower and per finite upper limit,
    lambda >= 0 on each. Modes per row: active, inactive."""

    kind = "limit"
    has_gaps = True
    repairs = {Violation.NEGATIVE_LIMIT: (Mode.INACTIVE,), Violation.CROSSED: (Mode.ACTIVE,)}

    def __init__(self, names: list[str]):
        self.joint_names = list(names)

    def bind(self, model, start, dt):
        self.start = start
        ids = pin.StdVec_Index()
        for name in self.joint_names:
            ids.append(model.getJointId(name))
        cm = pin.JointLimitConstraintModel(model, ids)
        self.size = cm.lowerResidualSize() + cm.upperResidualSize()
        sides = (("lower", model.lowerPositionLimit), ("upper", model.upperPositionLimit))
        self.row_labels = [f"limit {name} {side}" for side, limit in sides for name in self.joint_names
                           if np.isfinite(limit[model.joints[model.getJointId(name)].idx_q])]
        if len(self.row_labels) != self.size:
            raise RuntimeError(f"{len(self.row_labels)} limit rows labelled, Pinocchio has {self.size}")
        return cm

    def add_to_compiled(self, core, model):
        core.add_limits([model.getJointId(n) for n in self.joint_names])

    def identify(self, lam, c, lam_tol, vel_tol):
        return [Mode.ACTIVE if lam_r > lam_tol else Mode.INACTIVE for lam_r in lam]

    def row_types(self, lam, modes):
        return self._row_types(modes, Mode.ACTIVE, np.zeros(self.size))

    def violations(self, lam, c, modes, lam_tol, vel_tol):
        out = []
        for lam_r, c_r, mode in zip(lam, c, modes):
            if mode == Mode.ACTIVE and lam_r < -lam_tol:
                out.append(Violation.NEGATIVE_LIMIT)
            elif mode == Mode.INACTIVE and c_r < -vel_tol:
                out.append(Violation.CROSSED)
            else:
                out.append(None)
        return out

    def release_speed(self, c, modes, vel_tol):
        held = [c_r for c_r, mode in zip(c, modes) if mode == Mode.ACTIVE]
        return float(max(held)) if held and max(held) > vel_tol else None

    def released(self, c, modes, vel_tol):
        return [Mode.INACTIVE if mode == Mode.ACTIVE and c_r > vel_tol else mode for c_r, mode in zip(c, modes)]

    def boundaries(self, lam, c, modes):
        n = self.size
        phi, A, Bc = np.empty(n), np.zeros((n, n)), np.zeros((n, n))
        for r, mode in enumerate(modes):
            if mode == Mode.ACTIVE:
                phi[r], A[r, r] = lam[r], 1.0
            else:
                phi[r], Bc[r, r] = c[r], 1.0
        return Boundaries(phi, A, Bc, np.arange(n))

    def gaps(self, model, data, cdata):
        return np.asarray(cdata.extract().constraint_residual).ravel()[:self.size].copy()

    def gap_jacobian(self, J):
        return J.copy()


def joint_friction_levels(model: pin.Model, joint_friction: dict) -> dict[str, np.ndarray]:
    """{joint name: level (nv_joint,)} from a user's {joint name: float or one value per dof}, checked."""
    out = {}
    for name, level in joint_friction.items():
        if not model.existJointName(name):
            raise ValueError(f"joint_friction: the model has no joint named {name!r}")
        joint = model.joints[model.getJointId(name)]
        values = np.broadcast_to(np.asarray(level, dtype=float), (joint.nv,)) if np.ndim(level) <= 1 else None
        if values is None or not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError(f"joint_friction[{name!r}] must be >= 0 (one value or one per dof)")
        out[name] = values.copy()
    return out


def check_contact(k: int, contact) -> None:
    """Raise naming contacts[k] when it is not a valid ContactPoint (the frame is checked against the model)."""
    if not isinstance(contact, ContactPoint):
        raise TypeError(f"contacts[{k}] must be a ContactPoint, got {type(contact).__name__}")
    offset = np.asarray(contact.offset, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"contacts[{k}].offset must be 3 finite numbers, got {contact.offset!r}")
    real_number(f"contacts[{k}].mu", contact.mu, minimum=0.0)
