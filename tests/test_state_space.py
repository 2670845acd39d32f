"""State spaces: integrate and difference are inverse, their Jacobians match finite differences."""

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import problems

CUBE_STATE = problems.make("cube-slide").dynamics.state
tangent = arrays(np.float64, (12,), elements=st.floats(-1.0, 1.0))
# derandomize: the same examples on every run, so that CI on a clean clone cannot fail on a new draw


@settings(max_examples=60, deadline=None, derandomize=True)
@given(dx=tangent, dy=tangent)
def test_difference_inverts_integrate_on_the_free_flyer(dx, dy):
    x = CUBE_STATE.integrate(problems.make("cube-slide").x0, dx)
    y = CUBE_STATE.integrate(x, dy)
    np.testing.assert_allclose(CUBE_STATE.difference(x, y), dy, atol=1e-9)
    assert abs(np.linalg.norm(y[3:7]) - 1.0) < 1e-12          # the quaternion stays normalised


# Pinocchio 4.1's Jlog6 (behind dDifference on the free-flyer) loses accuracy by cancellation for relative
# rotations between its Taylor-series switch (about 1.5e-4 rad) and about 1e-3 rad: measured, an error up to
# 1.1e-5 per metre of relative translation at 1.7e-4 rad, 6e-7 at 5e-4, 5e-8 at 1e-3, 6e-11 on the Taylor side.
# The property test keeps its 1e-6 tolerance outside that band (with a margin); the band has its own test,
# which bounds the error there.
JLOG6_BAND = (5e-5, 1.5e-3)   # rad


def _relative_rotation(x, y) -> float:
    rx, ry = (pin.Quaternion(z[3:7]).matrix() for z in (x, y))
    return float(np.linalg.norm(pin.log3(rx.T @ ry)))


def _central_difference(f, n, h=1e-6):
    return np.column_stack([(f(h * e) - f(-h * e)) / (2 * h) for e in np.eye(n)])


@settings(max_examples=20, deadline=None, derandomize=True)
@given(dx=tangent, dy=tangent)
def test_integrate_jacobian(dx, dy):
    x = CUBE_STATE.integrate(problems.make("cube-slide").x0, dx)
    y = CUBE_STATE.integrate(x, dy)
    assume(not JLOG6_BAND[0] <= np.linalg.norm(dy[3:6]) <= JLOG6_BAND[1])   # the same band in exp6 (below)
    fd = _central_difference(lambda d: CUBE_STATE.difference(y, CUBE_STATE.integrate(x, dy + d)), 12)
    np.testing.assert_allclose(CUBE_STATE.integrate_jacobian(x, dy), fd, atol=1e-6)


@pytest.mark.parametrize("angle", [1e-4, 1.52e-4, 2e-4, 5e-4, 1e-3])
def test_integrate_jacobian_in_pinocchios_small_angle_band(angle):
    """Pinocchio's exp6 and its Jacobian have the same band as Jlog6: a rotation of 1.52e-4 rad with 1 m of
    translation on each axis gave 3e-5 against differences (found by a newer Hypothesis's draw on a fresh
    machine). Measured over 60 angles from 5e-5 to 2e-3 rad and three axes, with 1 m of translation: at most
    3.5e-5; this bounds it at 5e-5 per metre."""
    x = problems.make("cube-slide").x0
    for axis in np.eye(3):
        dy = np.zeros(12)
        dy[0], dy[3:6] = 1.0, angle * axis
        y = CUBE_STATE.integrate(x, dy)
        fd = _central_difference(lambda d: CUBE_STATE.difference(y, CUBE_STATE.integrate(x, dy + d)), 12)
        assert np.abs(CUBE_STATE.integrate_jacobian(x, dy) - fd).max() < 5e-5


@settings(max_examples=20, deadline=None, derandomize=True)
@given(dx=tangent, dy=tangent)
def test_difference_jacobian(dx, dy):
    x = CUBE_STATE.integrate(problems.make("cube-slide").x0, dx)
    y = CUBE_STATE.integrate(x, dy)
    assume(not JLOG6_BAND[0] <= _relative_rotation(x, y) <= JLOG6_BAND[1])
    fd = _central_difference(lambda d: CUBE_STATE.difference(x, CUBE_STATE.integrate(y, d)), 12)
    np.testing.assert_allclose(CUBE_STATE.difference_jacobian(x, y), fd, atol=1e-6)


@pytest.mark.parametrize("angle", [1e-4, 2e-4, 5e-4, 1e-3])
def test_difference_jacobian_in_pinocchios_small_angle_band(angle):
    """In the band the error stays below 2e-5 per metre of translation (the measured peak is 1.1e-5 at 1 m)."""
    x = problems.make("cube-slide").x0
    dy = np.zeros(12)
    dy[0], dy[3:6] = 1.0, angle / np.sqrt(3.0)
    y = CUBE_STATE.integrate(x, dy)
    fd = _central_difference(lambda d: CUBE_STATE.difference(x, CUBE_STATE.integrate(y, d)), 12)
    assert np.abs(CUBE_STATE.difference_jacobian(x, y) - fd).max() < 2e-5
