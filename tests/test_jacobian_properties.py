"""Property tests: every problem's step Jacobian against central differences at arbitrary states, off any
rollout (every tangent coordinate perturbed, bases pushed into the ground, random controls), and the
tolerance of rs_ocp.dynamics.checks (the differences' own error estimate plus rounding)."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import problems
from rs_ocp import finite_difference_jacobians
from rs_ocp.dynamics.checks import check_jacobians, random_rollout, random_state

PROBLEMS = ["pendulum", "pendulum-friction", "cartpole-friction", "double-pendulum-friction", "cube-lift",
            "quadrotor-takeoff", "solo-leg-jump"]   # cube-slide has cube-lift's dynamics
EXAMPLES = {"cube-lift": 40, "quadrotor-takeoff": 40, "solo-leg-jump": 30}
MIN_CHECKED_SHARE = 0.6   # of the random states, the share that must be exact modes away from their boundaries
# (measured: 75-100 % per problem and backend; a flipped sign of the slipping friction impulse: 0 of 8)


@pytest.mark.parametrize("backend", ["compiled", "reference"])
@pytest.mark.parametrize("name", PROBLEMS)
def test_step_jacobian_equals_central_differences_at_random_states(name, backend):
    problem = problems.make(name).on_backend(backend)
    assert problem.dynamics.backend.name == backend
    xs, us = random_rollout(problem, np.random.default_rng(0))
    examples = EXAMPLES.get(name, 25) if backend == "compiled" else 8   # the reference is 15-30x slower

    outcomes = []

    @settings(max_examples=examples, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.integers(0, 2**32 - 1))
    def check(seed):
        x, u = random_state(problem, np.random.default_rng(seed), xs, us)
        result = check_jacobians(problem.dynamics, x, u)
        event(result.ambiguous or "checked")
        outcomes.append(result.ambiguous)
        if not result.ambiguous:   # an exact mode, away from its boundaries: the Jacobian must agree
            event("modes: " + ", ".join(sorted(set(result.modes))))
            assert result.agrees, (x, u, result)

    check()
    # the states not checked are counted, not filtered out unseen: most must be exact modes, checked
    checked = sum(not why for why in outcomes)
    assert checked >= MIN_CHECKED_SHARE * len(outcomes), (checked, len(outcomes), sorted(set(outcomes)))


def test_sliding_cube_on_four_coplanar_corners():
    """The defect of the least-squares-free derivative: a cube sliding flat on its four bottom corners, turning
    slowly, off the rollout. The normal rows of four coplanar corners have rank 3, so the split of the normal
    impulse is not fixed by the velocities, yet it sets the friction torque about the vertical: the step must
    choose it by a rule (the minimum-norm split) and differentiate that rule. Before, PGS's split was kept and
    np.linalg.solve ran on the singular system: d omega_z / d z was 69 against 25 by differences, and entries
    reached 1e13 at other such states."""
    problem = problems.make("cube-lift")
    dyn = problem.dynamics
    q = pin.normalize(dyn.model, np.array([-0.17923, 0.13989, 0.10081, -0.00061, -0.00001, 0.00006, 1.0]))
    x = np.concatenate([q, [0.28462, 0.08652, 0.0008, -0.0005, 0.00036, 0.00041]])
    u = np.array([-19.6798, -14.3557, -0.31918])
    report = dyn.mode_report(x, u)
    assert [m for _, m, _ in report] == ["sliding"] * 4
    assert dyn.solution(x, u).selection.coupled          # the split moves v+: it is chosen, not left to PGS
    result = check_jacobians(dyn, x, u)
    assert not result.ambiguous and result.agrees, result
    _, fx, fu = dyn.linearize(x, u)
    assert np.abs(np.hstack([fx, fu])).max() < 1e3


def test_sticking_split_is_left_to_the_solver_and_changes_no_velocity():
    """At rest on four corners the split of the impulses is not unique and moves nothing: the step keeps
    PGS's (which stays in the friction cone) and the velocities come from the velocity rows alone."""
    problem = problems.make("cube-lift")
    dyn = problem.dynamics
    sol = dyn.solution(problem.x0, np.array([2.0, 0.0, 3.0]))
    assert sol.polished and not sol.selection.coupled and sol.selection.N.shape[1] == 6
    np.testing.assert_allclose(sol.v_next, 0.0, atol=1e-14)
    lam = sol.impulses.reshape(4, 3)
    assert np.all(np.linalg.norm(lam[:, :2], axis=1) <= 0.5 * lam[:, 2] + 1e-9)   # PGS's cone, to its tolerance


def test_fallback_keeps_a_bounded_least_squares_jacobian():
    """Where no mode set of the search reproduces the solver's state (PGS at its iteration cap between several
    solutions), the step keeps PGS's impulses and says so; its Jacobian is the least-squares one, bounded,
    and mode_report gives the units a zero margin."""
    problem = problems.make("quadrotor-takeoff")
    dyn = problem.dynamics
    rng = np.random.default_rng(0)
    xs, us = random_rollout(problem, rng)
    for _ in range(200):
        x, u = random_state(problem, rng, xs, us)
        sol = dyn.solution(x, u)
        if not sol.polished:
            break
    else:
        pytest.skip("no fallback state among 200")
    assert sol.fallback and not sol.converged
    assert all(margin == 0.0 for _, _, margin in dyn.mode_report(x, u))
    _, fx, fu = dyn.linearize(x, u)
    assert np.all(np.isfinite(fx)) and np.abs(np.hstack([fx, fu])).max() < 1e3


def test_mode_margin_predicts_where_the_mode_changes():
    """The margin is the first-order distance in (dq, dv, u) to the mode's boundary: a pendulum held by
    friction (1 N m, dt = 10 ms) under 0.7 N m at rest slides once its velocity reaches 0.003 rad/s (the
    impulse left, 0.003 N m s, over the unit inertia), the nearest boundary; the margin is at most that
    distance along v and equals it to within the small q and u parts of the gradient."""
    dyn = problems.make("pendulum-friction").dynamics
    x, u = np.zeros(2), np.array([0.7])
    (name, mode, margin), = dyn.mode_report(x, u)
    assert name == "friction pivot[0]" and mode == "stuck"
    assert 0.99 * 0.003 < margin <= 0.003
    assert dyn.modes(np.array([0.0, 0.0029]), u)[0][1] == "stuck"
    assert dyn.modes(np.array([0.0, 0.0031]), u)[0][1] == "slipping"


def test_differences_across_a_mode_boundary_are_reported_ambiguous():
    dyn = problems.make("pendulum-friction").dynamics
    result = check_jacobians(dyn, np.zeros(2), np.array([1.0 - 1e-7]))
    assert result.ambiguous == "a mode boundary within 10 h"


def test_finite_differences_of_the_polished_step_need_no_tight_solver():
    """The polish solves the mode equations to machine precision, so the step is smooth at the solver's
    default tolerance (1e-10): differences at h = 1e-6 match the analytic Jacobian without tightening it."""
    problem = problems.make("cube-slide")
    x = problem.x0
    u = np.array([7.0, 1.0, 2.0])                         # sliding on four corners
    _, fx, fu = problem.dynamics.linearize(x, u)
    fxd, fud = finite_difference_jacobians(problem.dynamics, x, u, h=1e-6)
    np.testing.assert_allclose(np.hstack([fx, fu]), np.hstack([fxd, fud]), atol=1e-7)
