"""The CasADi/Ipopt multiple-shooting backend: against DDP, its callbacks, statuses and options."""

from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import IpoptOptions, SmoothedDynamics, Smoothing, solve
from rs_ocp.solvers.multiple_shooting import IpoptSolver, ShootingEvaluator
from tests.conftest import lq_problem


@pytest.mark.parametrize("hessian,tol", [("gauss-newton", 1e-10), ("block-bfgs", 1e-10), ("limited-memory", 1e-8)])
def test_linear_quadratic_optimum_matches_ddp(hessian, tol):
    problem = lq_problem()
    ddp = solve(problem, schedule=rs_ocp.NoSmoothing(1e-7), options=rs_ocp.DDPOptions(reg_init=0.0, reg_min=0.0))
    # (limited-memory BFGS stops with a step-computation error when asked for 1e-10)
    ipopt = solve(problem, method="ipopt", schedule=rs_ocp.NoSmoothing(tol), options=IpoptOptions(hessian=hessian),
                  max_iter=200)
    assert ipopt.status == "converged"
    assert ipopt.cost == pytest.approx(ddp.cost, rel=1e-8)
    np.testing.assert_allclose(ipopt.us, ddp.us, atol=1e-5 * np.abs(ddp.us).max())
    assert ipopt.max_gap < 1e-8


def test_same_frozen_smoothing_same_true_cost_on_the_pendulum():
    problem = problems.make("pendulum")
    schedule = rs_ocp.FixedSchedule(0.3, 1e-8)
    ipopt = solve(problem, method="ipopt", smoothing=Smoothing(4), schedule=schedule, seed=0)
    ddp = solve(problem, smoothing=Smoothing(4), schedule=schedule, seed=0,
                options=rs_ocp.DDPOptions(resample="sub-problem"))
    assert ipopt.success and ddp.success
    assert ipopt.cost == pytest.approx(ddp.cost, rel=1e-6)   # the same frozen smoothed problem: they agree to 2e-8


def test_classical_ipopt_stays_at_the_hanging_position():
    res = solve(problems.make("pendulum"), method="ipopt")
    assert not res.success and res.cost == pytest.approx(8.0)


def evaluator(name, eps, horizon=6, seed=0, **params):
    problem = problems.make(name, horizon=horizon, **params)
    problem.dynamics.configure_solver(tol=1e-13, max_iter=20000, warm_start="zero") \
        if hasattr(problem.dynamics, "configure_solver") else None
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(3), eps, horizon, seed, 0)
    rng = np.random.default_rng(seed + 1)
    us = rng.standard_normal((horizon, problem.nu)) + (np.array([6.0, 0.0, 2.0]) if problem.nu == 3 else 0.0)
    xbar = problem.rollout(us)
    ev = ShootingEvaluator(problem, model, xbar)
    dxs = np.zeros((horizon + 1, problem.dynamics.ndx))
    dxs[1:] = 1e-3 * rng.standard_normal((horizon, problem.dynamics.ndx))
    if problem.nu == 3:  # the cube: keep it flat on the ground (perturb x, y and their rates) so that every
        dxs[:, [2, 3, 4, 5, 8, 9, 10, 11]] = 0.0   # contact slides and differences cannot cross a mode
    return ev, ev.pack(us, dxs)


