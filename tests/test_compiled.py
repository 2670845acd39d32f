"""The compiled core against the Python reference it follows: steps, Jacobians, modes, the smoothed layer and
whole solves, on every problem."""

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import SmoothedDynamics, Smoothing
from rs_ocp.dynamics import compiled
from rs_ocp.dynamics.checks import random_rollout, random_state
from rs_ocp.solvers.ddp import DDPSolver

PROBLEMS = ["pendulum", "pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
            "quadrotor-takeoff", "solo-leg-jump"]


def test_the_compiled_core_is_built():
    """`pip install .` builds rs_ocp._core; without it every solve would run 15-30x slower on the reference."""
    assert compiled.available(), compiled._IMPORT_ERROR
    assert compiled.backend() == "compiled"


def pair(name):
    """The same problem built on each backend: (compiled, reference)."""
    fast = problems.make(name)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("RS_OCP_BACKEND", "reference")
        ref = problems.make(name)
    assert fast.dynamics.backend == "compiled" and ref.dynamics.backend == "reference"
    return fast, ref


@pytest.mark.parametrize("name", PROBLEMS)
def test_steps_jacobians_and_modes_agree_at_random_states(name):
    """At 60 random states off the rollouts: the same modes (up to the few states where the solver stops
    between several solutions and the search lands elsewhere, which both report), and where both polish the
    same modes, next states to 1e-13 and Jacobians to 1e-11 of their scale (rounding: the compiled core sums
    in another order and factorises with Eigen instead of LAPACK)."""
    fast, ref = pair(name)
    rng = np.random.default_rng(1)
    xs, us = random_rollout(ref, rng)
    disagreements = 0
    for _ in range(60):
        x, u = random_state(ref, rng, xs, us)
        a, b = fast.dynamics.linearize(x, u), ref.dynamics.linearize(x, u)
        if hasattr(ref.dynamics, "solution"):
            sa, sb = fast.dynamics.solution(x, u), ref.dynamics.solution(x, u)
            if sa.modes != sb.modes or sa.polished != sb.polished or not sb.polished:
                disagreements += sa.modes != sb.modes or sa.polished != sb.polished
                continue
        np.testing.assert_allclose(a[0], b[0], rtol=0, atol=1e-13 * max(1.0, np.abs(b[0]).max()))
        jac_a, jac_b = np.hstack(a[1:]), np.hstack(b[1:])
        np.testing.assert_allclose(jac_a, jac_b, rtol=0, atol=1e-11 * max(1.0, np.abs(jac_b).max()))
    assert disagreements <= 2


@pytest.mark.parametrize("name", ["pendulum", "cube-lift", "solo-leg-jump"])
@pytest.mark.parametrize("estimator", ["first-order", "zero-order"])
def test_smoothed_layer_agrees_node_and_trajectory(name, estimator):
    fast, ref = pair(name)
    smoothing = Smoothing(samples=4, estimator=estimator)
    eps = fast.defaults.eps0
    layers = [SmoothedDynamics.for_sub_problem(p.dynamics, smoothing, eps, p.horizon, 3, 0) for p in (fast, ref)]
    us = fast.initial_controls() + 0.3 * eps * np.random.default_rng(2).standard_normal((fast.horizon, fast.nu))
    (xs_a, ea), (xs_b, eb) = (m.rollout(fast.x0, us, stderr=True) for m in layers)
    finite = np.all(np.isfinite(xs_b), axis=1)
    np.testing.assert_allclose(xs_a[finite], xs_b[finite], rtol=0, atol=1e-9)
    scale = max(1.0, float(np.nanmax(np.abs(eb.fu))))
    ok = finite[:-1]
    np.testing.assert_allclose(ea.fu[ok], eb.fu[ok], rtol=0, atol=1e-8 * scale)
    np.testing.assert_allclose(ea.fu_stderr[ok], eb.fu_stderr[ok], rtol=0, atol=1e-8 * scale)
    at = [m.evaluate(xs_b[:-1][ok], us[ok]) for m in layers]
    np.testing.assert_allclose(at[0].fx, at[1].fx, rtol=0, atol=1e-8 * scale)
    assert layers[0].dynamics_evals == layers[1].dynamics_evals


