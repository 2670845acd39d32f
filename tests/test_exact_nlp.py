"""The exact NLP of symbolic problems (IpoptOptions(hessian="exact"), rs_ocp.solvers.exact_nlp): the graph is
the callback path's NLP (same defects, constraint rows and cost at any iterate), it reaches the same optimum on
a smooth problem, and problems it cannot build are refused by name."""

import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import IpoptOptions, Smoothing
from rs_ocp.smoothing import SmoothedDynamics
from rs_ocp.solvers.exact_nlp import ExactGraph, parameters
from rs_ocp.solvers.multiple_shooting import ShootingEvaluator
from rs_ocp.symbolic import Residual, symbolic_constraint, symbolic_problem

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import friction_systems  # noqa: E402


def constrained_block(friction=0.05):
    """A block with a terminal equality and a path constraint that uses the control (dry friction of
    ``friction`` m/s per step)."""
    x, u = ca.SX.sym("x", 2), ca.SX.sym("u", 1)
    path = symbolic_constraint(ca.vertcat(u[0] * x[1] - 0.5, x[0] ** 2 - 4.0), x, u, name="power, position")
    end = symbolic_constraint(x - ca.DM([1.0, 0.0]), x, kind="equality", terminal=True, name="rest at 1")
    v = x[1] + 0.1 * u[0]
    step = ca.vertcat(x[0] + 0.1 * v, ca.if_else(ca.fabs(v) < friction, 0.0, v - friction * ca.sign(v)))
    return symbolic_problem("block", x, u, step=step, dt=0.1, horizon=20, x0=np.zeros(2),
                            running=Residual(u, 1e-2), terminal=Residual(x[0] - 1.5, 1.0),
                            u_lower=[-2.0], u_upper=[2.0], constraints=[end, path])


@pytest.mark.parametrize("make", [constrained_block, lambda: friction_systems.cartpole(horizon=30)])
def test_the_graph_is_the_callback_paths_nlp_at_random_iterates(make):
    problem = make()
    rng = np.random.default_rng(0)
    samples = 3
    model = SmoothedDynamics(problem.dynamics, Smoothing(samples), eps=0.7,
                             samples=rng.standard_normal((problem.horizon, samples, problem.nu)))
    xbar = problem.rollout(0.3 * rng.standard_normal((problem.horizon, problem.nu)))
    callbacks = ShootingEvaluator(problem, model, xbar)
    graph = ExactGraph(problem, samples, callbacks.constraint_rows)
    p = parameters(model, xbar, problem.horizon)
    for _ in range(3):
        w = 0.2 * rng.standard_normal(callbacks.n)
        f, g = (np.asarray(v).ravel() for v in graph.nlp(w, p))
        np.testing.assert_allclose(g, callbacks.constraints(w), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f, callbacks.cost(w), rtol=1e-12)


def test_exact_and_gauss_newton_reach_the_same_optimum_on_a_smooth_problem():
    problem = friction_systems.pendulum(friction=0.0, horizon=60)
    results = {h: rs_ocp.solve(problem, method="ipopt", smoothing=Smoothing(4), seed=0, options=IpoptOptions(hessian=h))
               for h in ("gauss-newton", "exact")}
    assert all(r.status == "converged" and r.max_gap < 1e-8 for r in results.values())
    assert results["exact"].cost == pytest.approx(results["gauss-newton"].cost, rel=1e-6)


def test_the_exact_nlp_keeps_symbolic_constraints():
    """Without smoothing (one zero sample per node, M = 1) the true problem's constraints hold at the optimum."""
    r = rs_ocp.solve(constrained_block(friction=0.0), method="ipopt", options=IpoptOptions(hessian="exact"),
                     max_iter=300)
    assert r.status == "converged" and r.max_violation <= 1e-9 and abs(r.xs[-1, 0] - 1.0) <= 1e-9


@pytest.mark.parametrize("build, needle", [
    (lambda: (problems.make("pendulum-friction"), Smoothing(4)), "SymbolicDynamics"),
    (lambda: (friction_systems.block(), Smoothing(4, estimator="zero-order")), "estimator"),
])
def test_problems_the_exact_nlp_cannot_build_are_refused(build, needle):
    problem, smoothing = build()
    with pytest.raises(ValueError, match=f"hessian='exact'.*{needle}"):
        rs_ocp.solve(problem, method="ipopt", smoothing=smoothing, options=IpoptOptions(hessian="exact"))


def test_the_compiled_nlp_solves_as_the_graph_does_and_is_compiled_once(tmp_path, monkeypatch):
    """codegen=True: the same iterations and optimum as CasADi's own evaluation of the graph (the C code may
    contract multiply-adds, so to 1e-9), and a second solve takes the library from the cache."""
    monkeypatch.setenv("RS_OCP_CACHE", str(tmp_path))
    problem = friction_systems.pendulum(friction=0.0, horizon=30)
    runs = {codegen: rs_ocp.solve(problem, method="ipopt", smoothing=Smoothing(2), seed=0,
                                  options=IpoptOptions(hessian="exact", codegen=codegen)) for codegen in (False, True)}
    assert runs[True].status == runs[False].status == "converged"
    assert runs[True].iterations == runs[False].iterations
    assert runs[True].cost == pytest.approx(runs[False].cost, rel=1e-9)
    libraries = list((tmp_path / "codegen").glob("*.so"))
    assert len(libraries) == 1
    built = libraries[0].stat().st_mtime_ns
    again = rs_ocp.solve(problem, method="ipopt", smoothing=Smoothing(2), seed=0,
                         options=IpoptOptions(hessian="exact", codegen=True))
    assert again.cost == runs[True].cost and libraries[0].stat().st_mtime_ns == built
    assert list((tmp_path / "codegen").glob("*.so")) == libraries


def test_codegen_is_refused_without_the_exact_graph():
    with pytest.raises(ValueError, match="codegen=True compiles the exact NLP graph: give hessian='exact'"):
        IpoptOptions(codegen=True)
