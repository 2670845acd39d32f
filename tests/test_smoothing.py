"""Monte-Carlo smoothing estimators against closed forms."""

import numpy as np
import pytest

from rs_ocp import Smoothing


@pytest.mark.parametrize("estimator", ["first-order", "zero-order"])
@pytest.mark.parametrize("u0,eps", [(0.3, 0.5), (1.2, 1.0), (-2.0, 0.2)])
def test_estimators_match_closed_form_within_standard_errors(sine, estimator, u0, eps):
    smoothing = Smoothing(samples=20000, estimator=estimator)
    z = smoothing.draw(np.random.default_rng(1), 1, 1)[0]
    est = smoothing.estimate(sine, np.zeros(1), np.array([u0]), eps, z)
    damping = np.exp(-eps**2 / 2)
    value_err = abs(est.x_next[0] - damping * np.sin(u0))
    grad_err = abs(est.fu[0, 0] - damping * np.cos(u0))
    assert value_err < 4 * est.stderr[0]
    assert grad_err < 4 * est.fu_stderr[0, 0]
    # the standard errors are those of an M-sample mean: tiny here, so the check is sharp
    assert est.stderr[0] < 0.01 and est.fu_stderr[0, 0] < 0.02


def test_estimator_is_biased_away_from_unsmoothed_value(sine):
    """The smoothed value is exp(-eps^2/2) sin(u), measurably different from sin(u) at eps = 1."""
    smoothing = Smoothing(samples=20000)
    z = smoothing.draw(np.random.default_rng(2), 1, 1)[0]
    est = smoothing.estimate(sine, np.zeros(1), np.array([1.0]), 1.0, z)
    assert abs(est.x_next[0] - np.sin(1.0)) > 20 * est.stderr[0]


def test_fast_path_equals_full_estimate(sine):
    for estimator in ("first-order", "zero-order"):
        smoothing = Smoothing(samples=7, estimator=estimator)
        z = smoothing.draw(np.random.default_rng(3), 1, 1)[0]
        est = smoothing.estimate(sine, np.zeros(1), np.array([0.4]), 0.3, z)
        x_next, fx, fu = smoothing.linearize(sine, np.zeros(1), np.array([0.4]), 0.3, z)
        np.testing.assert_array_equal(x_next, est.x_next)
        np.testing.assert_array_equal(fu, est.fu)
        np.testing.assert_array_equal(smoothing.step(sine, np.zeros(1), np.array([0.4]), 0.3, z), est.x_next)


def test_common_random_numbers_make_the_estimate_deterministic(sine):
    smoothing = Smoothing(samples=4)
    z1 = smoothing.draw(np.random.default_rng(5), 3, 1)
    z2 = smoothing.draw(np.random.default_rng(5), 3, 1)
    np.testing.assert_array_equal(z1, z2)
    a = smoothing.step(sine, np.zeros(1), np.array([0.1]), 0.5, z1[0])
    b = smoothing.step(sine, np.zeros(1), np.array([0.1]), 0.5, z2[0])
    assert a[0] == b[0]


def test_single_sample_has_undefined_standard_error(sine):
    est = Smoothing(samples=1).estimate(sine, np.zeros(1), np.array([0.1]), 0.5, np.ones((1, 1)))
    assert np.isnan(est.stderr[0])


@pytest.mark.parametrize("samples", [0, -3])
def test_samples_below_one_rejected(samples):
    with pytest.raises(ValueError, match="samples"):
        Smoothing(samples=samples)


def test_samples_must_be_integer():
    with pytest.raises(TypeError, match="samples"):
        Smoothing(samples=2.5)


def test_unknown_estimator_rejected():
    with pytest.raises(ValueError, match="estimator"):
        Smoothing(estimator="second-order")