def test_block_bfgs_satisfies_the_secant_equation_and_stays_positive_semi_definite():
    """Two steps on the friction pendulum's smoothed defects: after each, every block B_k of the dynamics'
    curvature maps its step s_k to y_k = ((J(w) - J(w_prev))^T lam)_k (the damped r_k where s^T y < 0.2 s^T B s),
    J from the evaluator's own Jacobian, densified; and B_k has no negative eigenvalue."""
    ev, w0 = evaluator("pendulum-friction", 0.5, horizon=8)
    rng = np.random.default_rng(3)
    lam = rng.standard_normal(ev.m)
    ev.track_curvature()

    def dense_jacobian(w):
        ev.constraints_jacobian(w)
        return ev._jacobian_matrix().toarray()

    ev.curvature_update(w0, lam)
    w = w0
    for _ in range(2):
        w_next = w + 1e-2 * rng.standard_normal(ev.n)
        before = [b.copy() for b in ev.curvature]
        y_all = (dense_jacobian(w_next) - dense_jacobian(w)).T @ lam
        ev.curvature_update(w_next, lam)
        for k, (start, size) in enumerate(ev._hessian_blocks()):
            s_k, y_k, b_k = w_next[start:start + size] - w[start:start + size], y_all[start:start + size], before[k]
            sbs, sy = s_k @ b_k @ s_k, s_k @ y_k
            if sbs > 1e-12 * (s_k @ s_k):
                theta = 1.0 if sy >= 0.2 * sbs else 0.8 * sbs / (sbs - sy)
                expected = theta * y_k + (1 - theta) * b_k @ s_k
            elif sy > 0:
                expected = y_k
            else:
                expected = b_k @ s_k   # skipped
            np.testing.assert_allclose(ev.curvature[k] @ s_k, expected, rtol=1e-9, atol=1e-12)
            assert np.linalg.eigvalsh(ev.curvature[k]).min() >= -1e-10 * max(1.0, np.abs(ev.curvature[k]).max())
        w = w_next
    assert any(np.abs(b).max() > 0 for b in ev.curvature)


@pytest.mark.parametrize("name,eps", [("pendulum", 0.5), ("cube-slide", 0.5), ("cube-slide", 0.0)])
def test_callback_jacobian_equals_central_differences_of_its_values(name, eps):
    ev, w = evaluator(name, eps)
    jac = np.asarray(ca.DM(ev.jac_sparsity, ev.constraints_jacobian(w)).full())
    h = 1e-6
    fd = np.column_stack([(ev.constraints(w + h * e) - ev.constraints(w - h * e)) / (2 * h) for e in np.eye(ev.n)])
    np.testing.assert_allclose(jac, fd, atol=1e-5 * max(1.0, np.abs(fd).max()))


def test_cost_gradient_and_hessian_blocks():
    ev, w = evaluator("pendulum", 0.5)
    grad = ev.cost_gradient(w)
    h = 1e-6
    fd = np.array([(ev.cost(w + h * e)[0] - ev.cost(w - h * e)[0]) / (2 * h) for e in np.eye(ev.n)])
    np.testing.assert_allclose(grad, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))
    hess = np.asarray(ca.DM(ev.hess_sparsity, ev.cost_hessian(w)).full())
    assert np.allclose(hess, np.triu(hess))          # upper triangular, as hess_lag wants
    full = hess + np.triu(hess, 1).T
    assert np.all(np.linalg.eigvalsh(full) >= -1e-12)  # Gauss-Newton: positive semi-definite


def test_dynamics_are_evaluated_once_per_iterate():
    problem = problems.make("pendulum", horizon=100, dt=0.02)
    solver = IpoptSolver(problem)
    records = []
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(4), 0.3, problem.horizon, 0, 0)
    outcome = solver.solve_level(0, model, 1e-8, problem.initial_controls(), 15, 1,
                                 lambda f, *_: records.append(f) or False)
    ev = solver.last_evaluator
    iterations = len(records)
    assert iterations > 3 and outcome.status in ("converged", "max_iter")
    # one Jacobian request per iterate (plus the initial point and the final statistics; a repeated request at
    # the same point is answered from the cache)
    assert iterations + 1 <= model.jacobian_evals // (4 * problem.horizon) <= iterations + 2
    assert ev.calls["jacobian"] <= iterations + 3
    # each values request is one Python call for all 100 nodes, and a point is never simulated twice:
    # M = 4 step evaluations per node and per distinct point
    # (and one warm-start rollout)
    assert model.dynamics_evals % (4 * problem.horizon) == 0
    assert model.dynamics_evals // (4 * problem.horizon) <= ev.calls["constraints"] + ev.calls["jacobian"] + 1


