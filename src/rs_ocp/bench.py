"""Benchmarks measured side by side in one run (ratios, since absolute times drift on shared machines).

- ``sample_times``: per sample, the compiled step and step + Jacobian against the bare Pinocchio kernels they
  call, all timed from C++ (rs_ocp._core.Step.time_step), and the Python reference's step and Jacobian.
- ``iteration_times``: one iteration of classical DDP and of RDDP at several sample counts M, on each backend.
- ``crocoddyl_pendulum``: our classical DDP against Crocoddyl's native SolverDDP on the same smooth pendulum.
- ``solve_times``: whole solves at the problem's defaults, compiled against the reference.
- ``backend_iteration_times``: an Ipopt iteration against a DDP iteration on the same smoothed problem.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Sequence

import numpy as np

from .problem import Problem
from .schedule import FixedSchedule, NoSmoothing
from .smoothing import Smoothing
from .solvers import solve


def make_on(name: str, backend: str, **params) -> Problem:
    """problems.make(name, **params) with its dynamics on ``backend`` (see rs_ocp.backends)."""
    import problems

    return problems.make(name, **params).with_defaults().on_backend(backend)


def _timed_solve(problem: Problem, **kwargs):
    """rs_ocp.solve for a timing: a Ctrl-C that stopped the solve (its Result says interrupted) ends the
    benchmark (KeyboardInterrupt) instead of timing a cut-short solve."""
    result = solve(problem, **kwargs)
    if result.extra.get("interrupted"):
        raise KeyboardInterrupt
    return result


def _best_time(fn, number: int, rounds: int) -> float:
    best = np.inf
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def _node(problem: Problem, samples: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A state of the problem's rollout under smoothing-sized random controls (after 5 steps, so that contacts
    are loaded) and ``samples`` controls around a control there: (x (nx,), us (samples, nu))."""
    rng = np.random.default_rng(seed)
    eps = problem.defaults.schedule.eps0
    u = problem.initial_controls()[0] + eps * rng.standard_normal(problem.nu)
    x = problem.x0
    for _ in range(5):
        x = problem.dynamics.step(x, u)
    return x, u + eps * rng.standard_normal((samples, problem.nu))


