"""Constraints (rs_ocp.constraints) on both solvers: Jacobians against finite differences at random states,
the augmented Lagrangian's derivatives, the constrained pendulum swing-up against a plain CasADi Opti
transcription, the multipliers, warm starts, the closed-loop policy, and bad input refused by name."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp.constraints import (FramePositionBound, FramePositionEquality, FrameVelocityEquality,
                                FunctionConstraint, JointVelocityBound, StateBound, StateEquality)
from rs_ocp.solvers.augmented_lagrangian import AugmentedLagrangian


def _random_state(problem, rng):
    state = problem.dynamics.state
    dx = rng.normal(size=state.ndx)
    return state.integrate(problem.x0, dx)


def _numeric_jacobian(f, state, x, h=1e-6):
    """d f(integrate(x, dx)) / d dx at dx = 0, central differences."""
    cols = []
    for i in range(state.ndx):
        e = np.zeros(state.ndx)
        e[i] = h
        cols.append((f(state.integrate(x, e)) - f(state.integrate(x, -e))) / (2 * h))
    return np.array(cols).T


def _pieces():
    quad = problems.make("quadrotor-takeoff", horizon=5)
    pend = problems.make("pendulum", horizon=5)
    model, state = quad.dynamics.model, quad.dynamics.state
    return [
        (quad, FramePositionBound(model, "base_link", lower=0.05, upper=2.0, axis="z")),
        (quad, FramePositionEquality(model, "base_link", [0.1, -0.2, 1.0])),
        (quad, FrameVelocityEquality(model, "base_link")),
        (quad, StateEquality(state, range(model.nq, state.nx), 0.0)),
        (quad, JointVelocityBound(state, 2.0)),
        (pend, StateBound(pend.dynamics.state, ["pivot [rad]"], -1.0, 2.0, state_names=pend.state_names)),
        (pend, StateEquality(pend.dynamics.state, [0, 1], [np.pi, 0.0])),
    ]


@pytest.mark.parametrize("k", range(7))
def test_constraint_jacobians_match_finite_differences_at_random_states(k):
    problem, c = _pieces()[k]
    rng = np.random.default_rng(k)
    state = problem.dynamics.state
    for _ in range(5):
        x = _random_state(problem, rng)
        gx, gu = c.jacobians(x, None)
        assert gu is None and gx.shape == (c.dim, state.ndx)
        np.testing.assert_allclose(gx, _numeric_jacobian(lambda y: c.value(y, None), state, x), atol=1e-6)


def test_frame_pieces_measure_the_frame():
    quad = problems.make("quadrotor-takeoff", horizon=5)
    model = quad.dynamics.model
    x = quad.x0.copy()
    x[:3] = [0.3, -0.1, 0.7]
    x[7:10] = [0.5, 0.0, -1.0]   # the free flyer's linear velocity, in its (here unrotated) frame
    np.testing.assert_allclose(FramePositionEquality(model, "base_link", [0.3, -0.1, 1.0]).value(x, None),
                               [0.0, 0.0, -0.3], atol=1e-12)
    np.testing.assert_allclose(FrameVelocityEquality(model, "base_link").value(x, None), [0.5, 0.0, -1.0],
                               atol=1e-12)
    bound = FramePositionBound(model, "base_link", lower=0.05, upper=0.6)
    np.testing.assert_allclose(bound.value(x, None), [0.1, -0.65], atol=1e-12)   # above the upper bound
    assert bound.violation(bound.value(x, None)).max() == pytest.approx(0.1)


def test_augmented_lagrangian_derivatives_are_those_of_its_value():
    problem = problems.make("pendulum", horizon=6, constrained=True, max_velocity=0.5)
    al = AugmentedLagrangian(problem, penalty=3.0, factor=10.0, penalty_max=1e8)
    rng = np.random.default_rng(0)
    us = rng.normal(size=(6, 1)) * 20
    xs = problem.rollout(us)
    al.update(xs, us, solved=True)   # non-zero multipliers, some inequality rows active
    d = problem.cost_derivatives(xs, us)
    base = d.cost
    al.add_derivatives(d, xs, us)
    assert d.cost - base == pytest.approx(al.value(xs, us))
    state = problem.dynamics.state
    for t in (2, 6):
        def value_at(y, t=t):
            moved = xs.copy()
            moved[t] = y
            return np.array([al.value(moved, us)])
        numeric = _numeric_jacobian(value_at, state, xs[t])[0]
        base_lx = problem.cost_derivatives(xs, us).lx[t]
        np.testing.assert_allclose(d.lx[t] - base_lx, numeric, rtol=1e-6, atol=1e-6)


def test_augmented_lagrangian_updates_multipliers_and_raises_the_penalty_by_its_rules():
    problem = problems.make("pendulum", horizon=6, constrained=True, max_velocity=0.5)
    al = AugmentedLagrangian(problem, penalty=2.0, factor=10.0, penalty_max=1e3)
    us = np.full((6, 1), 100.0)
    xs = problem.rollout(us)
    g = problem.constraints[0].value(xs[3], None)   # |v| <= 0.5 at x_3: the row v - 0.5 > 0 is violated
    assert g[0] > 0
    al.start_sub_problem(final=False)
    v0 = al.update(xs, us, solved=False)   # an update on an iteration count, not the last sub-problem
    assert v0 == pytest.approx(problem.max_violation(xs, us)) and al.penalty == 2.0
    assert al.multipliers[0][2][0] == pytest.approx(2.0 * g[0]) and al.multipliers[0][2][1] == 0.0
    h = problem.constraints[1].value(xs[-1], None)
    np.testing.assert_allclose(al.multipliers[1][0], 2.0 * h)   # equalities: nu + mu h, any sign
    al.update(xs, us, solved=True)     # the first comparison of the sub-problem: the violation did not fall
    assert al.penalty == 2.0           # ... than that of the previous solved update, inf
    al.update(xs, us, solved=True)
    assert al.penalty == 20.0
    al.start_sub_problem(final=True)
    al.update(xs, us, solved=False)
    al.update(xs, us, solved=False)
    al.update(xs, us, solved=False)
    assert al.penalty == 1e3          # raised twice in the last sub-problem, capped at penalty_max


def _opti_swing_up(problem, max_velocity, x_init=None, u_init=None):
    """The swing-up as a plain CasADi Opti NLP (the pendulum's semi-implicit Euler step written out), with
    |theta_dot| <= max_velocity and the terminal equalities (None: the unconstrained problem), solved by Ipopt
    to 1e-12: (cost, us)."""
    prm = problem.params
    m, length, dt, n, g = prm["mass"], prm["length"], problem.dt, problem.horizon, 9.81
    inertia = m * length ** 2 * (1 + 1e-6)

    def step(x, u):
        v = x[1] + dt * (u - m * g * length * ca.sin(x[0])) / inertia
        return ca.vertcat(x[0] + dt * v, v)

    rng = np.random.default_rng(0)
    for _ in range(3):   # the transcription's step is the problem's
        x, u = rng.normal(size=2), rng.normal(size=1)
        np.testing.assert_allclose(np.array(step(ca.DM(x), u[0])).ravel(), problem.dynamics.step(x, u), atol=1e-12)
    opti = ca.Opti()
    xs, us = opti.variable(2, n + 1), opti.variable(1, n)
    opti.subject_to(xs[:, 0] == problem.x0)
    for t in range(n):
        opti.subject_to(xs[:, t + 1] == step(xs[:, t], us[0, t]))
    if max_velocity is not None:
        opti.subject_to(opti.bounded(-max_velocity, xs[1, 1:], max_velocity))
        opti.subject_to(xs[:, n] == ca.DM([np.pi, 0.0]))
    tip = ca.vertcat(-length * ca.sin(xs[0, n]), 0, -length * ca.cos(xs[0, n]))
    cost = prm["w_u"] * ca.sumsqr(us) + prm["w_p"] * ca.sumsqr(tip - ca.DM([0, 0, length]))
    opti.minimize(cost)
    if x_init is not None:
        opti.set_initial(xs, x_init.T)
        opti.set_initial(us, u_init.T)
    opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes", "tol": 1e-12})
    sol = opti.solve()
    return float(sol.value(cost)), np.asarray(sol.value(us)).reshape(n, 1)


@pytest.fixture(scope="module")
def swing_up():
    problem = problems.make("pendulum", constrained=True)
    reference, us_ref = _opti_swing_up(problem, 6.0)
    return problem, reference, us_ref


def test_ipopt_backend_finds_the_optimum_of_a_plain_opti_transcription(swing_up):
    problem, reference, us_ref = swing_up
    assert problem.max_violation(problem.rollout(us_ref), us_ref) < 1e-8
    r = rs_ocp.solve(problem, "ipopt", options=rs_ocp.IpoptOptions(hessian="limited-memory"))
    assert r.status == "converged" and r.success
    assert r.cost == pytest.approx(reference, rel=1e-6)
    assert r.max_violation <= 1e-6
    lam = r.sensitivities["lam_constraint_1"]   # the terminal equalities' multipliers: nonzero, one node
    assert lam.shape == (1, 2) and np.all(np.abs(lam) > 1e-6)


def test_ipopt_backend_matches_opti_on_the_smooth_unconstrained_swing_up():
    """Started 0.5 rad from hanging (at rest hanging, zero torques are a stationary point of both NLPs)."""
    problem = dataclasses.replace(problems.make("pendulum"), x0=np.array([0.5, 0.0]))
    reference, us_ref = _opti_swing_up(problem, None)
    r = rs_ocp.solve(problem, "ipopt")
    assert r.status == "converged" and r.success
    assert r.cost == pytest.approx(reference, rel=1e-6)
    np.testing.assert_allclose(r.us, us_ref, atol=1e-3 * np.abs(us_ref).max())


def test_ipopt_gauss_newton_point_is_a_kkt_point_of_the_opti_transcription(swing_up):
    """The default Gauss-Newton Hessian lands in another local optimum of this non-convex NLP (swinging the
    other way); Opti started there stays at it."""
    problem = swing_up[0]
    r = rs_ocp.solve(problem, "ipopt", options=rs_ocp.IpoptOptions(feasibility_tol=1e-10))
    assert r.status == "converged" and r.max_violation <= 1e-6
    cost, _ = _opti_swing_up(problem, 6.0, r.xs, r.us)
    assert r.cost == pytest.approx(cost, rel=1e-6)


def test_ddp_augmented_lagrangian_reaches_the_opti_optimum(swing_up):
    problem, reference, _ = swing_up
    r = rs_ocp.solve(problem, "ddp", max_iter=300)
    assert r.status == "converged" and r.success
    assert r.max_violation <= 1e-4
    assert r.cost == pytest.approx(reference, rel=1e-4)
    detail = r.extra["sub_problems"][-1]
    assert detail["violation"] <= problem.constraint_tol and detail["penalty"] > 1.0
    assert r.history[-1].violation == pytest.approx(r.max_violation)


def test_an_active_velocity_bound_is_held_by_both_backends():
    problem = problems.make("pendulum", constrained=True, max_velocity=3.0)
    reference, _ = _opti_swing_up(problem, 3.0)
    ipopt = rs_ocp.solve(problem, "ipopt", options=rs_ocp.IpoptOptions(hessian="limited-memory"))
    ddp = rs_ocp.solve(problem, "ddp", max_iter=400)
    for r, tol in ((ipopt, 1e-6), (ddp, 1e-4)):
        assert r.max_violation <= tol
        assert np.max(np.abs(r.xs[:, 1])) == pytest.approx(3.0, abs=tol)   # the bound is active
    assert ipopt.cost == pytest.approx(reference, rel=1e-6)
    assert ddp.cost == pytest.approx(reference, rel=1e-4)


def test_constrained_result_saves_and_loads_its_violation_and_multipliers(tmp_path, swing_up):
    problem = swing_up[0]
    r = rs_ocp.solve(problem, "ddp", max_iter=300)
    loaded = rs_ocp.Result.load(r.save(tmp_path / "run"))
    assert loaded.max_violation == r.max_violation
    assert sorted(loaded.sensitivities) == sorted(r.sensitivities) == ["K", "k", "lam_constraint_0",
                                                                       "lam_constraint_1"]
    for key, value in r.sensitivities.items():
        np.testing.assert_array_equal(loaded.sensitivities[key], value)


def test_warm_start_from_a_result_takes_fewer_iterations(swing_up):
    problem = swing_up[0]
    options = rs_ocp.IpoptOptions(hessian="limited-memory")
    cold = rs_ocp.solve(problem, "ipopt", options=options)
    warm = rs_ocp.solve(problem, "ipopt", options=options, init=cold)
    assert warm.iterations < cold.iterations / 2
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)
    ddp = rs_ocp.solve(problem, "ddp", max_iter=300)
    again = rs_ocp.solve(problem, "ddp", max_iter=300, init=ddp)   # controls and multipliers
    assert again.iterations < ddp.iterations / 2 and again.max_violation <= 1e-4


def test_closed_loop_replays_the_result_and_rejects_a_perturbation():
    problem = problems.make("pendulum", horizon=200, dt=1e-2)
    r = rs_ocp.solve(problem, "ddp")
    xs, us = r.closed_loop(problem)
    np.testing.assert_allclose(xs, r.xs, atol=1e-10)
    np.testing.assert_allclose(us, r.us, atol=1e-10)
    x0 = problem.x0 + np.array([0.05, 0.0])
    x_open = x0
    for u in r.us:
        x_open = problem.dynamics.step(x_open, u)
    xs_closed, _ = r.closed_loop(problem, x0)
    assert np.abs(xs_closed[-1] - r.xs[-1]).max() < 0.2 * np.abs(x_open - r.xs[-1]).max()
    ipopt = rs_ocp.solve(problem, "ipopt")   # no gains of its own: the LQR gains along it
    assert "K" not in ipopt.sensitivities
    xs_ipopt, _ = ipopt.closed_loop(problem, x0)
    np.testing.assert_allclose(ipopt.closed_loop(problem)[0], ipopt.xs, atol=1e-10)
    x_open = x0
    for u in ipopt.us:
        x_open = problem.dynamics.step(x_open, u)
    assert np.abs(xs_ipopt[-1] - ipopt.xs[-1]).max() < 0.2 * np.abs(x_open - ipopt.xs[-1]).max()


def test_the_problems_state_guess_starts_multiple_shooting_unless_the_caller_gives_a_guess(swing_up):
    plain = swing_up[0]
    goal = np.array([np.pi, 0.0])
    line = rs_ocp.interpolated_states(plain.dynamics.state, plain.x0, goal, plain.horizon)
    guessed = dataclasses.replace(plain, xs_init=line)
    options = dict(options=rs_ocp.IpoptOptions(hessian="limited-memory"), max_iter=3)
    with_guess = rs_ocp.solve(guessed, "ipopt", **options)
    np.testing.assert_array_equal(with_guess.us, rs_ocp.solve(plain, "ipopt", xs_init=line, **options).us)
    cold = rs_ocp.solve(plain, "ipopt", **options)
    assert np.abs(with_guess.us - cold.us).max() > 1e-3   # the guess changes the iterates
    zeros = np.zeros((plain.horizon, plain.nu))   # the caller's controls: their rollout, not the problem's guess
    np.testing.assert_array_equal(rs_ocp.solve(guessed, "ipopt", us_init=zeros, **options).us, cold.us)
    np.testing.assert_array_equal(rs_ocp.solve(guessed, "ddp", max_iter=3).us,
                                  rs_ocp.solve(plain, "ddp", max_iter=3).us)   # single shooting: unused
    with pytest.raises(ValueError, match=rf"xs_init must have shape \({plain.horizon + 1}, 2\)"):
        dataclasses.replace(plain, xs_init=line[:-1])
    with pytest.raises(ValueError, match="xs_init.*NaN"):
        dataclasses.replace(plain, xs_init=np.where(np.arange(plain.horizon + 1)[:, None] == 5, np.nan, line))
    with pytest.raises(ValueError, match=r"xs_init\[0\] must be the problem's x0"):
        dataclasses.replace(plain, xs_init=line + 0.1)


def test_interpolated_states_are_evenly_spaced_on_the_state_manifold():
    state = problems.make("quadrotor-takeoff", horizon=10).dynamics.state
    x0 = problems.make("quadrotor-takeoff", horizon=10).x0
    goal = x0.copy()
    goal[:3] += [0.3, -0.2, 1.0]
    goal[3:7] = [0.0, 0.0, np.sin(0.6), np.cos(0.6)]   # 1.2 rad of yaw (x, y, z, w)
    goal[7:] = 0.5
    xs = rs_ocp.interpolated_states(state, x0, goal, 10)
    assert xs.shape == (11, len(x0))
    np.testing.assert_allclose(xs[0], x0, atol=1e-12)
    np.testing.assert_allclose(state.difference(xs[-1], goal), 0.0, atol=1e-12)
    steps = np.array([state.difference(xs[t], xs[t + 1]) for t in range(10)])
    np.testing.assert_allclose(steps, np.tile(state.difference(x0, goal) / 10, (10, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(xs[:, 3:7], axis=1), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="horizon"):
        rs_ocp.interpolated_states(state, x0, goal, 0)


def test_bad_constraints_are_refused_by_name():
    p = problems.make("pendulum", horizon=10)
    state = p.dynamics.state
    with pytest.raises(ValueError, match="lower must be <= upper"):
        StateBound(state, [1], 2.0, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        StateBound(state, [1], np.nan, 1.0)
    with pytest.raises(ValueError, match="NaN"):
        FramePositionBound(p.dynamics.model, "tip", lower=np.nan)
    with pytest.raises(ValueError, match="no frame named"):
        FramePositionBound(p.dynamics.model, "nowhere", lower=0.0)
    with pytest.raises(ValueError, match="no state named"):
        StateBound(state, ["speed"], -1.0, 1.0, state_names=p.state_names)
    wrong = FunctionConstraint(lambda x, u: np.zeros(3), lambda x, u: (np.zeros((2, 2)), np.zeros((2, 1))), 2, 2)
    with pytest.raises(ValueError, match=r"constraints\[0\].*shape \(2,\)"):
        dataclasses.replace(p, constraints=(wrong,))
    wrong_jac = FunctionConstraint(lambda x, u: np.zeros(2), lambda x, u: (np.zeros((2, 3)), np.zeros((2, 1))), 2, 2)
    with pytest.raises(ValueError, match=r"constraints\[0\].*jacobians"):
        dataclasses.replace(p, constraints=(wrong_jac,))
    with pytest.raises(ValueError, match=r"constraints\[1\].*x0 violates it"):
        dataclasses.replace(p, constraints=(StateBound(state, [1], -1, 1), StateBound(state, [0], 0.5, 1.0)))
    with pytest.raises(TypeError, match=r"constraints\[0\] must be"):
        dataclasses.replace(p, constraints=("theta <= 1",))
    with pytest.raises(ValueError, match="nodes must be < the horizon"):
        dataclasses.replace(p, constraints=(StateBound(state, [1], -1, 1, nodes=[3, 10]),))
    with pytest.raises(ValueError, match="no tangent direction"):
        StateBound(problems.make("cube-slide", horizon=3).dynamics.state, [3], -1, 1)   # a quaternion entry
    with pytest.raises(ValueError, match="xs_init: method 'ddp' is single shooting"):
        rs_ocp.solve(p, "ddp", xs_init=np.zeros((11, 2)))
    with pytest.raises(ValueError, match=r"xs_init must have shape \(11, 2\)"):
        rs_ocp.solve(p, "ipopt", xs_init=np.zeros((10, 2)))
    with pytest.raises(TypeError, match="init must be a rs_ocp.Result"):
        rs_ocp.solve(p, "ipopt", init="run-folder")


def test_cli_solve_starts_from_an_earlier_result(tmp_path, capsys):
    from rs_ocp.cli import main

    params = ["--param", "horizon=100", "--param", "dt=0.02", "--param", "constrained=True"]
    assert main(["solve", "pendulum", *params, "--method", "ipopt", "--smoothing", "none", "--quiet",
                 "--out", str(tmp_path / "cold")]) == 0
    cold = rs_ocp.Result.load(tmp_path / "cold")
    assert main(["solve", "pendulum", *params, "--method", "ipopt", "--smoothing", "none", "--quiet",
                 "--init", str(tmp_path / "cold"), "--out", str(tmp_path / "warm")]) == 0
    warm = rs_ocp.Result.load(tmp_path / "warm")
    assert cold.success and warm.success and cold.max_violation <= 1e-6
    assert warm.iterations < cold.iterations and warm.cost == pytest.approx(cold.cost, rel=1e-6)
    capsys.readouterr()
    assert main(["solve", "pendulum", "--param", "horizon=50", "--init", str(tmp_path / "cold"), "--quiet",
                 "--out", str(tmp_path / "other")]) == 2
    assert "--init" in capsys.readouterr().err
    assert main(["solve", "pendulum", "--init", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2


def test_a_constrained_problem_succeeds_only_within_its_tolerance():
    problem = problems.make("pendulum", horizon=100, dt=0.02, constrained=True)
    r = rs_ocp.solve(problem, "ipopt")
    assert r.success and r.max_violation <= 1e-6
    strict = dataclasses.replace(problem, constraint_tol=1e-12)
    assert strict.success(r.xs, r.us) == (r.max_violation <= 1e-12)
    unconstrained = dataclasses.replace(problem, constraints=())
    xs = problem.rollout(np.zeros((100, 1)))
    assert not problem.success(xs, np.zeros((100, 1))) and unconstrained.max_violation(xs, None) == 0.0
    with pytest.raises(ValueError, match="constraint_tol"):
        dataclasses.replace(problem, constraint_tol=0.0)


@pytest.mark.parametrize("name", ["quadrotor-takeoff", "cube-slide"])
def test_the_constrained_contact_tasks_start_feasible_for_their_path_constraints(name):
    problem = problems.make(name, constrained=True, horizon=10)
    xs = problem.rollout(problem.initial_controls())   # resting on the ground
    path = [c for c in problem.constraints if not c.terminal]
    assert path and rs_ocp.constraints.max_violation(path, xs, problem.initial_controls()) < 1e-6
    terminal = [c for c in problem.constraints if c.terminal]
    assert (name == "cube-slide") == (not terminal)


def test_symbolic_constraints_have_exact_jacobians_and_bind_a_symbolic_problem():
    from rs_ocp.symbolic import Residual, symbolic_constraint, symbolic_problem

    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    path = symbolic_constraint(ca.vertcat(u[0] * x[1] - 0.5, x[0] ** 2 - 4.0), x, u, name="power, position")
    rng = np.random.default_rng(3)
    for _ in range(5):
        xv, uv = rng.normal(size=2), rng.normal(size=1)
        gx, gu = path.jacobians(xv, uv)
        np.testing.assert_allclose(path.value(xv, uv), [uv[0] * xv[1] - 0.5, xv[0] ** 2 - 4.0])
        h = 1e-6
        num_x = np.array([(path.value(xv + h * e, uv) - path.value(xv - h * e, uv)) / (2 * h) for e in np.eye(2)]).T
        num_u = ((path.value(xv, uv + h) - path.value(xv, uv - h)) / (2 * h))[:, None]
        np.testing.assert_allclose(gx, num_x, atol=1e-7)
        np.testing.assert_allclose(gu, num_u, atol=1e-7)
    end = symbolic_constraint(x - ca.DM([1.0, 0.0]), x, kind="equality", terminal=True, name="rest at 1")
    problem = symbolic_problem("block", x, u, step=lambda x, u, dt: ca.vertcat(x[0] + dt * x[1], x[1] + dt * u[0]),
                               dt=0.1, horizon=20, x0=np.zeros(2), running=Residual(u, 1e-2),
                               terminal=Residual(x[0] - 1.5, 1.0),   # pulls past the constraint's x_N = 1
                               u_lower=[-2.0], u_upper=[2.0], constraints=[end, path])
    for method, tol in (("ipopt", 1e-6), ("ddp", 1e-4)):
        r = rs_ocp.solve(problem, method, max_iter=300)
        assert r.max_violation <= tol and abs(r.xs[-1, 0] - 1.0) <= tol, method


def test_compare_of_a_constrained_problem_reports_the_violation(tmp_path):
    from rs_ocp.studies import compare

    rows = compare("pendulum", out=tmp_path, params=dict(constrained=True, horizon=100, dt=0.02),
                   methods=["ddp", "ipopt"], variants=["none"], seeds=1, log=lambda line: None, workers=1)
    saved = [rs_ocp.Result.load(p.parent) for p in sorted(tmp_path.rglob("result.json"))]
    assert len(rows) == len(saved) == 2
    assert sorted(r["median_violation"] for r in rows) == sorted(r.max_violation for r in saved)
    assert all(r["median_violation"] <= 1e-4 for r in rows)
    assert "median_violation" in (tmp_path / "summary.md").read_text()