def test_failed_solve_returns_a_result_with_status():
    res = solve(problems.make("pendulum"), method="ipopt", smoothing=Smoothing(4),
                schedule=rs_ocp.FixedSchedule(0.3, 1e-12), max_iter=2, seed=0)
    assert res.status == "max_iter" and "Maximum_Iterations_Exceeded" in res.message
    assert np.isfinite(res.cost) and res.iterations == 2


def test_ipopt_options_are_passed_through():
    res = solve(lq_problem(), method="ipopt", schedule=rs_ocp.NoSmoothing(1e-10),
                options=IpoptOptions(hessian="limited-memory", ipopt={"max_iter": 1}))
    assert res.iterations == 1 and res.status == "max_iter"


def test_bad_options():
    with pytest.raises(ValueError, match="hessian"):
        IpoptOptions(hessian="newton")
    with pytest.raises(TypeError, match="options"):
        solve(lq_problem(), method="ipopt", options=rs_ocp.DDPOptions())
    for bad in (0.0, -1e-8, "1e-8", True, float("nan")):
        with pytest.raises(ValueError, match="feasibility_tol"):
            IpoptOptions(feasibility_tol=bad)


def test_ipopt_stops_only_where_the_gaps_are_within_the_feasibility_tolerance():
    """From shooting states far from the rollout (the hanging pendulum's xbar moved by 0.3) and to a loose alpha,
    Ipopt stops at the first iterate whose gaps are within feasibility_tol: a tighter tolerance, more
    iterations and a smaller gap (measured: 1e-2 -> 4.7e-3 in 6 iterations, 1e-9 -> 4.3e-10 in 24)."""
    problem = problems.make("pendulum", horizon=60, dt=0.05)
    gaps, iterations = [], []
    for tol in (1e-2, 1e-9):
        solver = IpoptSolver(problem, IpoptOptions(feasibility_tol=tol))
        solver.xbar = problem.rollout(problem.initial_controls()) + 0.3
        model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(4), 0.3, problem.horizon, 0, 0)
        records = []
        outcome = solver.solve_level(0, model, 10.0, problem.initial_controls(), 50, 1,
                                     lambda f, *_: records.append(f) or False)
        assert outcome.status == "converged" and solver.max_gap <= tol
        gaps.append(solver.max_gap)
        iterations.append(len(records))
    assert gaps[0] > 1e-6 and iterations[1] > iterations[0]


def test_the_last_sub_problem_gets_the_rest_of_ipopts_budget_not_ddps():
    """Two sub-problems, 3 iterations each: Ipopt's last one may run on (to 40 in all), DDP's stops at 3."""
    problem = problems.make("pendulum", horizon=100, dt=0.02)
    schedule = rs_ocp.AdaptiveSchedule(eps0=0.3, alpha0=1e-12, eps_min=0.2, alpha_min=3e-13, warmup_iters=1)
    assert len(list(schedule)) == 2
    for method, last_level in (("ipopt", lambda n: 3 < n <= 37), ("ddp", lambda n: n == 3)):
        res = solve(problem, method=method, smoothing=Smoothing(4), schedule=schedule, seed=0, max_iter=40,
                    max_iter_per_level=3)
        per_level = [sum(r.level == k for r in res.history) for k in (0, 1)]
        assert per_level[0] == 3 and last_level(per_level[1]), (method, per_level)


class UnstableSine(rs_ocp.LinearDynamics):
    def __init__(self):
        super().__init__(np.array([[1e3]]), np.eye(1))

    def step(self, x, u):
        return super().step(x, u) + np.sin(u)

    def linearize(self, x, u):
        return self.step(x, u), self.A.copy(), self.B + np.cos(u).reshape(1, 1)

    def step_batch(self, x, us):
        return np.array([self.step(x, u) for u in us])


