"""Dynamics x+ = f(x, u): the protocol and its implementations."""

from .base import Dynamics, StateSpace
from .linear import LinearDynamics
from .numdiff import PythonDynamics, finite_difference_jacobians
from .pinocchio_step import ContactPoint, NCPDynamics
from .pinocchio_smooth import MultibodyStateSpace, PinocchioDynamics, actuation_matrix, state_names

__all__ = ["ContactPoint", "Dynamics", "LinearDynamics", "MultibodyStateSpace", "NCPDynamics", "PinocchioDynamics",
           "PythonDynamics", "StateSpace", "actuation_matrix", "finite_difference_jacobians", "state_names"]
