"""Problems written as CasADi expressions: exact Jacobians in every friction mode, the batched smoothing layer
against the reference loop, the shipped Pinocchio pendulum reproduced, node-varying costs, derived defaults,
user factories on the command line, and bad input named."""

import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import Smoothing
from rs_ocp.cli import main
from rs_ocp.defaults import control_budget
from rs_ocp.symbolic import Residual, SymbolicCost, SymbolicDynamics, symbolic_problem

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
sys.path.insert(0, str(EXAMPLES))
import friction_systems  # noqa: E402

SYSTEMS = {"pendulum": (friction_systems.pendulum, dict(horizon=40)),
           "block": (friction_systems.block, dict(horizon=40)),
           "cartpole": (friction_systems.cartpole, dict(horizon=40))}


def central_differences(dynamics, x, u, h=1e-6):
    fx = np.column_stack([(dynamics.step(x + h * e, u) - dynamics.step(x - h * e, u)) / (2 * h)
                          for e in np.eye(len(x))])
    fu = np.column_stack([(dynamics.step(x, u + h * e) - dynamics.step(x, u - h * e)) / (2 * h)
                          for e in np.eye(len(u))])
    return fx, fu


@pytest.mark.parametrize("name", SYSTEMS)
def test_symbolic_jacobians_equal_central_differences_in_every_mode(name):
    """Random states and controls, some stuck and some slipping: where a central difference of step h does
    not cross the stick/slip boundary (the step stuck, or slipping, at x +- h and u +- h alike), the CasADi
    Jacobian equals it to 1e-6 relative (the differences' own truncation error is O(h^2) ~ 1e-12 of the
    second derivatives, rounding O(1e-16 / h) = 1e-10)."""
    factory, params = SYSTEMS[name]
    dyn = factory(**params).dynamics
    rng = np.random.default_rng(7)
    modes, checked = set(), 0
    for _ in range(300):
        x = rng.normal(0, 1.5, dyn.nx)
        if name == "block":
            x[1] = rng.choice([0.0, rng.normal(0, 1)])   # at rest (may stick) or moving
        u = rng.normal(0, rng.choice([0.3, 3.0, 10.0]), dyn.nu)
        v_index = 1 if name != "cartpole" else 3
        x_next, fx, fu = dyn.linearize(x, u)
        stuck = x_next[v_index] == 0.0
        near = [dyn.step(x + 1e-6 * d, u + 1e-6 * e)[v_index] == 0.0
                for d, e in zip(rng.normal(size=(8, dyn.nx)), rng.normal(size=(8, dyn.nu)))]
        if any(n != stuck for n in near):
            continue                                       # on the boundary: no derivative
        modes.add(bool(stuck))
        nfx, nfu = central_differences(dyn, x, u)
        scale = max(1.0, np.abs(nfx).max(), np.abs(nfu).max())
        np.testing.assert_allclose(fx, nfx, atol=1e-6 * scale)
        np.testing.assert_allclose(fu, nfu, atol=1e-6 * scale)
        checked += 1
    assert modes == {True, False} and checked > 200


def test_the_symbolic_friction_pendulum_is_the_pinocchio_one():
    """The same physics written in 15 lines of CasADi: the same rollout to 1e-12 from random controls, and the
    same RDDP solve (costs, iterations) as the shipped NCP pendulum with friction."""
    sym, pin_problem = friction_systems.pendulum(), problems.make("pendulum-friction")
    us = np.random.default_rng(0).normal(0, 3, (pin_problem.horizon, 1))
    np.testing.assert_allclose(sym.rollout(us), pin_problem.rollout(us), atol=1e-12)
    sym.defaults = pin_problem.defaults
    a = rs_ocp.solve(sym, smoothing=Smoothing(4), seed=0)
    b = rs_ocp.solve(pin_problem, smoothing=Smoothing(4), seed=0)
    assert a.success and b.success and a.iterations == b.iterations
    assert a.cost == pytest.approx(b.cost, rel=1e-9)


def test_costs_exact_hessian_residual_gauss_newton_and_node_varying():
    x, u, t = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("t")
    exact = SymbolicCost(x, u, ca.sin(x[0]) * u[0] ** 2)
    d = exact.derivatives(np.array([0.3, 0.0]), np.array([2.0]))
    assert d.l == pytest.approx(np.sin(0.3) * 4)
    np.testing.assert_allclose(d.lxx, [[-np.sin(0.3) * 4, 0], [0, 0]])
    np.testing.assert_allclose(d.lux, [[2 * np.cos(0.3) * 2, 0]])
    residual = SymbolicCost(x, u, Residual(ca.vertcat(ca.sin(x[0]), u[0]), 3.0))
    d = residual.derivatives(np.array([0.3, 0.0]), np.array([2.0]))
    np.testing.assert_allclose(d.lxx, [[6 * np.cos(0.3) ** 2, 0], [0, 0]])   # 2 w J^T J, no curvature term
    tracking = SymbolicCost(x, u, Residual(x[0] - 0.1 * t, 1.0), t=t)
    xs, us = np.zeros((5, 2)), np.zeros((5, 1))
    assert [tracking.at(k).value(xs[k], us[k]) for k in range(5)] == pytest.approx([(0.1 * k) ** 2 for k in range(5)])
    assert tracking.trajectory_value(xs, us) == pytest.approx(sum((0.1 * k) ** 2 for k in range(5)))
    per_node = tracking.trajectory_derivatives(xs, us)
    assert per_node[3].lx == pytest.approx([2 * (0 - 0.3), 0.0])