@pytest.mark.parametrize("name", ["cube-lift", "quadrotor-takeoff", "solo-leg-jump"])
def test_compiled_ddp_passes_equal_the_python_passes(name):
    """DDP's compiled passes (src/core/ddp.cpp) against DDPSolver's Python ones on one linearization, with
    controls spread beyond the bounds where the problem has some (the box QP, the clamped feedback rows and
    the clipped rollout): cost derivatives, the policy to 1e-10 of
    their scale, and the line-search rollout."""
    problem = problems.make(name)
    fast, slow = DDPSolver(problem), DDPSolver(problem)
    assert fast._compiled is not None
    slow._compiled, slow._compiled_backward = None, False
    eps = problem.defaults.eps0
    model = SmoothedDynamics.for_sub_problem(problem.dynamics, Smoothing(4), eps, problem.horizon, 3, 0)
    model.next_iteration()
    rng = np.random.default_rng(4)
    us = problem.initial_controls() + eps * rng.standard_normal((problem.horizon, problem.nu))
    if problem.u_upper is not None:
        width = problem.u_upper - problem.u_lower
        us = rng.uniform(problem.u_lower - 0.2 * width, problem.u_upper + 0.2 * width, us.shape)
    lin_a, lin = fast.linearize(model, us), slow.linearize(model, us)
    for field in ("cost", "lx", "lu", "lxx", "luu", "lux"):
        a, b = getattr(lin_a.costs, field), getattr(lin.costs, field)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(b).max()))
    reg = 1e-6
    pa, pb = fast.backward(lin, reg, us), slow.backward(lin, reg, us)
    for a, b in [(pa.k, pb.k), (pa.K, pb.K), (pa.dv1, pb.dv1), (pa.dv2, pb.dv2), (pa.qu_inf, pb.qu_inf)]:
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))
    if problem.u_upper is not None:  # the box is active somewhere, or this test would not test it
        assert np.any(pb.K == 0.0)
    # the line-search rollout, node by node on its own states (a rollout through a contact switch may amplify
    # a rounding difference of 1e-13 to 1e-4, so two rollouts are not compared end to end)
    step = 0.5
    xs, us_new, cost = fast.forward(model, lin, us, pb, step)
    state = problem.dynamics.state
    expected_cost = problem.terminal_cost.value(xs[-1], None)
    for t in range(problem.horizon):
        u = us[t] + step * pb.k[t] + pb.K[t] @ state.difference(lin.xs[t], xs[t])
        if fast.bounded:
            u = np.clip(u, fast.lower, fast.upper)
        np.testing.assert_allclose(us_new[t], u, rtol=0, atol=1e-12 * max(1.0, np.abs(u).max()))
        np.testing.assert_array_equal(xs[t + 1], model.step(t, xs[t], us_new[t]))
        expected_cost += problem.running_cost.value(xs[t], us_new[t])
    assert cost == pytest.approx(expected_cost, rel=1e-12)


@pytest.mark.parametrize("name,method,iterations", [
    ("pendulum", "ddp", 10), ("pendulum-friction", "ddp", 15), ("cartpole-friction", "ipopt", 10),
    ("double-pendulum-friction", "ddp", 10), ("cube-slide", "ddp", 4), ("cube-lift", "ipopt", 4),
    ("quadrotor-takeoff", "ddp", 3), ("solo-leg-jump", "ddp", 2),
])
def test_whole_solves_agree(name, method, iterations):
    """Short solves of every problem on both backends: the same iterations, and true costs equal to 1e-6
    relative (rounding differences of 1e-15 in the step grow through a few iterations of a non-smooth solve;
    most agree to 1e-14)."""
    fast, ref = pair(name)
    smoothing = Smoothing(fast.defaults.samples)
    a, b = (rs_ocp.solve(p, method=method, smoothing=smoothing, seed=0, max_iter=iterations) for p in (fast, ref))
    assert a.iterations == b.iterations
    assert a.cost == pytest.approx(b.cost, rel=1e-6)
    assert a.dynamics_evals == b.dynamics_evals
