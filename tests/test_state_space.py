"""State spaces: integrate and difference are inverse, their Jacobians match finite differences."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import problems

CUBE_STATE = problems.make("cube-slide").dynamics.state
tangent = arrays(np.float64, (12,), elements=st.floats(-1.0, 1.0))


@settings(max_examples=60, deadline=None)
@given(dx=tangent, dy=tangent)
def test_difference_inverts_integrate_on_the_free_flyer(dx, dy):
    x = CUBE_STATE.integrate(problems.make("cube-slide").x0, dx)
    y = CUBE_STATE.integrate(x, dy)
    np.testing.assert_allclose(CUBE_STATE.difference(x, y), dy, atol=1e-9)
    assert abs(np.linalg.norm(y[3:7]) - 1.0) < 1e-12          # the quaternion stays normalised


@settings(max_examples=20, deadline=None)
@given(dx=tangent, dy=tangent)
def test_integrate_and_difference_jacobians(dx, dy):
    x = CUBE_STATE.integrate(problems.make("cube-slide").x0, dx)
    h = 1e-6
    jac = CUBE_STATE.integrate_jacobian(x, dy)
    y = CUBE_STATE.integrate(x, dy)
    fd = np.column_stack([(CUBE_STATE.difference(y, CUBE_STATE.integrate(x, dy + h * e))
                           - CUBE_STATE.difference(y, CUBE_STATE.integrate(x, dy - h * e))) / (2 * h)
                          for e in np.eye(12)])
    np.testing.assert_allclose(jac, fd, atol=1e-6)
    dj = CUBE_STATE.difference_jacobian(x, y)
    fd = np.column_stack([(CUBE_STATE.difference(x, CUBE_STATE.integrate(y, h * e))
                           - CUBE_STATE.difference(x, CUBE_STATE.integrate(y, -h * e))) / (2 * h)
                          for e in np.eye(12)])
    np.testing.assert_allclose(dj, fd, atol=1e-6)