@pytest.mark.filterwarnings("ignore:overflow")
def test_iterate_that_blows_up_the_true_dynamics_is_not_returned():
    """Multiple shooting evaluates each node from its own state, so the NLP of a very unstable system
    (x+ = 1000 x + u + sin u, x0 = 0.01) is finite while no control sequence of its iterates keeps a rollout
    from x0 finite: the result says so, with finite controls, instead of raising or returning NaN controls."""
    dyn = UnstableSine()
    problem = rs_ocp.Problem(
        name="unstable", dynamics=dyn, running_cost=rs_ocp.ControlCost(1, 1, 1e-3),
        terminal_cost=rs_ocp.StateCost(dyn.state, 1, np.array([1.0]), np.array([1.0])), x0=np.full(1, 0.01),
        horizon=200, dt=1.0, success_fn=lambda xs, us: True, success_description="-",
        defaults=rs_ocp.SolverDefaults(rs_ocp.AdaptiveSchedule(eps0=0.1, alpha0=1e-3, eps_min=1e-3, alpha_min=1e-6)))
    with np.errstate(over="ignore", invalid="ignore"):
        res = solve(problem, method="ipopt", schedule=rs_ocp.NoSmoothing(1e-8), max_iter=1)
    assert res.status == "diverged" and "non-finite" in res.message
    assert np.all(np.isfinite(res.us)) and not np.isfinite(res.cost)


def test_a_callback_stops_ipopt_within_the_iteration_and_keeps_its_iterate():
    """The records are live (Ipopt's iteration callback): a callback that asks to stop at iteration 2 ends the
    solve there, and the Result is that iterate (its true cost is the one the callback saw)."""
    seen = []
    res = solve(problems.make("pendulum"), method="ipopt", smoothing=Smoothing(4),
                schedule=rs_ocp.FixedSchedule(0.3, 1e-10), seed=0, max_iter=50,
                callback=lambda r: seen.append(r) or r.iteration == 2)
    assert res.status == "stopped" and res.iterations == 3 and len(seen) == 3
    assert res.cost == pytest.approx(seen[-1].true_cost, rel=1e-12)
    assert [r.time for r in seen] == sorted(r.time for r in seen) and seen[0].dynamics_evals > 0


def test_the_warm_up_is_taken_even_when_ipopt_stops_at_its_first_iterate():
    """Hanging at rest is nearly stationary for the smoothed swing-up too: to a loose alpha Ipopt stops at
    iteration 0 (the defect of the old backend, which ignored min_iter, on double-pendulum-friction). With
    min_iter = 3 it takes three iterations, then resumes and stops at once (its largest gap after three full steps,
    6e-6, within a feasibility tolerance as loose as alpha; at the default 1e-8 it would go on until
    they close)."""
    problem = problems.make("pendulum", horizon=100, dt=0.02)
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(4), 0.3, problem.horizon, 0, 0)
    for min_iter, iterations in [(0, 0), (3, 3)]:
        records = []
        solver = IpoptSolver(problem, IpoptOptions(feasibility_tol=1e-2))
        outcome = solver.solve_level(0, model, 1.0, problem.initial_controls(), 20, min_iter,
                                     lambda f, *_: records.append(f) or False)
        assert outcome.status == "converged" and len(records) == iterations
        assert [r["step"] > 0 for r in records] == [True] * iterations


def test_the_problem_chooses_ipopts_hessian_unless_the_caller_does(monkeypatch):
    chosen = []
    original = IpoptSolver.__init__

    def spy(self, problem, options=None, **kwargs):
        chosen.append(options.hessian)
        original(self, problem, options, **kwargs)

    monkeypatch.setattr(IpoptSolver, "__init__", spy)
    cartpole = problems.make("cartpole-friction", horizon=10)
    assert cartpole.defaults.ipopt.options.hessian == "block-bfgs"
    for options in (None, IpoptOptions(hessian="gauss-newton")):
        solve(cartpole, method="ipopt", max_iter=1, options=options)
    assert chosen == ["block-bfgs", "gauss-newton"]


