"""Smooth multibody dynamics from a Pinocchio model: articulated-body algorithm, semi-implicit Euler.

x = (q, v) with q on the model's configuration manifold, nx = nq + nv, ndx = 2 nv.
Step:  v+ = v + dt * aba(q, v, B u),  q+ = integrate(q, dt * v+).
Jacobians are exact, from pin.computeABADerivatives and pin.dIntegrate.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..validation import real_number
from .base import BackendDynamics, StateSpace


class MultibodyStateSpace(StateSpace):
    """States x = (q, v) of a Pinocchio model; tangent vectors dx = (dq, dv) with dq in R^nv."""

    def __init__(self, model: pin.Model):
        self.model = model
        self.nq, self.nv = model.nq, model.nv
        self.nx = model.nq + model.nv
        self.ndx = 2 * model.nv
        self._euclidean = model.nq == model.nv and all(
            j.shortname() in _EUCLIDEAN_JOINTS for j in model.joints[1:]
        )

    def integrate(self, x, dx):
        if self._euclidean:
            return x + dx
        q = pin.integrate(self.model, x[: self.nq], dx[: self.nv])
        return np.concatenate([q, x[self.nq :] + dx[self.nv :]])

    def difference(self, x0, x1):
        if self._euclidean:
            return x1 - x0
        dq = pin.difference(self.model, x0[: self.nq], x1[: self.nq])
        return np.concatenate([dq, x1[self.nq :] - x0[self.nq :]])

    def difference_jacobian(self, x0, x1):
        jac = np.eye(self.ndx)
        if not self._euclidean:
            jac[: self.nv, : self.nv] = pin.dDifference(self.model, x0[: self.nq], x1[: self.nq], pin.ARG1)
        return jac

    def integrate_jacobian(self, x, dx):
        jac = np.eye(self.ndx)
        if not self._euclidean:
            jac[: self.nv, : self.nv] = pin.dIntegrate(self.model, x[: self.nq], dx[: self.nv], pin.ARG1)
        return jac

    def mean(self, xs):
        if self._euclidean or len(xs) == 1:
            return xs.mean(axis=0)
        ref = xs[0]
        return self.integrate(ref, np.mean([self.difference(ref, x) for x in xs], axis=0))

    def check(self, name, x):
        if not self._euclidean and not pin.isNormalized(self.model, x[: self.nq], 1e-9):
            raise ValueError(f"{name} is off the configuration manifold (un-normalised quaternion or angle pair)")


_EUCLIDEAN_JOINTS = {"JointModelRX", "JointModelRY", "JointModelRZ", "JointModelPX", "JointModelPY",
                     "JointModelPZ", "JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned",
                     "JointModelTranslation"}


def state_names(model: pin.Model) -> tuple[str | None, ...]:
    """Labels with units of the states x = (q, v) of a model whose joints are revolute, prismatic or free
    flyers ("<joint> [rad]", "<joint> rate [rad/s]", "<joint> x [m]", ...); None for a free flyer's quaternion
    components, which figures leave out (rs_ocp.plotting.trajectories)."""
    q_names: list[str | None] = []
    v_names: list[str | None] = []
    for j in range(1, model.njoints):
        name, kind = model.names[j], model.joints[j].shortname()
        if kind == "JointModelFreeFlyer":
            q_names += [f"{name} {a} [m]" for a in "xyz"] + [None] * 4
            v_names += [f"{name} v{a} [m/s]" for a in "xyz"] + [f"{name} w{a} [rad/s]" for a in "xyz"]
        elif kind.startswith("JointModelP"):
            q_names.append(f"{name} [m]")
            v_names.append(f"{name} velocity [m/s]")
        elif kind.startswith("JointModelR") and model.joints[j].nq == 1:
            q_names.append(f"{name} [rad]")
            v_names.append(f"{name} rate [rad/s]")
        else:
            raise ValueError(f"state_names: no labels for joint {name!r} of type {kind}")
    return tuple(q_names + v_names)


def actuation_matrix(model: pin.Model, actuated_joints: list[str] | None) -> np.ndarray:
    """Selection matrix B (nv, nu) mapping controls to joint torques; all joints when None.

    Raises ValueError naming a joint that the model does not have.
    """
    if actuated_joints is None:
        return np.eye(model.nv)
    columns = []
    for name in actuated_joints:
        if not model.existJointName(name):
            raise ValueError(f"actuated_joints: the model has no joint named {name!r}")
        joint = model.joints[model.getJointId(name)]
        for k in range(joint.nv):
            col = np.zeros(model.nv)
            col[joint.idx_v + k] = 1.0
            columns.append(col)
    return np.array(columns).T.reshape(model.nv, len(columns))


class PinocchioDynamics(BackendDynamics):
    """Unconstrained multibody dynamics (no contact, no friction) of a Pinocchio model.

    Parameters
    ----------
    model : pin.Model
    dt : time step, > 0.
    actuation : B (nv, nu), controls to generalised forces; identity (fully actuated) when None.
    backend : "auto" (default), "compiled" or "reference" (see rs_ocp.backends); the same step either way.
    """

    backends = ("compiled", "reference")

    def __init__(self, model: pin.Model, dt: float, actuation: np.ndarray | None = None, backend: str = "auto"):
        from ..backends import bind

        self.model = model
        self.data = model.createData()
        self.dt = real_number("dt", dt, minimum=0.0, strict=True)
        self.state = MultibodyStateSpace(model)
        self.B = np.eye(model.nv) if actuation is None else np.asarray(actuation, dtype=float)
        if self.B.ndim != 2 or self.B.shape[0] != model.nv:
            raise ValueError(f"actuation must have shape (nv={model.nv}, nu), got {self.B.shape}")
        self.nu = self.B.shape[1]
        self.backend = bind(self, backend)

    def _split(self, x):
        return x[: self.state.nq], x[self.state.nq :]

    def reference_step(self, x, u):
        q, v = self._split(x)
        v_next = v + self.dt * pin.aba(self.model, self.data, q, v, self.B @ u)
        return np.concatenate([pin.integrate(self.model, q, self.dt * v_next), v_next])

    def reference_linearize(self, x, u):
        model, data, dt, nv = self.model, self.data, self.dt, self.model.nv
        q, v = self._split(x)
        da_dq, da_dv, minv = pin.computeABADerivatives(model, data, q, v, self.B @ u)
        v_next = v + dt * data.ddq
        q_next = pin.integrate(model, q, dt * v_next)
        dvn_dq, dvn_dv, dvn_du = dt * da_dq, np.eye(nv) + dt * da_dv, dt * minv @ self.B
        jq = pin.dIntegrate(model, q, dt * v_next, pin.ARG0)
        jv = dt * pin.dIntegrate(model, q, dt * v_next, pin.ARG1)
        fx = np.block([[jq + jv @ dvn_dq, jv @ dvn_dv], [dvn_dq, dvn_dv]])
        fu = np.vstack([jv @ dvn_du, dvn_du])
        return np.concatenate([q_next, v_next]), fx, fu
