"""A polish that takes a solution off the joint stops it rests on: the stops as path constraints for a while.

A joint pressed into its stop has no gradient in its torque on the true dynamics (the stop takes the effort),
as a sticking foot has none, so classical DDP cannot lead the joint back off it, even where the motion would
be cheaper off the stop: the hopper's smoothed solutions swing the hip onto its stop, and the polishes after
them keep it there (docs/problems/solo-leg-jump.md). Replacing such a stop by a path constraint on the
joint's position (the same bound, StateBound) keeps the joint within the same range, but a joint that reaches
the bound is now held there by the augmented Lagrangian's multiplier, whose gradient reaches the torques: the
polish can move the joint off the bound where the cost says so. ``stop_release_polish`` finds the stops the
solution's true rollout reaches (``touched_stops``; those the start rests on stay stops, such as a knee the
stance leans on), polishes the controls on the problem with those stops released (``released_problem``),
then polishes the outcome on the true problem, where it is judged (Problem.rank).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..constraints import StateBound
from ..problem import Problem
from ..result import Result
from .ddp import DDPOptions, StopRelease
from .polish_search import Polishes, fold_search, standing

SIDES = ("lower", "upper")


def touched_stops(problem: Problem, xs: np.ndarray, tol: float = StopRelease.touch_tol) -> list[tuple[str, str]]:
    """The (joint, side) of the stops of the actuated joints of ``problem.dynamics`` (an NCPDynamics'
    joint_limits on joints whose dof the actuation matrix B drives) that the states xs (N+1, nx) reach within
    ``tol`` of the bound (or beyond) at some node t >= 1, leaving out those that the start x0 reaches too (the
    stops it rests on); in the order of joint_limits, lower before upper. The stops of unactuated joints stay:
    they carry the body as a contact does (the hopper's guide under its carriage), not a joint's own torque."""
    dynamics = problem.dynamics
    limits = getattr(dynamics, "joint_limits", None) or {}
    xs = problem.check_states(xs)
    out = []
    for name, (lower, upper) in limits.items():
        joint = dynamics.model.joints[dynamics.model.getJointId(name)]
        if not np.any(dynamics.B[joint.idx_v] != 0):
            continue
        q = xs[:, joint.idx_q]
        for side, bound, sign in (("lower", lower, -1.0), ("upper", upper, 1.0)):
            reached = sign * (q - bound) >= -tol   # at or beyond the bound, within tol
            if np.isfinite(bound) and reached[1:].any() and not reached[0]:
                out.append((name, side))
    return out


def released_problem(problem: Problem, stops: list[tuple[str, str]]) -> Problem:
    """``problem`` with the joint stops ``stops`` ((joint, side) pairs, as touched_stops gives them) taken out
    of its dynamics (NCPDynamics.with_joint_limits: that side unbounded) and put in as path constraints on the
    states x_1..x_N (a StateBound per stop, the same bound), after the problem's own constraints."""
    dynamics = problem.dynamics
    limits = dict(dynamics.joint_limits)
    constraints = list(problem.constraints)
    for name, side in stops:
        if name not in limits or side not in SIDES:
            raise ValueError(f"stops: {(name, side)!r} is not a joint stop of the dynamics ({sorted(limits)})")
        lower, upper = limits[name]
        bound = lower if side == "lower" else upper
        limits[name] = (-np.inf, upper) if side == "lower" else (lower, np.inf)
        index = dynamics.model.joints[dynamics.model.getJointId(name)].idx_q
        constraints.append(StateBound(dynamics.state, [index], **{side: bound}, name=f"{name} {side} stop"))
    limits = {name: bounds for name, bounds in limits.items() if not all(np.isinf(bounds))}
    return replace(problem, dynamics=dynamics.with_joint_limits(limits), constraints=tuple(constraints))


def stop_release_polish(problem: Problem, start: Result | np.ndarray, max_iter: int = StopRelease.max_iter,
                        touch_tol: float = StopRelease.touch_tol, options: DDPOptions | None = None,
                        threads: int | None = None) -> Result | None:
    """Classical DDP from the controls of ``start`` (a Result or controls (N, nu)) on ``released_problem`` of
    the stops its true rollout reaches (``touched_stops``), for at most ``max_iter`` iterations with ``options``
    (None: the problem's DDP options; their global steps turned off), then on the true problem for at most
    ``max_iter`` more, from the released polish's controls; one candidate per stop released alone, and one
    with them all where there are several (releasing a stop changes the start's motion too, so which helps
    differs from one solution to the next). Returns the best candidate's true polish (polish_search.standing),
    whose ``extra["stop_release"]`` holds the stops of each candidate (["joint side", ...]), the released
    polishes' true costs on their own problems, their violations of the released stops, the index of the
    chosen candidate and the record of all the polishes (Polishes.record); None where the rollout reaches no
    stop but those of the start."""
    if not hasattr(problem.dynamics, "with_joint_limits"):
        raise TypeError(f"stop_release_polish: the dynamics ({type(problem.dynamics).__name__}) have no joint "
                        f"stops (an NCPDynamics with joint_limits)")
    settings = StopRelease(max_iter, touch_tol)   # names a bad setting
    us = problem.check_controls(start.us if isinstance(start, Result) else start, "start")
    stops = touched_stops(problem, problem.rollout(us), settings.touch_tol)
    if not stops:
        return None
    groups = [[stop] for stop in stops] + ([stops] if len(stops) > 1 else [])
    best, candidates = None, []
    with Polishes(problem, options, threads) as polishes:
        for k, group in enumerate(groups):
            released = polishes.run(us, settings.max_iter, problem=released_problem(problem, group))
            # after a Ctrl-C in the released polish, one iteration on the true problem judges its controls
            polished = polishes.run(released.us, 1 if polishes.interrupted else settings.max_iter)
            candidates.append(dict(released=[f"{name} {side}" for name, side in group], cost=float(polished.cost),
                                   success=bool(polished.success), released_cost=float(released.cost),
                                   released_violation=float(released.max_violation)))
            if best is None or standing(problem, polished) < standing(problem, best[0]):
                best = (polished, k)
            if polishes.interrupted:
                break
        polished, chosen = best
        polished.extra["stop_release"] = dict(chosen=chosen, candidates=candidates, **polishes.record())
    return polished


def with_stop_release(problem: Problem, result: Result, options: DDPOptions | None = None,
                      threads: int | None = None) -> Result:
    """A smoothed solve's Result (after its searches, if any) followed by ``stop_release_polish`` from its
    controls with the solve's ``options`` and their DDPOptions.stop_release settings, folded in by
    polish_search.fold_search (the polished trajectory where it ranks before the solve's own; the polishes
    counted either way); ``extra["stop_release"]`` is its record with "improved" and "cost_before", or
    {"released": [], "improved": False, "skipped": why} where there is nothing to release (why: the dynamics
    have no joint stops, or the trajectory reaches none)."""
    if not np.all(np.isfinite(result.us)):
        return result
    settings = (options or DDPOptions()).stop_release_settings or StopRelease()
    has_stops = hasattr(problem.dynamics, "with_joint_limits")
    polished = stop_release_polish(problem, result, settings.max_iter, settings.touch_tol, options, threads) \
        if has_stops else None
    if polished is None:
        out = replace(result, extra=dict(result.extra))
        why = "the trajectory reaches no joint stop to release" if has_stops else "the dynamics have no joint stops"
        out.extra["stop_release"] = dict(released=[], improved=False, skipped=why)
        return out
    record = polished.extra["stop_release"]
    released = ", ".join(record["candidates"][record["chosen"]]["released"])
    return fold_search(problem, result, polished, "stop_release", f"stops released: {released}")
