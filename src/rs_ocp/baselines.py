"""Crocoddyl's SolverDDP and SolverFDDP as baselines on our (unsmoothed) dynamics and costs.

An action-model adapter hands Crocoddyl the problem's own step, Jacobians and cost derivatives, so the
baseline and our DDP differ only in the solver. Crocoddyl is an optional dependency:
pip install "rs_ocp[baselines]".
"""

from __future__ import annotations

import time

import numpy as np

from .dynamics.pinocchio_smooth import MultibodyStateSpace
from .problem import Problem
from .result import IterationRecord, Result

SOLVERS = ("ddp", "fddp")


def _crocoddyl():
    try:
        import crocoddyl
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ValueError("the Crocoddyl baselines need crocoddyl: pip install 'rs_ocp[baselines]'") from exc
    return crocoddyl


def action_models(problem: Problem):
    """(running models, one per node, terminal) crocoddyl action models that call the problem's dynamics and
    costs (the running cost of node t: running_cost.at(t))."""
    crocoddyl = _crocoddyl()
    dyn = problem.dynamics
    if isinstance(dyn.state, MultibodyStateSpace):
        state = crocoddyl.StateMultibody(dyn.state.model)   # same x = (q, v) and tangent (dq, dv) as ours
    else:
        state = crocoddyl.StateVector(dyn.nx)

    class Running(crocoddyl.ActionModelAbstract):
        def __init__(self, cost):
            crocoddyl.ActionModelAbstract.__init__(self, state, dyn.nu, 0)
            self.cost = cost

        def calc(self, data, x, u=None):
            data.xnext[:] = dyn.step(x, u)
            data.cost = self.cost.value(x, u)

        def calcDiff(self, data, x, u=None):
            _, fx, fu = dyn.linearize(x, u)
            d = self.cost.derivatives(x, u)
            data.Fx[:, :] = fx
            data.Fu[:] = fu.reshape(np.shape(data.Fu))      # a 1-D view when nu = 1
            data.Lx[:], data.Lu[:] = d.lx, d.lu
            data.Lxx[:, :] = d.lxx
            data.Luu[:] = d.luu.reshape(np.shape(data.Luu))
            data.Lxu[:] = d.lux.T.reshape(np.shape(data.Lxu))

    class Terminal(crocoddyl.ActionModelAbstract):
        def __init__(self):
            crocoddyl.ActionModelAbstract.__init__(self, state, dyn.nu, 0)

        def calc(self, data, x, u=None):
            data.cost = problem.terminal_cost.value(x, None)

        def calcDiff(self, data, x, u=None):
            d = problem.terminal_cost.derivatives(x, None)
            data.Lx[:] = d.lx
            data.Lxx[:, :] = d.lxx

    shared = Running(problem.running_cost)
    running = [shared if problem.running_cost.at(t) is problem.running_cost else Running(problem.running_cost.at(t))
               for t in range(problem.horizon)]
    return running, Terminal()


def solve_crocoddyl(problem: Problem, solver: str = "ddp", max_iter: int = 100, us_init=None) -> Result:
    """Solve the unsmoothed problem with crocoddyl.SolverDDP ("ddp") or SolverFDDP ("fddp") from the problem's
    initial guess (or us_init); the Result's cost is our true cost of the returned controls."""
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    crocoddyl = _crocoddyl()
    running, terminal = action_models(problem)
    shooting = crocoddyl.ShootingProblem(problem.x0, running, terminal)
    croc = crocoddyl.SolverDDP(shooting) if solver == "ddp" else crocoddyl.SolverFDDP(shooting)
    history: list[IterationRecord] = []
    start = time.perf_counter()

    class Record(crocoddyl.CallbackAbstract):
        def __init__(self):
            crocoddyl.CallbackAbstract.__init__(self)

        def __call__(self, s):
            history.append(IterationRecord(iteration=len(history), level=0, eps=0.0, alpha=0.0,
                                           smoothed_cost=float(s.cost), true_cost=float(s.cost),
                                           qu_inf=float(np.sqrt(max(s.stop, 0.0))), step=float(s.stepLength),
                                           reg=float(s.preg), dynamics_evals=0, time=time.perf_counter() - start))

    croc.setCallbacks([Record()])
    us = problem.initial_controls() if us_init is None else problem.check_controls(us_init, "us_init")
    xs = problem.rollout(us)
    converged = croc.solve(list(xs), list(us), int(max_iter), False)
    wall = time.perf_counter() - start
    us = np.array(croc.us).reshape(problem.horizon, problem.nu)
    xs = problem.rollout(us)
    cost = problem.cost(xs, us) if np.all(np.isfinite(xs)) else float("nan")
    status = "converged" if converged else ("max_iter" if croc.iter >= max_iter else "stalled")
    return Result(problem=problem.name, method=f"crocoddyl-{solver}", smoothing="none", samples=0, seed=None,
                  status=status, success=problem.success(xs, us),
                  message=f"crocoddyl Solver{solver.upper()}: {croc.iter} iterations, stop={croc.stop:.3g}",
                  cost=cost, xs=xs, us=us, iterations=int(croc.iter), dynamics_evals=0, jacobian_evals=0,
                  wall_time=wall, history=history)
