"""rs_ocp: optimal control of non-smooth dynamics by randomized smoothing (randomized DDP, Ipopt)."""

from .costs import ControlCost, Cost, CostDerivatives, FramePositionCost, StateCost, SumCost
from .dynamics import (ContactPoint, Dynamics, LinearDynamics, MultibodyStateSpace, NCPDynamics, PinocchioDynamics,
                       StateSpace, actuation_matrix, finite_difference_jacobians)
from .problem import Problem, SolverDefaults
from .result import IterationRecord, Result, ResultFileError
from .schedule import AdaptiveSchedule, FixedSchedule, NoSmoothing, Schedule
from .smoothing import Estimate, SmoothedDynamics, Smoothing
from .solvers import METHODS, make_schedule, solve
from .solvers.ddp import DDPOptions
from .solvers.multiple_shooting import IpoptOptions

__version__ = "0.1.0"

__all__ = [
    "AdaptiveSchedule", "ContactPoint", "ControlCost", "Cost", "CostDerivatives", "DDPOptions", "Dynamics",
    "Estimate", "FixedSchedule", "FramePositionCost", "IpoptOptions", "IterationRecord", "LinearDynamics", "METHODS",
    "MultibodyStateSpace", "NCPDynamics", "NoSmoothing", "PinocchioDynamics", "Problem", "Result", "ResultFileError",
    "Schedule", "SmoothedDynamics", "Smoothing", "SolverDefaults", "StateCost", "StateSpace", "SumCost",
    "actuation_matrix", "finite_difference_jacobians", "make_schedule", "solve",
]
