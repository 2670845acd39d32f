"""The compiled core against the Python reference it follows: steps, Jacobians, modes, the smoothed layer and
whole solves, on every problem."""

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import SmoothedDynamics, Smoothing
from rs_ocp.dynamics import compiled
from rs_ocp.dynamics.checks import random_rollout, random_state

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