def test_a_time_varying_reference_is_tracked():
    """A double integrator told to follow p_ref(t) = sin(t dt): DDP tracks it (cost per node by t)."""
    x, u, t = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("t")
    dt = 0.05
    prob = symbolic_problem("tracking", x, u, step=lambda x, u, dt: ca.vertcat(x[0] + dt * x[1], x[1] + dt * u[0]),
                            dt=dt, horizon=60, x0=[0, 1], t=t,
                            running=[Residual(x[0] - ca.sin(t * dt), 10.0), Residual(u, 1e-4)],
                            terminal=Residual(x[0] - np.sin(60 * dt), 10.0),
                            defaults=rs_ocp.SolverDefaults(rs_ocp.AdaptiveSchedule(1.0, 1e-3, 1e-3, 1e-8)))
    res = rs_ocp.solve(prob, max_iter=20)
    assert res.status == "converged"
    assert np.abs(res.xs[:, 0] - np.sin(dt * np.arange(61))).max() < 0.02


def test_derived_defaults_follow_the_documented_rule():
    prob = friction_systems.block()
    # J0 = 10 (1 m short), N = 100, d2l/du2 = 2e-4: u_budget = sqrt(2 J0 / (N luu)) = sqrt(1000) N
    assert control_budget(prob) == pytest.approx(np.sqrt(1000.0))
    assert prob.defaults.schedule.eps0 == pytest.approx(np.sqrt(1000.0) / 4)
    assert prob.defaults.schedule.alpha_min == pytest.approx(prob.defaults.schedule.alpha0 / 1000)
    bounded = friction_systems.block()
    bounded.u_lower, bounded.u_upper = np.array([-2.0]), np.array([2.0])
    from rs_ocp.defaults import derive_defaults
    assert derive_defaults(bounded).schedule.eps0 == 2.0       # half the control range


@pytest.mark.parametrize("name", ["pendulum", "block"])
def test_classical_ddp_is_stuck_and_rddp_and_r_ipopt_reach_the_goal(name):
    factory, _ = SYSTEMS[name]
    prob = factory()
    assert not rs_ocp.solve(prob).success
    for method in ("ddp", "ipopt"):
        res = rs_ocp.solve(prob, method=method, smoothing=Smoothing(4), seed=0)
        assert res.success, (method, res.status, res.cost)
        assert res.max_gap < 1e-6


BAD = [
    (lambda x, u: SymbolicDynamics(x, u, ca.vertcat(x[0], x[1], u[0])), "the step x_next must have 2 entries"),
    (lambda x, u: SymbolicDynamics(x, u, x + ca.SX.sym("w", 2)), "depends on symbols other than x, u"),
    (lambda x, u: SymbolicDynamics(np.zeros(2), u, x), "x must be a casadi SX or MX symbol"),
    (lambda x, u: SymbolicDynamics(2 * x, u, x), "x must be a column of symbols"),
    (lambda x, u: SymbolicCost(x, u, ca.vertcat(u[0], u[0])), "cost must have 1 entries"),
    (lambda x, u: SymbolicCost(x, u, u[0] * ca.SX.sym("k")), "depends on symbols other than x, u"),
    (lambda x, u: SymbolicCost(x, None, u[0] ** 2), "depends on symbols other than x"),
    (lambda x, u: SymbolicDynamics.from_ode(x, u, x, 0.1, "leapfrog"), "integrator must be one of"),
    (lambda x, u: symbolic_problem("p", x, u, step=x, ode=x, dt=0.1, horizon=5, x0=[0, 0], running=u[0] ** 2,
                                   terminal=x[0] ** 2), "either step"),
    (lambda x, u: symbolic_problem("p", x, u, step=x, dt=0.1, horizon=5, x0=[0, 0, 0], running=u[0] ** 2,
                                   terminal=x[0] ** 2), "x0"),
    (lambda x, u: symbolic_problem("p", x, u, step=x, dt=0.1, horizon=5, x0=[0, 0], running=u[0] ** 2,
                                   terminal=x[0] ** 2, state_names=("a",)), "state_names must name all 2"),
]


