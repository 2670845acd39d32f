"""The compiled backend against the Python reference it follows, beyond the conformance test
(test_backend_conformance.py): steps, Jacobians and modes at random states off the rollouts, whole solves, and
the choice of backend."""

import dataclasses

import numpy as np
import pytest

import problems
import rs_ocp
from rs_ocp import NCPDynamics, Smoothing
from rs_ocp.backends import choose, compiled
from rs_ocp.dynamics.checks import random_rollout, random_state

PROBLEMS = ["pendulum", "pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
            "quadrotor-takeoff", "solo-leg-jump"]


def test_the_compiled_core_is_built():
    """`pip install .` builds rs_ocp._core; without it every solve would run 15-30x slower on the reference."""
    assert compiled.available(), compiled.IMPORT_ERROR
    assert problems.make("cube-lift").backend == "compiled"


def pair(name):
    """The same problem on each backend: (compiled, reference)."""
    fast = problems.make(name)
    ref = fast.on_backend("reference")
    assert fast.backend == "compiled" and ref.backend == "reference" and fast.dynamics.backend.name == "compiled"
    return fast, ref


def test_the_backend_is_chosen_once_and_recorded(monkeypatch):
    """solve(backend=...) runs the problem on that backend without changing the problem, and the Result names
    it and what ran each DDP pass; RS_OCP_BACKEND sets what "auto" picks; unknown or unsupported combinations
    are refused by name."""
    problem = problems.make("pendulum-friction", horizon=20)
    result = rs_ocp.solve(problem, backend="reference", max_iter=2)
    assert problem.backend == "compiled"
    assert result.backend == "reference"
    assert result.extra["backend"] == {"name": "reference", "costs": "reference", "backward": "reference",
                                       "line_search": "reference"}
    fast = rs_ocp.solve(problem, max_iter=2)
    assert fast.backend == "compiled" and fast.extra["backend"]["line_search"] == "compiled"
    monkeypatch.setenv("RS_OCP_BACKEND", "reference")
    assert problems.make("pendulum-friction", horizon=20).backend == "reference"
    with pytest.raises(ValueError, match="backend must be 'auto' or one of"):
        rs_ocp.solve(problem, backend="gpu")
    with pytest.raises(ValueError, match="backend='casadi' does not run NCPDynamics"):
        rs_ocp.solve(problem, backend="casadi")


def test_admm_is_refused_on_the_compiled_backend_and_runs_on_the_reference():
    """The compiled core has PGS only: NCPDynamics(solver="admm") is refused there by name, and "auto" runs it
    on the reference (where Pinocchio's ADMM solves the contact problem)."""
    from problems.cube import build_model, corner_contacts

    problem = problems.make("cube-lift")
    kwargs = dict(contacts=corner_contacts(0.1, 0.5), actuation=problem.dynamics.B)
    with pytest.raises(ValueError, match="solver='admm': the compiled core solves the contact problem with PGS"):
        NCPDynamics(build_model(1.0, 0.1), problem.dt, solver="admm", backend="compiled", **kwargs)
    admm = NCPDynamics(build_model(1.0, 0.1), problem.dt, solver="admm", **kwargs)
    assert admm.backend.name == "reference" and choose(admm) == "reference"
    for lift in (0.0, 5.0, 15.0):   # resting, pushed, lifted off (a weight of 9.81 N)
        u = np.array([1.0, 0.0, lift])
        np.testing.assert_allclose(admm.step(problem.x0, u), problem.dynamics.step(problem.x0, u), atol=1e-8)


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


@pytest.mark.parametrize("name", PROBLEMS)
def test_a_true_rollout_is_one_call_of_the_core_with_the_steps_of_step(name):
    """Problem.rollout runs on the compiled core in one call; its states are those of calling step node after
    node, bit for bit, also where the controls drive the state out of the finite (then NaN from there on); a
    control array of the wrong shape is refused by name (the core would read past it)."""
    fast, _ = pair(name)
    rng = np.random.default_rng(3)
    us = rng.normal(size=(fast.horizon, fast.nu)) * np.maximum(1.0, np.abs(fast.u_upper if fast.u_upper is not
                                                                           None else 1.0))
    xs = fast.rollout(us)
    loop = [fast.x0]
    for u in us:
        loop.append(fast.dynamics.step(loop[-1], u))
    assert np.array_equal(xs, np.array(loop))
    us[5] = np.nan
    xs = fast.rollout(us)
    assert np.all(np.isfinite(xs[:6])) and np.all(np.isnan(xs[6:]))
    with pytest.raises(ValueError, match=r"us must have shape \(N, "):
        fast.dynamics.backend.rollout(fast.x0, us[:, :-1] if fast.nu > 1 else us.ravel())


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
    smoothing = Smoothing(fast.defaults.ddp.samples)
    options = None
    if method == "ddp":   # the time-shift search (its own test: tests/test_time_shift.py) left out
        options = dataclasses.replace(fast.defaults.ddp.options or rs_ocp.DDPOptions(), time_shift=False)
    a, b = (rs_ocp.solve(p, method=method, smoothing=smoothing, seed=0, max_iter=iterations, options=options)
            for p in (fast, ref))
    assert a.iterations == b.iterations
    assert a.cost == pytest.approx(b.cost, rel=1e-6)
    assert a.dynamics_evals == b.dynamics_evals
