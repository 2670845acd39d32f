"""A global step on the controls' amplitudes: one control channel scaled, each candidate polished on the true
problem.

Where a solution drives a joint onto its stop, or presses a contact, with more effort than the motion needs,
that effort has no gradient on the true dynamics (the stop or the ground takes it), as a sticking foot's has
none, so classical DDP cannot take it back: the hopper's smoothed solutions swing the hip onto its stop, and
its polishes keep it there (docs/problems/solo-leg-jump.md). Scaling the whole of one control's sequence
(u_j <- s u_j) takes the effort back at every node at once; classical DDP on the true problem then reshapes
the motion from there. ``control_scaling_polish`` does it channel by channel, in rounds from the best so far
(a coordinate search), and returns the best polished candidate (polish_search.standing).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..problem import Problem
from ..result import Result
from .ddp import ControlScaling, DDPOptions
from .polish_search import Polishes, fold_search, standing


def scale_controls(us: np.ndarray, channel: int, factor: float, lower: np.ndarray | None = None,
                   upper: np.ndarray | None = None) -> np.ndarray:
    """The controls us (N, nu) with column ``channel`` multiplied by ``factor`` (>= 0), clipped to the bounds
    lower, upper (nu,) where given."""
    us = np.array(us, dtype=float)
    if us.ndim != 2:
        raise ValueError(f"us must have shape (N, nu), got {us.shape}")
    if isinstance(channel, bool) or not isinstance(channel, (int, np.integer)) or not 0 <= channel < us.shape[1]:
        raise ValueError(f"channel must be an integer in [0, {us.shape[1]}), got {channel!r}")
    if not np.isfinite(factor) or factor < 0:
        raise ValueError(f"factor must be finite and >= 0, got {factor!r}")
    us[:, channel] *= factor
    return np.clip(us, -np.inf if lower is None else lower, np.inf if upper is None else upper)


def control_scaling_polish(problem: Problem, start: Result | np.ndarray,
                           scales: tuple[float, ...] = ControlScaling.scales, max_iter: int = ControlScaling.max_iter,
                           rounds: int = ControlScaling.rounds, options: DDPOptions | None = None,
                           threads: int | None = None) -> Result:
    """Classical DDP on the true problem from the controls of ``start`` (a Result or controls (N, nu)) with one
    control channel scaled (``scale_controls``): in each round, every channel j and factor s of ``scales``
    applied to the round's start (the first round: ``start``; then the best so far), each candidate polished
    for at most ``max_iter`` iterations with ``options`` (None: the problem's DDP options; their global steps
    turned off); a candidate that ranks before the best so far (the task's criterion, then Problem.rank)
    becomes it; the search ends after ``rounds`` rounds or the first round that improves nothing.

    Returns the best polished Result, or, where no candidate ranks before ``start``'s own controls, the polish
    that ranks best; its ``extra["control_scaling"]`` holds the rounds run, the (round, channel, factor) of the
    chosen candidate, the iterations of all the polishes, those done when a polish's true rollout first met the
    task's criterion (None if none did), the dynamics and Jacobian evaluations and wall seconds of all the
    polishes, and every candidate's (round, channel, factor, true cost, violation, success, iterations), in the
    order they ran."""
    us = problem.check_controls(start.us if isinstance(start, Result) else start, "start")
    settings = ControlScaling(scales, max_iter, rounds)   # names a bad setting
    xs, cost, violation = problem.true_evaluation(us)
    to_beat = (not problem.success(xs, us), problem.rank(cost, violation))   # the start's own standing
    top, origin, candidates, k = None, us, [], 0   # top: (the best polish so far, its round, channel, factor)
    with Polishes(problem, options, threads) as polishes:
        for k in range(settings.rounds):
            improved = False
            pairs = [(j, s) for j in range(problem.nu) for s in settings.scales]   # a round's candidates: a batch
            polished = polishes.run_all([scale_controls(origin, j, s, problem.u_lower, problem.u_upper)
                                         for j, s in pairs], settings.max_iter)
            for (j, s), r in zip(pairs, polished):
                candidates.append(dict(round=k, channel=j, factor=s, cost=float(r.cost),
                                       violation=float(r.max_violation), success=bool(r.success),
                                       iterations=int(r.iterations)))
                key = standing(problem, r)
                if top is None or key < standing(problem, top[0]):
                    top = (r, k, j, s)
                if key < to_beat:
                    to_beat, improved = key, True
            if not improved or polishes.interrupted:   # (a Ctrl-C: the best of the polishes so far)
                break
            origin = top[0].us   # the next round's candidates are made from the best so far
        best = top[0]
        best.extra["control_scaling"] = dict(rounds=k + 1, chosen=dict(round=top[1], channel=top[2],
                                                                       factor=top[3]),
                                             **polishes.record(), candidates=candidates)
    return best


def with_control_scaling(problem: Problem, result: Result, options: DDPOptions | None = None,
                         threads: int | None = None) -> Result:
    """A smoothed solve's Result (after its time-shift search, if any) followed by ``control_scaling_polish``
    from its controls with the solve's ``options`` and their DDPOptions.control_scaling settings, folded in by
    polish_search.fold_search (the best candidate's trajectory where it ranks before the solve's own; the
    search counted either way); ``extra["control_scaling"]`` is the search's record with "improved" and
    "cost_before"."""
    if not np.all(np.isfinite(result.us)):
        return result
    settings = (options or DDPOptions()).control_scaling_settings or ControlScaling()
    polished = control_scaling_polish(problem, result, options=options, threads=threads, **asdict(settings))
    c = polished.extra["control_scaling"]["chosen"]
    name = problem.control_names[c["channel"]] if problem.control_names else f"control {c['channel']}"
    return fold_search(problem, result, polished, "control_scaling",
                       f"{name} scaled by {c['factor']:g} in round {c['round'] + 1}")
