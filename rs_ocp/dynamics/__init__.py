"""Dynamics x+ = f(x, u): the protocol and its implementations."""

from .base import Dynamics, StateSpace
from .pinocchio_smooth import MultibodyStateSpace, PinocchioDynamics, actuation_matrix

__all__ = ["Dynamics", "StateSpace", "MultibodyStateSpace", "PinocchioDynamics", "actuation_matrix"]
