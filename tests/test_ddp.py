"""DDP / RDDP: against the LQ optimum, on the pendulum, determinism, bad input, non-finite rollouts."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import Smoothing, solve
from rs_ocp.dynamics.base import Dynamics, StateSpace
from tests.conftest import lq_problem


def lq_optimum(problem):
    """The LQ optimum by one dense least-squares solve over all controls (independent of any recursion)."""
    dyn, n = problem.dynamics, problem.horizon
    nx, nu = dyn.nx, dyn.nu
    A, B = dyn.A, dyn.B
    # x_t = Phi_t x0 + sum_{s<t} Gamma_{t,s} u_s
    phi = [np.linalg.matrix_power(A, t) for t in range(n + 1)]
    gamma = np.zeros((n + 1, nx, n * nu))
    for t in range(1, n + 1):
        for s in range(t):
            gamma[t, :, s * nu:(s + 1) * nu] = phi[t - 1 - s] @ B
    run_state = problem.running_cost.terms[1]
    w_u = problem.running_cost.terms[0].weight
    rows, rhs = [], []
    for t in range(n + 1):
        w = problem.terminal_cost.weights if t == n else run_state.weights
        target = problem.terminal_cost.reference if t == n else run_state.reference
        rows.append(np.sqrt(w)[:, None] * gamma[t])
        rhs.append(np.sqrt(w) * (target - phi[t] @ problem.x0))
    rows.append(np.sqrt(w_u) * np.eye(n * nu))
    rhs.append(np.zeros(n * nu))
    u = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return u.reshape(n, nu)


def test_ddp_solves_linear_quadratic_problem_in_one_iteration():
    problem = lq_problem()
    res = solve(problem, schedule=rs_ocp.NoSmoothing(1e-7), options=rs_ocp.DDPOptions(reg_init=0.0, reg_min=0.0))
    u_star = lq_optimum(problem)
    assert res.status == "converged"
    assert res.iterations == 1          # one Newton step, then the next backward pass finds Q_u ~ 0
    assert res.history[0].step == 1.0
    np.testing.assert_allclose(res.us, u_star, rtol=0, atol=1e-10 * np.abs(u_star).max())
    assert res.cost == pytest.approx(problem.cost(problem.rollout(u_star), u_star), rel=1e-10)


def test_classical_ddp_stays_hanging_on_the_pendulum():
    problem = problems.make("pendulum")
    res = solve(problem)
    assert res.history[0].qu_inf == 0.0       # the gradient is exactly zero at the hanging position
    assert res.status == "converged" and not res.success
    np.testing.assert_array_equal(res.us, 0.0)
    assert res.cost == pytest.approx(2.0 * 4.0)  # w_p ||(0,0,-l) - (0,0,l)||^2 = 2 * 4


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rddp_swings_the_pendulum_up(seed):
    problem = problems.make("pendulum")
    res = solve(problem, smoothing=Smoothing(samples=4), seed=seed)
    assert res.success, res.message
    assert res.status == "converged"
    assert res.cost < 0.2                        # from 8.0 at the hanging position
    eps = [r.eps for r in res.history]
    assert eps == sorted(eps, reverse=True) and eps[-1] < eps[0]


def test_zero_order_estimator_escapes_the_hanging_position():
    problem = problems.make("pendulum")
    # the zero-order estimate of Fu keeps a variance that does not vanish with eps, so ||Q_u|| stalls near
    # 1e-3 and convergence is slow (see the estimator study); the escape itself takes a few iterations
    res = solve(problem, smoothing=Smoothing(samples=4, estimator="zero-order"), seed=0, max_iter=20)
    assert res.cost < 0.5 and res.estimator == "zero-order"
    assert res.dynamics_evals > res.jacobian_evals      # the extra nominal evaluation per node


def test_same_seed_same_result_bit_for_bit():
    problem = problems.make("pendulum", horizon=100, dt=0.02)
    a = solve(problem, smoothing=Smoothing(samples=4), seed=7, max_iter=8)
    b = solve(problem, smoothing=Smoothing(samples=4), seed=7, max_iter=8)
    c = solve(problem, smoothing=Smoothing(samples=4), seed=8, max_iter=8)
    np.testing.assert_array_equal(a.us, b.us)
    assert [r.smoothed_cost for r in a.history] == [r.smoothed_cost for r in b.history]
    assert not np.array_equal(a.us, c.us)


def test_default_options_resample_as_the_problem_recommends():
    base = problems.make("pendulum", horizon=100, dt=0.02)
    ddp = dataclasses.replace(base.defaults.ddp, options=rs_ocp.DDPOptions(resample="sub-problem"))
    frozen = dataclasses.replace(base, defaults=dataclasses.replace(base.defaults, ddp=ddp))
    kw = dict(smoothing=Smoothing(samples=4), seed=7, max_iter=8)
    by_default = solve(frozen, **kw)
    explicit = solve(base, options=rs_ocp.DDPOptions(resample="sub-problem"), **kw)
    np.testing.assert_array_equal(by_default.us, explicit.us)
    assert not np.array_equal(by_default.us, solve(base, **kw).us)


class NaNAboveLimit(Dynamics):
    """x+ = x + u, but NaN when u > 1: a simulator that blows up for large controls."""

    def __init__(self):
        self.state, self.nu = StateSpace(1), 1

    def step(self, x, u):
        return x + u if u[0] <= 1.0 else np.full(1, np.nan)

    def linearize(self, x, u):
        return self.step(x, u), np.eye(1), np.eye(1)


def test_line_search_rejects_non_finite_rollouts():
    dyn = NaNAboveLimit()
    problem = rs_ocp.Problem(
        name="nan", dynamics=dyn, running_cost=rs_ocp.ControlCost(1, 1, 1e-3),
        terminal_cost=rs_ocp.StateCost(dyn.state, 1, np.array([1.0]), np.array([8.0])), x0=np.zeros(1),
        horizon=2, dt=1.0, success_fn=lambda xs, us: True, success_description="-",
        defaults=rs_ocp.SolverDefaults(rs_ocp.AdaptiveSchedule(eps0=0.1, alpha0=1e-3, eps_min=1e-3, alpha_min=1e-6)))
    res = solve(problem, max_iter=30)
    assert np.all(np.isfinite(res.xs)) and np.isfinite(res.cost)
    assert res.history[0].step < 1.0          # the full Newton step (u = 4) was rejected
    assert np.all(res.us <= 1.0)
    assert all(np.isfinite(r.smoothed_cost) for r in res.history)


class TestBadInput:
    problem = problems.make("pendulum", horizon=10)

    def test_wrong_initial_control_shape(self):
        with pytest.raises(ValueError, match="us_init"):
            solve(self.problem, us_init=np.zeros((9, 1)))

    def test_nan_initial_controls(self):
        us = np.zeros((10, 1))
        us[3] = np.nan
        with pytest.raises(ValueError, match="us_init"):
            solve(self.problem, us_init=us)

    def test_inf_initial_controls(self):
        with pytest.raises(ValueError, match="us_init"):
            solve(self.problem, us_init=np.full((10, 1), np.inf))

    @pytest.mark.parametrize("u_init", [np.zeros(2), np.array([np.nan])])
    def test_bad_problem_initial_control(self, u_init):
        with pytest.raises(ValueError, match="u_init"):
            dataclasses.replace(self.problem, u_init=u_init)

    def test_problem_initial_control_is_where_the_solvers_start(self):
        problem = dataclasses.replace(self.problem, u_init=np.array([0.7]))
        np.testing.assert_array_equal(problem.initial_controls(), np.full((10, 1), 0.7))
        res = solve(problem, max_iter=1)
        first = solve(problem, us_init=np.full((10, 1), 0.7), max_iter=1)
        from_zero = solve(self.problem, max_iter=1)
        assert res.history[0].true_cost == first.history[0].true_cost != from_zero.history[0].true_cost

    def test_unknown_method(self):
        with pytest.raises(ValueError, match="method"):
            solve(self.problem, method="sqp")

    def test_unknown_schedule(self):
        with pytest.raises(ValueError, match="schedule"):
            solve(self.problem, schedule="cosine")

    def test_bad_iteration_budget(self):
        with pytest.raises(ValueError, match="max_iter"):
            solve(self.problem, max_iter=0)

    def test_smoothing_of_wrong_type(self):
        with pytest.raises(TypeError, match="smoothing"):
            solve(self.problem, smoothing=4)

    @pytest.mark.parametrize("x0", [np.zeros(3), np.array([0.0, np.nan])])
    def test_bad_initial_state(self, x0):
        p = self.problem
        with pytest.raises(ValueError, match="x0"):
            rs_ocp.Problem(name="p", dynamics=p.dynamics, running_cost=p.running_cost,
                           terminal_cost=p.terminal_cost, x0=x0, horizon=10, dt=p.dt, success_fn=p.success_fn,
                           success_description="", defaults=p.defaults)

    def test_unknown_problem_name(self):
        with pytest.raises(ValueError, match="unknown problem name 'pendulm'"):
            problems.make("pendulm")

    def test_bad_problem_parameter(self):
        with pytest.raises(ValueError, match="mass"):
            problems.make("pendulum", mass=-1.0)


def test_true_cost_is_the_cost_of_the_rollout_and_nan_when_it_overflows():
    problem = lq_problem()
    us = np.random.default_rng(1).standard_normal((problem.horizon, problem.nu))
    assert problem.true_cost(us) == problem.cost(problem.rollout(us), us)
    blowing_up = rs_ocp.Problem(name="blow-up", dynamics=rs_ocp.LinearDynamics(1e300 * np.eye(2), np.eye(2)),
                                running_cost=rs_ocp.ControlCost(2, 2, 1.0),
                                terminal_cost=rs_ocp.ControlCost(2, 2, 1.0), x0=np.ones(2), horizon=3, dt=0.1,
                                success_fn=lambda xs, us: True, success_description="always",
                                defaults=problem.defaults)
    with np.errstate(over="ignore", invalid="ignore"):
        assert np.isnan(blowing_up.true_cost(np.zeros((3, 2))))


class BreaksAboveHeight(Dynamics):
    """x+ = x + 1 - (u - 1)^2, NaN once x+ > limit: a user's model that breaks for large states. A step rises
    by at most 1, at u = 1; under noise of size eps its samples' mean rises eps^2 less (smoothing lowers a
    concave step), so the smoothed rollout stays finite below a noise-free one that crosses the limit."""

    def __init__(self, limit):
        self.state, self.nu, self.limit = StateSpace(1), 1, limit

    def step(self, x, u):
        nxt = x + 1.0 - (u - 1.0) ** 2
        return nxt if nxt[0] <= self.limit else np.full(1, np.nan)

    def linearize(self, x, u):
        return self.step(x, u), np.eye(1), np.full((1, 1), 2.0 - 2.0 * u[0])


def test_a_step_whose_noise_free_rollout_breaks_is_refused():
    """With eps = 0.5 and M = 4 over 20 nodes, the smoothed optimum u = 1 - mean(w) rolls out finite on the
    samples (their highest last state about 16.4) but to about 18.8 > 17.5 noise-free: accepting it would
    return controls whose true cost is NaN."""
    dyn = BreaksAboveHeight(limit=17.5)
    problem = rs_ocp.Problem(
        name="breaks", dynamics=dyn, running_cost=rs_ocp.ControlCost(1, 1, 1e-4),
        terminal_cost=rs_ocp.StateCost(dyn.state, 1, np.array([1.0]), np.array([25.0])), x0=np.zeros(1),
        horizon=20, dt=1.0, success_fn=lambda xs, us: True, success_description="-",
        defaults=rs_ocp.SolverDefaults(rs_ocp.AdaptiveSchedule(eps0=0.5, alpha0=1e-6, eps_min=0.5, alpha_min=1e-6)))
    smoothed = rs_ocp.SmoothedDynamics.for_sub_problem(dyn, Smoothing(4), 0.5, problem.horizon, seed=0, level=0)
    optimum = 1.0 - 0.5 * smoothed.samples.mean(axis=1)       # (N, 1): each node's smoothed step is highest there
    assert np.all(np.isfinite(smoothed.rollout(problem.x0, optimum)[0]))
    assert np.isnan(problem.true_cost(optimum))              # the trap is set
    res = solve(problem, smoothing=Smoothing(4), schedule="fixed", seed=0, max_iter=40,
                options=rs_ocp.DDPOptions(resample="sub-problem"))
    assert np.isfinite(res.cost) and res.status != "diverged"
    assert all(np.isfinite(h.true_cost) for h in res.history)
    assert 16.0 < res.xs[-1, 0] <= 17.5     # it still climbs, up to the limit


class NaNBeyond(rs_ocp.Cost):
    """(x - 8)^2 on the terminal node, NaN beyond x = 1: a user's cost that breaks for large states."""

    ndx = nu = 1

    def value(self, x, u):
        return float((x[0] - 8.0) ** 2) if x[0] <= 1.0 else float("nan")

    def derivatives(self, x, u):
        out = self._zero(self.value(x, u))
        out.lx[0], out.lxx[0, 0] = 2.0 * (x[0] - 8.0), 2.0
        return out