def sample_times(compiled: Problem, reference: Problem, samples: int = 8, number: int = 200, rounds: int = 5,
                 seed: int = 0) -> dict:
    """Seconds per sample at one node of M = ``samples`` samples (the configuration kernels, CRBA, the
    constraint Jacobians, shared by a node's samples as the smoothed layer shares them), for the same problem
    on both backends: {"step", "step_and_jacobian", "kernels_step", "kernels_step_and_jacobian" (compiled, from
    C++), "reference_step", "reference_step_and_jacobian" (the Python reference's step_batch and
    linearize_batch)}."""
    if compiled.backend != "compiled":
        raise ValueError(f"compiled: the problem's dynamics are on the {compiled.backend!r} backend, not 'compiled'")
    core = compiled.dynamics.backend.core
    x, us = _node(reference, samples, seed)
    step, jac, k_step, k_jac = core.time_step(x, us, number, rounds)
    slow = max(number // 20, 3)
    ref = reference.dynamics
    return dict(step=step, step_and_jacobian=jac, kernels_step=k_step, kernels_step_and_jacobian=k_jac,
                reference_step=_best_time(lambda: ref.step_batch(x, us), slow, rounds) / samples,
                reference_step_and_jacobian=_best_time(lambda: ref.linearize_batch(x, us), slow, rounds) / samples)


def _iteration_time(problem: Problem, us_init, samples: int, iterations: int, seed: int) -> float:
    """Seconds per iteration of DDP (samples == 0) or RDDP with M = samples at the problem's final noise."""
    d = problem.defaults.schedule
    if samples == 0:
        kwargs = dict(schedule=NoSmoothing(1e-300))
    else:
        kwargs = dict(smoothing=Smoothing(samples=samples), schedule=FixedSchedule(d.eps_min, 1e-300))
    start = time.perf_counter()
    res = _timed_solve(problem, us_init=us_init, seed=seed, max_iter=iterations, max_iter_per_level=iterations,
                       **kwargs)
    return (time.perf_counter() - start) / max(res.iterations, 1)


def iteration_times(problems_by_backend: dict[str, Problem], samples: Sequence[int] = (1, 4, 8, 16),
                    iterations: int = 5, rounds: int = 3, seed: int = 0) -> list[dict]:
    """Seconds per iteration of classical DDP and of RDDP at each sample count, for each backend's build of
    one problem ({"compiled": p, "reference": p'}).

    Every variant runs ``iterations`` iterations from the same controls (a short RDDP warm-up, so that the
    line search has real work), ``rounds`` times, interleaved; the minimum over rounds is kept. Rows:
    {"variant", "samples", backend: seconds per iteration, backend + "_ratio_to_ddp"}.
    """
    first = next(iter(problems_by_backend.values()))
    d = first.defaults.schedule
    warm = _timed_solve(first, smoothing=Smoothing(samples=4), schedule=FixedSchedule(d.eps0, d.alpha_min),
                        seed=seed, max_iter=3)
    counts = [0] + [int(m) for m in samples]
    best = {(b, m): np.inf for b in problems_by_backend for m in counts}
    for _ in range(rounds):
        for b, problem in problems_by_backend.items():
            for m in counts:
                best[(b, m)] = min(best[(b, m)], _iteration_time(problem, warm.us, m, iterations, seed))
    rows = []
    for m in counts:
        row = dict(variant="DDP" if m == 0 else f"RDDP M={m}", samples=m)
        for b in problems_by_backend:
            row[b] = best[(b, m)]
            row[f"{b}_ratio_to_ddp"] = best[(b, m)] / best[(b, 0)]
        rows.append(row)
    return rows


# Crocoddyl's SolverDDP on its native model of our pendulum (the same Pinocchio model, costs and weights), timed in
# a fresh process: in one that had run our solves, Crocoddyl's native solve crashed at random (segmentation
# faults in rollout and solve, not understood; a fresh process that imports casadi before crocoddyl never
# did). argv: horizon, iterations; prints seconds per iteration and iterations.
_CROCODDYL_WORKER = """
import sys, time, numpy as np, problems, crocoddyl   # this order: crocoddyl before casadi crashes its solve
n, iterations = int(sys.argv[1]), int(sys.argv[2])
problem = problems.make("pendulum", horizon=n)
model, dt = problem.dynamics.model, problem.dynamics.dt
w_u, w_p = problem.params["w_u"], problem.params["w_p"]
state = crocoddyl.StateMultibody(model)
act = crocoddyl.ActuationModelFull(state)
costs = crocoddyl.CostModelSum(state, act.nu)
costs.addCost("u", crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, act.nu)), 2 * w_u / dt)
run = crocoddyl.IntegratedActionModelEuler(crocoddyl.DifferentialActionModelFreeFwdDynamics(state, act, costs), dt)
tcosts = crocoddyl.CostModelSum(state, act.nu)
target = np.array(problem.terminal_cost.target, dtype=float)
residual = crocoddyl.ResidualModelFrameTranslation(state, model.getFrameId("tip"), target, act.nu)
tcosts.addCost("p", crocoddyl.CostModelResidual(state, residual), 2 * w_p)
term = crocoddyl.IntegratedActionModelEuler(crocoddyl.DifferentialActionModelFreeFwdDynamics(state, act, tcosts), 0.0)
prob = crocoddyl.ShootingProblem(np.zeros(2), [run] * n, term)
us0 = [np.array([0.5 * np.sin(0.01 * t)]) for t in range(n)]
xs0 = prob.rollout(us0)
solver = crocoddyl.SolverDDP(prob)
solver.th_stop = 1e-300
solver.solve(list(xs0), us0, 1, False)   # allocations
done, start = 0, time.perf_counter()
for _ in range(max(iterations // 5, 1)):   # solves of 5 iterations from the same start (longer ones crashed)
    solver.solve(list(xs0), us0, 5, False)
    done += solver.iter
print((time.perf_counter() - start) / max(done, 1), done)
"""


def crocoddyl_pendulum(iterations: int = 10, rounds: int = 3, horizon: int = 400) -> dict:
    """Seconds per iteration of classical DDP on the smooth pendulum: ours (compiled dynamics and passes)
    against Crocoddyl's SolverDDP on its native model of the same problem (the same Pinocchio model, free
    forward dynamics, semi-implicit Euler, our control and terminal tip-position costs in Crocoddyl's
    0.5 w ||r||^2 dt convention; Crocoddyl timed in a fresh process, see _CROCODDYL_WORKER), both from the same
    non-zero controls (zero is a stationary point: the pendulum hangs symmetric) and taking every iteration,
    interleaved over ``rounds``: {"ours", "crocoddyl", "ours_iterations", "crocoddyl_iterations"}."""
    import subprocess
    import sys

    import problems

    problem = problems.make("pendulum", horizon=horizon)
    us0 = 0.5 * np.sin(0.01 * np.arange(problem.horizon))[:, None]
    best = {"ours": (np.inf, 0), "crocoddyl": (np.inf, 0)}
    argv = [sys.executable, "-c", _CROCODDYL_WORKER, str(problem.horizon), str(iterations)]
    for _ in range(rounds):
        start = time.perf_counter()
        res = _timed_solve(problem, us_init=us0, max_iter=iterations, schedule=NoSmoothing(1e-300))
        best["ours"] = min(best["ours"], ((time.perf_counter() - start) / max(res.iterations, 1), res.iterations))
        out = subprocess.run(argv, capture_output=True, text=True, check=True).stdout.split()
        best["crocoddyl"] = min(best["crocoddyl"], (float(out[0]), int(out[1])))
    return dict(ours=best["ours"][0], crocoddyl=best["crocoddyl"][0], ours_iterations=best["ours"][1],
                crocoddyl_iterations=best["crocoddyl"][1])


def solve_times(name: str, seed: int = 0, method: str = "ddp", params: dict | None = None) -> dict:
    """A whole solve at the problem's defaults (adaptive noise, its M), compiled then reference, same seed:
    {backend: (wall seconds, iterations, true cost, success)}."""
    out = {}
    for backend in ("compiled", "reference"):
        problem = make_on(name, backend, **(params or {}))
        res = _timed_solve(problem, method=method, smoothing=Smoothing(problem.defaults.for_method(method).samples),
                           seed=seed)
        out[backend] = (res.wall_time, res.iterations, res.cost, res.success)
    return out


def thread_times(name: str, method: str = "ddp", seed: int = 0, max_iter: int | None = None, threads: int = 2,
                 rounds: int = 2, params: dict | None = None) -> dict:
    """One solve at the problem's defaults (adaptive noise, its M) on 1 and on ``threads`` threads, alternating
    for ``rounds`` rounds: {threads: (best wall seconds, iterations, true cost, success)} and "identical" (the
    two Results' controls, states, costs and iteration records equal, times aside)."""
    problem = make_on(name, "compiled", **(params or {}))
    smoothing = Smoothing(problem.defaults.for_method(method).samples)
    best, results = {}, {}
    for _ in range(rounds):
        for n in (1, threads):
            res = _timed_solve(problem, method=method, smoothing=smoothing, seed=seed, max_iter=max_iter, threads=n)
            best[n] = min(best.get(n, np.inf), res.wall_time)
            results[n] = res
    one, many = results[1], results[threads]
    identical = (np.array_equal(one.us, many.us) and np.array_equal(one.xs, many.xs) and one.cost == many.cost
                 and [dataclasses.replace(r, time=0.0) for r in one.history]
                 == [dataclasses.replace(r, time=0.0) for r in many.history])
    out = {n: (best[n], results[n].iterations, results[n].cost, results[n].success) for n in (1, threads)}
    out["identical"] = identical
    return out


def backend_iteration_times(problem: Problem, samples: int = 4, iterations: int = 10, rounds: int = 2,
                            seed: int = 0) -> list[dict]:
    """Seconds per iteration of RDDP and of the Ipopt backend on the same smoothed problem (fixed noise eps0,
    one frozen sample set drawn from (seed, 0) for both), from zero controls, interleaved over ``rounds``;
    the minimum over rounds is kept. Rows: {"backend", "seconds_per_iteration", "iterations",
    "ratio_to_ddp"}."""
    from .solvers.ddp import DDPOptions

    schedule = FixedSchedule(problem.defaults.schedule.eps0, 1e-12)
    smoothing = Smoothing(samples=samples)
    best = {"ddp": (np.inf, 0), "ipopt": (np.inf, 0)}
    for _ in range(rounds):
        for method in ("ddp", "ipopt"):
            options = DDPOptions(resample="sub-problem") if method == "ddp" else None
            res = _timed_solve(problem, method=method, smoothing=smoothing, schedule=schedule, seed=seed,
                        max_iter=iterations, options=options)
            per = res.wall_time / max(res.iterations, 1)
            if per < best[method][0]:
                best[method] = (per, res.iterations)
    return [dict(backend=m, seconds_per_iteration=best[m][0], iterations=best[m][1],
                 ratio_to_ddp=best[m][0] / best["ddp"][0]) for m in ("ddp", "ipopt")]


def contact_probe(problem: Problem, steps: int = 300, restart: int = 10, seed: int = 0, rounds: int = 3) -> dict:
    """The contact solve over a probe of ``steps`` states: rollouts from x0 under smoothing-sized random controls
    (the first control plus eps0 noise, clipped to the bounds), restarted every ``restart`` steps, with the
    dynamics' verified early stop and without it (``verify_every=0``), same states and controls. Returns
    {"with", "without": {"seconds" (best of ``rounds`` timings of all steps), "median_iterations",
    "mean_iterations", "at_cap", "stopped_early", "fallbacks"}, "steps", "mode_changes" (steps whose modes
    differ), "velocity_change" (the largest difference of the constraint velocities c where both steps are
    exact)}."""
    dynamics = problem.dynamics
    if not hasattr(dynamics, "verify_every"):
        raise ValueError(f"contact_probe: {type(dynamics).__name__} has no contact solve (NCPDynamics only)")
    rng = np.random.default_rng(seed)
    eps, u0 = problem.defaults.schedule.eps0, problem.initial_controls()[0]
    lower = -np.inf if problem.u_lower is None else problem.u_lower
    upper = np.inf if problem.u_upper is None else problem.u_upper
    states, controls, x = [], [], problem.x0
    for k in range(steps):
        if k % restart == 0:
            x = problem.x0
        u = np.clip(u0 + eps * rng.standard_normal(problem.nu), lower, upper)
        states.append(x)
        controls.append(u)
        x = dynamics.step(x, u)
    out, solutions, every = {"steps": steps}, {}, dynamics.verify_every
    try:
        for name, verify_every in (("with", every), ("without", 0)):
            dynamics.configure_solver(verify_every=verify_every)
            sols = [dynamics.backend.solution(x, u) for x, u in zip(states, controls)]
            solutions[name] = sols
            its = np.array([s.iterations for s in sols])
            best = np.inf
            for _ in range(rounds):
                start = time.perf_counter()
                for x, u in zip(states, controls):
                    dynamics.step(x, u)
                best = min(best, time.perf_counter() - start)
            out[name] = dict(seconds=best, median_iterations=float(np.median(its)),
                             mean_iterations=float(its.mean()), at_cap=int(np.sum(its >= dynamics.max_iter)),
                             stopped_early=int(sum(not s.converged and s.iterations < dynamics.max_iter
                                                   for s in sols)),
                             fallbacks=int(sum(not s.polished for s in sols)))
    finally:
        dynamics.configure_solver(verify_every=every)
    pairs = list(zip(solutions["with"], solutions["without"]))
    out["mode_changes"] = sum(a.modes != b.modes for a, b in pairs)
    out["velocity_change"] = max((float(np.abs(a.velocities - b.velocities).max()) for a, b in pairs
                                  if a.polished and b.polished), default=0.0)
    return out
