"""Benchmarks measured side by side in one run (ratios, since absolute times drift on shared machines)."""

from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from .problem import Problem
from .schedule import FixedSchedule, NoSmoothing
from .smoothing import Smoothing
from .solvers import solve


def iteration_times(problem: Problem, samples: Sequence[int] = (1, 4, 8, 16), iterations: int = 5,
                    rounds: int = 3, seed: int = 0) -> list[dict]:
    """Seconds per DDP iteration of classical DDP and of RDDP with each sample count M.

    Every variant runs ``iterations`` iterations from the same controls (a short RDDP warm-up, so that the
    line search has real work), ``rounds`` times, interleaved; the minimum over rounds is kept. Returns one
    row per variant: {"variant", "samples", "seconds_per_iteration", "ratio_to_ddp"}.
    """
    d = problem.defaults
    warm = solve(problem, smoothing=Smoothing(samples=4), schedule=FixedSchedule(d.eps0, d.alpha_min),
                 seed=seed, max_iter=3)
    variants = [("ddp", 0)] + [("rddp", m) for m in samples]
    best = {v: np.inf for v in variants}
    for _ in range(rounds):
        for name, m in variants:
            if name == "ddp":
                kwargs = dict(schedule=NoSmoothing(1e-300))
            else:
                kwargs = dict(smoothing=Smoothing(samples=m), schedule=FixedSchedule(d.eps_min, 1e-300))
            start = time.perf_counter()
            res = solve(problem, us_init=warm.us, seed=seed, max_iter=iterations, max_iter_per_level=iterations,
                        **kwargs)
            elapsed = time.perf_counter() - start
            best[(name, m)] = min(best[(name, m)], elapsed / max(res.iterations, 1))
    base = best[("ddp", 0)]
    return [dict(variant="DDP" if n == "ddp" else f"RDDP M={m}", samples=m, seconds_per_iteration=best[(n, m)],
                 ratio_to_ddp=best[(n, m)] / base) for n, m in variants]


def _best_time(fn, number: int, rounds: int) -> float:
    best = np.inf
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - start) / number)
    return best


def dynamics_times(problem: Problem, number: int = 200, rounds: int = 5, seed: int = 0) -> dict:
    """Seconds per call of the problem's step and Jacobian at a state of its initial rollout under random
    controls, next to the bare Pinocchio kernels they call and to a forward finite-difference Jacobian, all
    measured in this run. Returns {"step", "jacobian", "fd_jacobian", "kernels_step", "kernels_jacobian"}."""
    import pinocchio as pin

    from .dynamics.numdiff import finite_difference_jacobians
    from .dynamics.pinocchio_step import NCPDynamics

    dyn = problem.dynamics
    rng = np.random.default_rng(seed)
    u = problem.defaults.eps0 * rng.standard_normal(problem.nu)
    x = problem.x0
    for _ in range(5):
        x = dyn.step(x, u)
    out = {"step": _best_time(lambda: dyn.step(x, u), number, rounds),
           "jacobian": _best_time(lambda: dyn.linearize(x, u), number, rounds),
           "fd_jacobian": _best_time(lambda: finite_difference_jacobians(dyn, x, u, central=False),
                                     max(number // 10, 5), rounds)}
    model = dyn.model
    data = model.createData()
    q, v = x[:model.nq], x[model.nq:]
    tau = dyn.B @ u
    if isinstance(dyn, NCPDynamics) and dyn.nc:
        cfg = dyn.configuration(x)
        sol = dyn.solve_step(cfg, u)
        guess = dyn._impulse_guess()   # what the next step would start from
        g = cfg.J @ (v + dyn.dt * cfg.minv @ (tau - cfg.nle)) + cfg.b

        def kernels_step():
            pin.crba(model, data, q, pin.Convention.WORLD)
            pin.nonLinearEffects(model, data, q, v)
            for cm, cd in zip(dyn._cmodel_list, dyn._cdata_list):
                cm.calc(model, data, cd)
            pin.getConstraintsJacobian(model, data, dyn._cmodels, dyn._cdatas)
            dyn._result.setConstraintImpulseGuess(guess)
            dyn._solver.solve(cfg.delassus, g, dyn._cmodels, dyn._cdatas, dyn._settings, dyn._result)
            pin.integrate(model, q, dyn.dt * sol.v_next)

        def kernels_jacobian():
            kernels_step()
            pin.computeABADerivatives(model, data, q, v, tau)
            if dyn.contacts:
                pin.computeJointJacobians(model, data, q)
                pin.computeForwardKinematicsDerivatives(model, data, q, sol.v_next, np.zeros(model.nv))
            pin.dIntegrate(model, q, dyn.dt * sol.v_next, pin.ARG0)
            pin.dIntegrate(model, q, dyn.dt * sol.v_next, pin.ARG1)
    else:
        def kernels_step():
            pin.aba(model, data, q, v, tau)
            pin.integrate(model, q, v)

        def kernels_jacobian():
            pin.computeABADerivatives(model, data, q, v, tau)
            pin.dIntegrate(model, q, v, pin.ARG0)
            pin.dIntegrate(model, q, v, pin.ARG1)
    out["kernels_step"] = _best_time(kernels_step, number, rounds)
    out["kernels_jacobian"] = _best_time(kernels_jacobian, number, rounds)
    return out


def backend_iteration_times(problem: Problem, samples: int = 4, iterations: int = 10, rounds: int = 2,
                            seed: int = 0) -> list[dict]:
    """Seconds per iteration of RDDP and of the Ipopt backend on the same smoothed problem (fixed noise eps0,
    one frozen sample set drawn from (seed, 0) for both), from zero controls, interleaved over ``rounds``;
    the minimum over rounds is kept. Rows: {"backend", "seconds_per_iteration", "iterations",
    "ratio_to_ddp"}."""
    from .solvers.ddp import DDPOptions

    schedule = FixedSchedule(problem.defaults.eps0, 1e-12)
    smoothing = Smoothing(samples=samples)
    best = {"ddp": (np.inf, 0), "ipopt": (np.inf, 0)}
    for _ in range(rounds):
        for method in ("ddp", "ipopt"):
            options = DDPOptions(resample="sub-problem") if method == "ddp" else None
            res = solve(problem, method=method, smoothing=smoothing, schedule=schedule, seed=seed,
                        max_iter=iterations, options=options)
            per = res.wall_time / max(res.iterations, 1)
            if per < best[method][0]:
                best[method] = (per, res.iterations)
    return [dict(backend=m, seconds_per_iteration=best[m][0], iterations=best[m][1],
                 ratio_to_ddp=best[m][0] / best["ddp"][0]) for m in ("ddp", "ipopt")]