@pytest.mark.parametrize("method", ["ddp", "ipopt"])
def test_a_cost_that_is_nan_is_a_divergence_never_a_success(method):
    dyn = rs_ocp.LinearDynamics(np.eye(1), np.eye(1))
    problem = rs_ocp.Problem(
        name="nan-cost", dynamics=dyn, running_cost=rs_ocp.ControlCost(1, 1, 1e-3),
        terminal_cost=NaNBeyond(), x0=np.full(1, 2.0), horizon=3, dt=1.0, success_fn=lambda xs, us: True,
        success_description="always",
        defaults=rs_ocp.SolverDefaults(rs_ocp.AdaptiveSchedule(eps0=0.1, alpha0=1e-3, eps_min=1e-3, alpha_min=1e-6)))
    res = solve(problem, method=method, max_iter=5)
    assert res.status == "diverged" and not res.success and not np.isfinite(res.cost)
    assert "cost" in res.message



def test_the_result_says_how_each_sub_problem_ended():
    """Result.extra["sub_problems"]: per sub-problem its noise, precision and end; a converged one below its
    alpha, a budget-limited one at the per-level budget."""
    res = rs_ocp.solve(problems.make("pendulum-friction", horizon=60), smoothing=rs_ocp.Smoothing(4), seed=0)
    ends = res.extra["sub_problems"]
    assert [e["level"] for e in ends] == list(range(len(ends))) and ends[-1]["iterations"] == res.iterations
    assert all(e["qu_inf"] < e["alpha"] for e in ends if e["status"] == "converged")
    assert any(e["status"] == "converged" for e in ends)
    assert [e["eps"] for e in ends] == sorted((e["eps"] for e in ends), reverse=True)