def test_ipopt_gets_its_own_budgets_redraws_warmup_and_polish_from_the_problem(monkeypatch):
    lift = problems.make("cube-lift")
    assert rs_ocp.make_schedule(lift, "adaptive").warmup_iters == lift.defaults.schedule.warmup_iters == 100
    assert rs_ocp.make_schedule(lift, "adaptive", "ipopt").warmup_iters == lift.defaults.ipopt.warmup_iters == 20
    cube = problems.make("cube-slide")
    d = cube.defaults
    assert d.ipopt.warmup_iters is None
    assert rs_ocp.make_schedule(cube, "adaptive", "ipopt").warmup_iters == d.schedule.warmup_iters
    assert rs_ocp.make_schedule(cube, "adaptive", "ipopt").redraws == d.ipopt.redraws == 3
    assert rs_ocp.make_schedule(cube, "adaptive").redraws == d.schedule.redraws == 0
    quadrotor = problems.make("quadrotor-takeoff", horizon=10)
    assert quadrotor.defaults.ipopt.polish and not quadrotor.defaults.schedule.polish
    assert rs_ocp.make_schedule(quadrotor, "adaptive", "ipopt").polish
    assert not rs_ocp.make_schedule(quadrotor, "adaptive", "ddp").polish
    assert not rs_ocp.make_schedule(cube, "adaptive", "ipopt").polish   # None: the problem's own polish
    pendulum = problems.make("pendulum", horizon=20)
    assert pendulum.defaults.ipopt.redraws is None
    assert rs_ocp.make_schedule(pendulum, "adaptive", "ipopt").redraws == pendulum.defaults.schedule.redraws
    budgets = {}
    monkeypatch.setattr(rs_ocp.solvers, "run_continuation",
                        lambda *a, method, max_iter, max_iter_per_level, smoothing, **k: budgets.update(
                            {method: (max_iter, max_iter_per_level, smoothing.samples)})
                        or SimpleNamespace(extra={}, status="converged"))
    for method in ("ddp", "ipopt"):
        solve(cube, method=method, smoothing=Smoothing())
    assert budgets == {"ddp": (d.ddp.max_iter, d.ddp.max_iter_per_level, d.ddp.samples),
                       "ipopt": (d.ipopt.max_iter, d.ipopt.max_iter_per_level, d.ipopt.samples)}
    assert d.ddp.max_iter != d.ipopt.max_iter and d.ddp.samples != d.ipopt.samples
    solve(cube, method="ipopt", smoothing=Smoothing(2))
    assert budgets["ipopt"][2] == 2   # the caller's M wins
    from rs_ocp.studies import _schedule_runs
    runs = _schedule_runs("cube-slide", None, ["ddp", "ipopt"], ["adaptive"], 1)
    assert [(r.method, r.samples, r.variant) for r in runs] == [("ddp", 4, "ddp-adaptive"),
                                                                  ("ipopt", 8, "ipopt-adaptive")]


def test_the_cli_and_the_benchmark_take_each_backends_default_m(monkeypatch):
    """`rs-ocp solve` and `rs-ocp benchmark --solve` fill M in as `solve` does: Ipopt's own on the cubes."""
    import argparse

    from rs_ocp import bench, cli
    cube = problems.make("cube-slide")
    assert cube.defaults.ddp.samples != cube.defaults.ipopt.samples
    for method, expected in (("ddp", cube.defaults.ddp.samples), ("ipopt", cube.defaults.ipopt.samples)):
        args = argparse.Namespace(samples=None, max_samples=None, method=method, smoothing="adaptive",
                                  estimator="first-order")
        assert cli._smoothing_args(args, cube).samples == expected
    seen = []

    def timed_solve(problem, smoothing, **kwargs):
        seen.append(smoothing.samples)
        return argparse.Namespace(wall_time=0.0, iterations=0, cost=0.0, success=False)

    monkeypatch.setattr(bench, "_timed_solve", timed_solve)
    bench.solve_times("cube-slide", method="ipopt")
    assert seen == [cube.defaults.ipopt.samples] * 2   # compiled, then reference