@pytest.mark.parametrize("build,needle", BAD)
def test_bad_symbolic_input_is_named(build, needle):
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    with pytest.raises((ValueError, TypeError), match=needle):
        build(x, u)


def test_user_problems_on_the_command_line(tmp_path, capsys):
    spec = f"{EXAMPLES / 'friction_systems.py'}:block"
    assert main(["solve", spec, "--param", "mu=0.8", "--param", "horizon=60", "--out", str(tmp_path / "s"),
                 "--quiet"]) == 0
    result = rs_ocp.Result.load(tmp_path / "s")
    assert result.extra["problem_params"]["mu"] == 0.8 and result.us.shape == (60, 1)
    assert main(["compare", spec, "--param", "horizon=40", "--seeds", "2", "--workers", "2",
                 "--out", str(tmp_path / "c")]) == 0
    assert "within 5 cm of the target" in (tmp_path / "c" / "summary.md").read_text()
    assert main(["study", "samples", "--problem", spec, "--samples", "1,2", "--seeds", "2", "--workers", "1",
                 "--out", str(tmp_path / "st")]) == 0
    assert (tmp_path / "st" / "runs" / "block" / "ddp-adaptive-M1" / "seed1" / "result.json").exists()
    capsys.readouterr()
    for argv, needle in [(["solve", "nothere.py:make"], "no file 'nothere.py'"),
                         (["solve", f"{EXAMPLES / 'friction_systems.py'}:blok"], "has no function 'blok'"),
                         (["solve", spec, "--param", "mu=-1"], "parameter mu must be >= 0"),
                         (["solve", spec, "--param", "friction=1"], "unknown parameter 'friction'"),
                         (["compare", "no_such_module:make"], "cannot import module 'no_such_module'")]:
        assert main(argv) == 2
        assert needle in capsys.readouterr().err


def test_a_numpy_step_falls_back_to_finite_differences_with_a_warning():
    """A step written with numpy (it cannot take CasADi symbols) runs as PythonDynamics: a warning that says
    what it costs, Jacobians equal to the symbolic block's to 1e-7 away from the stick/slip switch."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)

    def numpy_step(x, u, dt):
        v_free = x[1] + dt * u[0]
        v = 0.0 if abs(v_free) <= dt * 0.5 * 9.81 else v_free - np.sign(v_free) * dt * 0.5 * 9.81
        return np.array([x[0] + dt * v, v])

    with pytest.warns(RuntimeWarning, match="central differences, 6 extra steps"):
        prob = symbolic_problem("np-block", x, u, step=numpy_step, dt=0.01, horizon=100, x0=[0, 0],
                                running=Residual(u, 1e-4), terminal=Residual(x - ca.vertcat(1, 0), 10.0),
                                defaults=friction_systems.block().defaults)
    reference = friction_systems.block().dynamics
    for xv, uv in [([0.1, 0.0], [1.0]), ([0.1, 0.5], [8.0]), ([0.0, -0.3], [-2.0])]:
        a, b = prob.dynamics.linearize(np.array(xv), np.array(uv)), reference.linearize(np.array(xv), np.array(uv))
        for got, want in zip(a, b):
            np.testing.assert_allclose(got, want, atol=1e-7)


def test_a_package_registers_problems_under_the_entry_point_group(monkeypatch, capsys):
    import importlib.metadata

    point = importlib.metadata.EntryPoint(name="user-block", value="friction_systems:block", group="rs_ocp.problems")
    real = importlib.metadata.entry_points
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda **kw: [point] if kw.get("group") == "rs_ocp.problems" else real(**kw))
    assert "user-block" in problems.names()
    assert problems.make("user-block", horizon=30).horizon == 30
    assert problems.describe("user-block").startswith("Push a block")
    assert main(["list"]) == 0 and "user-block" in capsys.readouterr().out


def test_mx_symbols_give_the_sx_problem():
    """Problems may be written with MX symbols (expanded to SX inside): the same solve as with SX, for a step
    and for an ODE."""
    def build(kind, ode):
        x, u = kind.sym("x", 2), kind.sym("u", 1)
        dynamics = dict(ode=ca.vertcat(x[1], u[0])) if ode else \
            dict(step=lambda x, u, dt: ca.vertcat(x[0] + dt * x[1], x[1] + dt * u[0]))
        return symbolic_problem("double-integrator", x, u, dt=0.1, horizon=10, x0=[0, 0], running=Residual(u, 1e-3),
                                terminal=[Residual(x - ca.vertcat(1, 0), 1.0), ca.sin(x[0]) ** 2], **dynamics)

    for ode in (False, True):
        a = rs_ocp.solve(build(ca.MX, ode), smoothing=Smoothing(2), seed=0)
        b = rs_ocp.solve(build(ca.SX, ode), smoothing=Smoothing(2), seed=0)
        np.testing.assert_array_equal(a.us, b.us)
        assert a.cost == b.cost and a.iterations > 1