@pytest.mark.parametrize("schedule,resample", [("none", "iteration"), ("fixed", "sub-problem")])
def test_accepted_steps_decrease_the_cost_they_are_judged_on(schedule, resample):
    """The Armijo test accepts a step only if it lowers the cost of the sub-problem it solves: on the true
    problem (classical DDP) and on one frozen smoothed problem (one sample set), the recorded cost never rises
    from one iteration to the next, and the steps taken lower it. (Here full steps descend, so a flipped sign
    of the predicted decrease passes this; the scripted line search below is the test that catches it.)"""
    problem = problems.make("pendulum", horizon=100, dt=0.02)
    us = np.random.default_rng(3).normal(0.0, 2.0, (problem.horizon, problem.nu))
    res = solve(problem, smoothing=Smoothing(4) if schedule == "fixed" else None, schedule=schedule, seed=0,
                us_init=us, max_iter=25, options=rs_ocp.DDPOptions(resample=resample))
    costs = [h.smoothed_cost for h in res.history]
    assert len(costs) >= 10
    assert all(b <= a for a, b in zip(costs, costs[1:]))
    taken = [(a, h) for a, h in zip(costs, res.history[1:]) if h.step > 0]
    assert taken and all(h.smoothed_cost < a for a, h in taken)


def test_the_line_search_takes_the_first_step_with_sufficient_decrease():
    """Step lengths 1, 1/2, ... on a scripted rollout: a full step that raises the cost by 1e-9 is refused
    (a flipped sign of the predicted decrease in the Armijo test would take it), a half step that lowers it
    by less than the Armijo fraction of its predicted decrease is refused too, and the quarter step, which
    lowers it enough, is taken."""
    from rs_ocp.backends import Policy
    from rs_ocp.solvers.ddp import DDPSolver, _Linearization

    problem = lq_problem()
    solver = DDPSolver(problem)
    options = solver.options
    us = np.zeros((problem.horizon, problem.nu))
    lin = _Linearization(None, None, None, type("C", (), {"cost": 10.0})(), 10.0)
    policy = Policy(np.zeros_like(us), np.zeros((problem.horizon, problem.nu, 2)), dv1=-2.0, dv2=1.0, qu_inf=1.0)

    def predicted(a):
        return -(a * policy.dv1 + a * a * policy.dv2)     # 2a - a^2: 1 at a = 1, 0.75 at 1/2, 0.4375 at 1/4

    scripted = {1.0: 10.0 + 1e-9, 0.5: 10.0 - 0.5 * options.armijo * predicted(0.5), 0.25: 10.0 - 0.3}
    solver.rollouts = lambda model, lin, us, policy, steps: [
        (problem.rollout(us + a), us + a, scripted.get(a, 11.0), scripted.get(a, 11.0), None, problem.horizon)
        for a in steps]
    model = rs_ocp.SmoothedDynamics.true(problem.dynamics)
    step, us_new, cost, (true_cost, violation, _), _ = solver._line_search(model, lin, us, policy, 10.0)
    assert violation == 0.0   # no constraints
    assert step == 0.25 and cost == true_cost == 10.0 - 0.3
    assert lin.cost - cost >= options.armijo * predicted(step)


@pytest.mark.parametrize("name", ["pendulum", "cartpole-friction"])
def test_a_solve_rolls_each_controls_out_on_the_true_dynamics_once(name):
    """The line search's accepted step, the end of its sub-problem and the Result judge the same controls: the
    solve remembers their true rollout (TrueEvaluations) instead of making it again."""
    problem = problems.make(name)
    calls = []
    rollout = problem.rollout
    problem.rollout = lambda us: (calls.append(np.asarray(us).tobytes()), rollout(us))[1]
    result = solve(problem, smoothing=Smoothing(), seed=0, threads=1)
    assert result.iterations > 10
    assert len(calls) == len(set(calls))
    assert len(calls) <= result.iterations + 1
    assert np.array_equal(result.xs, rollout(result.us))
