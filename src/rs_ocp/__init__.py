"""rs_ocp: optimal control of non-smooth dynamics by randomized smoothing (randomized DDP, Ipopt)."""

from .costs import ControlCost, Cost, CostDerivatives, FramePositionCost, StateCost, SumCost
from .dynamics import (ContactPoint, Dynamics, LinearDynamics, MultibodyStateSpace, NCPDynamics, PinocchioDynamics,
                       StateSpace, actuation_matrix, finite_difference_jacobians)
from .problem import MethodDefaults, Problem, SolverDefaults, interpolated_states
from .result import IterationRecord, Result, ResultFileError
from .schedule import AdaptiveSchedule, FixedSchedule, NoSmoothing, Schedule
from .smoothing import Estimate, SmoothedDynamics, Smoothing
from .solvers import METHODS, make_schedule, solve
from .solvers.ddp import ControlScaling, DDPOptions, StopRelease, TimeShift
from .solvers.control_scaling import control_scaling_polish, scale_controls
from .solvers.multiple_shooting import IpoptOptions
from .solvers.stop_release import released_problem, stop_release_polish, touched_stops
from .solvers.time_shift import shift_controls, time_shift_polish

__version__ = "0.1.0"


def __getattr__(name: str):
    """rs_ocp.plotting on first use (matplotlib is imported only by those who draw)."""
    if name == "plotting":
        import importlib

        return importlib.import_module(".plotting", __name__)
    raise AttributeError(f"module 'rs_ocp' has no attribute {name!r}")

__all__ = [
    "AdaptiveSchedule", "ContactPoint", "ControlCost", "ControlScaling", "Cost", "CostDerivatives", "DDPOptions",
    "Dynamics", "Estimate", "FixedSchedule", "FramePositionCost", "IpoptOptions", "IterationRecord", "LinearDynamics",
    "METHODS", "MethodDefaults", "MultibodyStateSpace", "NCPDynamics", "NoSmoothing", "PinocchioDynamics", "Problem",
    "Result", "ResultFileError", "Schedule", "SmoothedDynamics", "Smoothing", "SolverDefaults", "StateCost",
    "StateSpace", "StopRelease", "SumCost", "TimeShift", "actuation_matrix", "control_scaling_polish",
    "finite_difference_jacobians", "interpolated_states", "make_schedule", "released_problem", "scale_controls",
    "shift_controls", "solve", "stop_release_polish", "time_shift_polish", "touched_stops",
]
