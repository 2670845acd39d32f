"""Constraints of an optimal control problem, declared once on the Problem and taken by both solvers.

A constraint is an inequality g(x, u) <= 0 or an equality h(x, u) = 0 of ``dim`` rows, on the running nodes
(a *path* constraint) or on the final state x_N (a *terminal* one, called with u = None). ``value(x, u)``
returns its rows (dim,), ``jacobians(x, u)`` their derivatives in the tangent space, (gx (dim, ndx),
gu (dim, nu)), gu None for a constraint of the state alone (``uses_control`` False, every terminal one).

Which nodes a path constraint binds: those of ``nodes`` when given (indices in 0..N-1), else every running
node 0..N-1 for one that uses the control, and the states x_1..x_N for one of the state alone (x_0 is
given: it is checked once, when the problem is built, and a start that violates it is refused).

Under smoothing the solvers bind them on the trajectory they optimise: Ipopt on the NLP's shooting states
(x_t of the multiple-shooting variables, rs_ocp.solvers.multiple_shooting), DDP on its nominal rollout of
the smoothed dynamics (an augmented-Lagrangian term of its cost, rs_ocp.solvers.augmented_lagrangian). The
Result reports ``max_violation`` on the true rollout of the returned controls, the motion the user runs,
and a constrained problem's success requires it to be at most ``Problem.constraint_tol``.

Ready-made pieces: StateBound (bounds on named state components), StateEquality (components fixed at the
end or at chosen nodes), JointVelocityBound, FramePositionBound (a frame's height or any axis),
FramePositionEquality and FrameVelocityEquality (a frame's terminal position and linear velocity), and
FunctionConstraint for a user's own g or h with its Jacobians.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
import pinocchio as pin

from .validation import as_finite_array

KINDS = ("inequality", "equality")
CONSTRAINTS_MET = ", every constraint met to Problem.constraint_tol on the true rollout"   # for descriptions


class Constraint:
    """Base class (see the module docstring): ``kind``, ``dim``, ``terminal``, ``nodes`` (None: the default
    nodes), ``uses_control``, ``name``, and ``value`` / ``jacobians``."""

    kind: str = "inequality"
    dim: int
    terminal: bool = False
    nodes: tuple[int, ...] | None = None
    uses_control: bool = False
    name: str = "constraint"
    ndx: int

    def value(self, x: np.ndarray, u: np.ndarray | None) -> np.ndarray:
        raise NotImplementedError

    def jacobians(self, x: np.ndarray, u: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def bound_nodes(self, horizon: int) -> list[int]:
        """The node indices t it binds (x_t, u_t): [horizon] for a terminal constraint (x_N)."""
        if self.terminal:
            return [horizon]
        if self.nodes is not None:
            return list(self.nodes)
        return list(range(horizon)) if self.uses_control else list(range(1, horizon + 1))

    def violation(self, values: np.ndarray) -> np.ndarray:
        """How far rows ``values`` are from satisfied: max(g, 0) or |h|, elementwise."""
        return np.abs(values) if self.kind == "equality" else np.maximum(values, 0.0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name})"


def _check_kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    return kind


def _check_nodes(nodes) -> tuple[int, ...] | None:
    if nodes is None:
        return None
    out = tuple(int(t) for t in np.atleast_1d(np.asarray(nodes)))
    if not out or any(t < 0 for t in out) or len(set(out)) != len(out):
        raise ValueError(f"nodes must be distinct node indices >= 0, got {nodes!r}")
    return out


class FunctionConstraint(Constraint):
    """A user's own constraint: ``fn(x, u) -> (dim,)`` and ``jac(x, u) -> (gx (dim, ndx), gu (dim, nu))``
    (u None on a terminal one; gu None when it does not use the control), an "inequality" fn <= 0 or an
    "equality" fn = 0."""

    def __init__(self, fn: Callable, jac: Callable, dim: int, ndx: int, kind: str = "inequality",
                 terminal: bool = False, nodes=None, uses_control: bool = True, name: str = "function"):
        if not callable(fn) or not callable(jac):
            raise TypeError("fn and jac must be callables (x, u) -> values, (x, u) -> (gx, gu)")
        self.fn, self.jac, self.dim, self.ndx = fn, jac, int(dim), int(ndx)
        self.kind, self.terminal, self.nodes = _check_kind(kind), bool(terminal), _check_nodes(nodes)
        self.uses_control, self.name = bool(uses_control) and not terminal, name

    def value(self, x, u):
        return np.asarray(self.fn(x, u), float)

    def jacobians(self, x, u):
        gx, gu = self.jac(x, u)
        return np.asarray(gx, float), None if gu is None or not self.uses_control else np.asarray(gu, float)


def _tangent_index(state, i: int) -> int:
    """The tangent coordinate of state component x[i], or ValueError when it has none of its own (a free
    flyer's position or orientation: bound a frame's position instead)."""
    if not 0 <= i < state.nx:
        raise ValueError(f"components: index {i} is not a state component (nx = {state.nx})")
    model = getattr(state, "model", None)
    if model is None:
        return i
    if i >= model.nq:
        return model.nv + i - model.nq
    for joint in model.joints[1:]:
        if joint.idx_q <= i < joint.idx_q + joint.nq:
            if joint.nq != joint.nv:
                raise ValueError(f"components: x[{i}] is a coordinate of joint type {joint.shortname()}, which "
                                 f"has no tangent direction of its own; bound a frame's position "
                                 f"(FramePositionBound) instead")
            return joint.idx_v + i - joint.idx_q
    raise ValueError(f"components: x[{i}] belongs to no joint")


def _components(state, components, state_names) -> list[int]:
    out = []
    for c in np.atleast_1d(np.asarray(components, dtype=object)):
        if isinstance(c, str):
            if state_names is None or c not in state_names:
                raise ValueError(f"components: no state named {c!r} (names: {state_names})")
            c = state_names.index(c)
        out.append(int(c))
    if not out or len(set(out)) != len(out):
        raise ValueError(f"components must be distinct state indices or names, got {components!r}")
    return out


class StateBound(Constraint):
    """lower <= x[i] <= upper for state components i (indices of x or names from ``state_names``); bounds
    (k,) or scalars, +-inf where a side is free. Rows: x_i - upper for finite uppers, lower - x_i for finite
    lowers. On the states x_1..x_N unless ``nodes`` or ``terminal`` say otherwise."""

    def __init__(self, state, components, lower=-np.inf, upper=np.inf, *, state_names=None, terminal=False,
                 nodes=None, name: str | None = None):
        idx = _components(state, components, state_names)
        lo = np.broadcast_to(np.asarray(lower, float), (len(idx),)).copy()
        hi = np.broadcast_to(np.asarray(upper, float), (len(idx),)).copy()
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError(f"lower, upper: bounds must not be NaN, got lower={lo}, upper={hi}")
        if np.any(lo > hi):
            raise ValueError(f"lower must be <= upper, got lower={lo}, upper={hi}")
        self.components, self.lower, self.upper = idx, lo, hi
        self._tangent = [_tangent_index(state, i) for i in idx]
        self._upper_rows = [k for k in range(len(idx)) if np.isfinite(hi[k])]
        self._lower_rows = [k for k in range(len(idx)) if np.isfinite(lo[k])]
        self.dim = len(self._upper_rows) + len(self._lower_rows)
        if self.dim == 0:
            raise ValueError("lower, upper: every bound is infinite; give at least one finite bound")
        self.ndx = state.ndx
        self.terminal, self.nodes = bool(terminal), _check_nodes(nodes)
        self.name = name or f"{', '.join(map(str, idx))} in [{lo}, {hi}]"

    def value(self, x, u):
        xi = np.asarray(x)[self.components]
        return np.concatenate([xi[self._upper_rows] - self.upper[self._upper_rows],
                               self.lower[self._lower_rows] - xi[self._lower_rows]])

    def jacobians(self, x, u):
        gx = np.zeros((self.dim, self.ndx))
        rows = [(k, 1.0) for k in self._upper_rows] + [(k, -1.0) for k in self._lower_rows]
        for r, (k, sign) in enumerate(rows):
            gx[r, self._tangent[k]] = sign
        return gx, None


class StateEquality(Constraint):
    """x[i] = values for state components i (indices or names); terminal (x_N) unless ``nodes`` are given."""

    kind = "equality"

    def __init__(self, state, components, values, *, state_names=None, nodes=None, name: str | None = None):
        idx = _components(state, components, state_names)
        self.components = idx
        self.values = as_finite_array("values", np.broadcast_to(np.asarray(values, float), (len(idx),)), (len(idx),))
        self._tangent = [_tangent_index(state, i) for i in idx]
        self.dim, self.ndx = len(idx), state.ndx
        self.nodes = _check_nodes(nodes)
        self.terminal = self.nodes is None
        self.name = name or f"x{idx} = {self.values}"

    def value(self, x, u):
        return np.asarray(x)[self.components] - self.values

    def jacobians(self, x, u):
        gx = np.zeros((self.dim, self.ndx))
        gx[np.arange(self.dim), self._tangent] = 1.0
        return gx, None


def JointVelocityBound(state, limit: float, joints: Sequence[str] | None = None, **kwargs) -> StateBound:
    """|v_j| <= limit for the velocity of each named joint (all the model's, when None) of a multibody state
    (rs_ocp.MultibodyStateSpace): a StateBound on the velocity components."""
    model = getattr(state, "model", None)
    if model is None:
        raise TypeError("state must be a multibody state (rs_ocp.MultibodyStateSpace) to bound joint velocities")
    if not (np.isfinite(limit) and limit > 0):
        raise ValueError(f"limit must be a positive finite number, got {limit!r}")
    names = list(model.names)[1:] if joints is None else list(joints)
    components = []
    for name in names:
        if not model.existJointName(name):
            raise ValueError(f"joints: the model has no joint named {name!r}")
        joint = model.joints[model.getJointId(name)]
        components += [model.nq + joint.idx_v + k for k in range(joint.nv)]
    return StateBound(state, components, -limit, limit, name=kwargs.pop("name", f"|v| <= {limit:g}"), **kwargs)


class _Frame:
    """A frame of a Pinocchio model and its kinematics at a configuration."""

    def __init__(self, model: pin.Model, frame: str):
        if not model.existFrame(frame):
            raise ValueError(f"frame: the model has no frame named {frame!r}")
        self.model, self.data, self.frame_id = model, model.createData(), model.getFrameId(frame)

    def position_and_jacobian(self, q):
        """p (3,) in the world and d p / d q (3, nv) in the tangent space."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q)
        p = pin.updateFramePlacement(model, data, self.frame_id).translation.copy()
        jac = pin.computeFrameJacobian(model, data, q, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        return p, np.asarray(jac)[:3]


_AXES = {"x": 0, "y": 1, "z": 2}


class FramePositionBound(Constraint):
    """lower <= p_frame(q)[axis] <= upper (a frame's height for axis "z"), on x_1..x_N unless ``nodes`` or
    ``terminal`` say otherwise; x = (q, v) of ``model``."""

    def __init__(self, model: pin.Model, frame: str, lower=-np.inf, upper=np.inf, axis: str = "z", *,
                 terminal=False, nodes=None):
        if axis not in _AXES:
            raise ValueError(f"axis must be one of {tuple(_AXES)}, got {axis!r}")
        self.frame, self.axis = _Frame(model, frame), _AXES[axis]
        lo, hi = float(lower), float(upper)
        if np.isnan(lo) or np.isnan(hi):
            raise ValueError(f"lower, upper: bounds must not be NaN, got lower={lo}, upper={hi}")
        if lo > hi:
            raise ValueError(f"lower must be <= upper, got lower={lo}, upper={hi}")
        self.lower, self.upper = lo, hi
        self._signs = [s for s, b in ((1.0, hi), (-1.0, lo)) if np.isfinite(b)]
        if not self._signs:
            raise ValueError("lower, upper: both bounds are infinite; give at least one finite bound")
        self.dim, self.ndx, self.nq = len(self._signs), 2 * model.nv, model.nq
        self.terminal, self.nodes = bool(terminal), _check_nodes(nodes)
        self.name = f"{lo:g} <= {frame}.{axis} <= {hi:g}"

    def value(self, x, u):
        p, _ = self.frame.position_and_jacobian(x[:self.nq])
        return np.array([s * p[self.axis] - (self.upper if s > 0 else -self.lower) for s in self._signs])

    def jacobians(self, x, u):
        _, jac = self.frame.position_and_jacobian(x[:self.nq])
        gx = np.zeros((self.dim, self.ndx))
        for r, s in enumerate(self._signs):
            gx[r, :jac.shape[1]] = s * jac[self.axis]
        return gx, None


class FramePositionEquality(Constraint):
    """p_frame(q_N)[axes] = target[axes] at the final state (or at ``nodes``); axes a subset of "xyz"."""

    kind = "equality"

    def __init__(self, model: pin.Model, frame: str, target, axes: str = "xyz", *, nodes=None):
        if not axes or any(a not in _AXES for a in axes) or len(set(axes)) != len(axes):
            raise ValueError(f"axes must be distinct letters of 'xyz', got {axes!r}")
        self.frame, self.rows = _Frame(model, frame), [_AXES[a] for a in axes]
        self.target = as_finite_array("target", target, (3,))
        self.dim, self.ndx, self.nq = len(self.rows), 2 * model.nv, model.nq
        self.nodes = _check_nodes(nodes)
        self.terminal = self.nodes is None
        self.name = f"{frame}.{axes} = {self.target[self.rows]}"

    def value(self, x, u):
        p, _ = self.frame.position_and_jacobian(x[:self.nq])
        return (p - self.target)[self.rows]

    def jacobians(self, x, u):
        _, jac = self.frame.position_and_jacobian(x[:self.nq])
        gx = np.zeros((self.dim, self.ndx))
        gx[:, :jac.shape[1]] = jac[self.rows]
        return gx, None


class FrameVelocityEquality(Constraint):
    """The linear velocity of a frame's origin in the world, at the final state (or at ``nodes``), equal to
    ``target`` (3,) (zero: at rest)."""

    kind = "equality"

    def __init__(self, model: pin.Model, frame: str, target=None, *, nodes=None):
        self.frame = _Frame(model, frame)
        self.target = np.zeros(3) if target is None else as_finite_array("target", target, (3,))
        self.dim, self.ndx, self.nq, self.nv = 3, 2 * model.nv, model.nq, model.nv
        self.nodes = _check_nodes(nodes)
        self.terminal = self.nodes is None
        self.name = f"{frame} velocity = {self.target}"

    def _kinematics(self, x, derivatives: bool = False):
        """(R (3, 3) the frame's rotation, v_l (3,) its origin's linear velocity in the frame); with
        ``derivatives``, the kinematic derivatives computed too."""
        f = self.frame
        q, v = x[:self.nq], x[self.nq:]
        if derivatives:
            pin.computeForwardKinematicsDerivatives(f.model, f.data, q, v, np.zeros(self.nv))
        else:
            pin.forwardKinematics(f.model, f.data, q, v)
        pin.updateFramePlacements(f.model, f.data)
        local = pin.getFrameVelocity(f.model, f.data, f.frame_id, pin.ReferenceFrame.LOCAL).linear.copy()
        return f.data.oMf[f.frame_id].rotation.copy(), local

    def value(self, x, u):
        rotation, local = self._kinematics(x)
        return rotation @ local - self.target

    def jacobians(self, x, u):
        """v_w = R v_l: d v_w = R (d v_l - [v_l]x d theta), d theta = J_angular dq (LOCAL)."""
        rotation, local = self._kinematics(x, derivatives=True)
        f = self.frame
        dv_dq, dv_dv = pin.getFrameVelocityDerivatives(f.model, f.data, f.frame_id, pin.ReferenceFrame.LOCAL)
        angular = pin.getFrameJacobian(f.model, f.data, f.frame_id, pin.ReferenceFrame.LOCAL)[3:]
        gq = rotation @ (np.asarray(dv_dq)[:3] - pin.skew(local) @ angular)
        return np.hstack([gq, rotation @ np.asarray(dv_dv)[:3]]), None


# -- a problem's constraints along a trajectory ---------------------------------------------------------------
def check_constraints(constraints, x0: np.ndarray, u0: np.ndarray, horizon: int, ndx: int, nu: int) -> tuple:
    """The constraints as a tuple, or ValueError / TypeError naming ``constraints[k]``: not a Constraint, rows
    of the wrong shape or not finite at (x0, u0), Jacobians of the wrong shape, nodes outside 0..N-1, or a
    constraint of the state alone that x0 violates (a bound that excludes the start)."""
    out = tuple(constraints)
    for k, c in enumerate(out):
        label = f"constraints[{k}] ({c!r})"
        if not isinstance(c, Constraint):
            raise TypeError(f"constraints[{k}] must be a rs_ocp.constraints.Constraint, got {type(c).__name__}")
        if c.kind not in KINDS:
            raise ValueError(f"{label}: kind must be one of {KINDS}, got {c.kind!r}")
        if c.nodes is not None and any(t >= horizon for t in c.nodes):
            raise ValueError(f"{label}: nodes must be < the horizon {horizon}, got {c.nodes}")
        u = None if c.terminal else u0
        value = c.value(x0, u)
        if np.shape(value) != (c.dim,):
            raise ValueError(f"{label}: value must have shape ({c.dim},) (its dim), got {np.shape(value)}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{label}: value at x0 is not finite: {value}")
        gx, gu = c.jacobians(x0, u)
        gu_shape = (c.dim, nu) if c.uses_control and not c.terminal else None
        if np.shape(gx) != (c.dim, ndx) or (gu_shape is not None and np.shape(gu) != gu_shape):
            raise ValueError(f"{label}: jacobians must have shapes ({c.dim}, {ndx}) and "
                             f"{gu_shape or 'None (gu of a constraint of the state alone)'}, got {np.shape(gx)} and "
                             f"{None if gu is None else np.shape(gu)}")
        if not c.terminal and not c.uses_control and (c.nodes is None or 0 in c.nodes):
            excess = float(np.max(c.violation(value))) if c.dim else 0.0
            if excess > 0:
                raise ValueError(f"{label}: the initial state x0 violates it by {excess:.3g}: the problem is "
                                 f"infeasible from its start")
    return out


def violations(constraints, xs: np.ndarray, us: np.ndarray) -> list[np.ndarray]:
    """Per constraint, the violation of its rows at its nodes along xs (N+1, nx), us (N, nu): (nodes, dim)."""
    n = len(us)
    out = []
    for c in constraints:
        rows = [c.violation(c.value(xs[t], None if t == n else us[t])) for t in c.bound_nodes(n)]
        out.append(np.array(rows).reshape(len(rows), c.dim))
    return out


def max_violation(constraints, xs: np.ndarray, us: np.ndarray) -> float:
    """The largest violation of any row of any constraint along the trajectory: 0.0 without constraints, NaN
    when the trajectory is not finite."""
    if not constraints:
        return 0.0
    if not np.all(np.isfinite(xs)):
        return float("nan")
    return float(max((float(np.max(v)) if v.size else 0.0) for v in violations(constraints, xs, us)))
