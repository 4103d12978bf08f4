"""The RPV aerodynamic model: exact Jacobian vs central differences, C1 lift curve, hand values."""

import math

import numpy as np
import pytest

from aero_sysid.sampling.samples import DEFAULT_COEFFICIENTS, DEFAULT_INPUTS
from aero_sysid.sim.aerodynamics import COEFFICIENT_NAMES, INPUT_NAMES, RpvAerodynamics

AERO = RpvAerodynamics()


def _random_inputs(rng: np.random.Generator, n: int) -> np.ndarray:
    """Inputs spread over the model's envelope, pre- and post-stall, in INPUT_NAMES order."""
    lo = [math.radians(-8), math.radians(-12), -0.02, -0.1, -0.1, -0.02, 12.0,
          math.radians(-20), math.radians(-15), math.radians(-20), 0.0]
    hi = [math.radians(28), math.radians(12), 0.02, 0.1, 0.1, 0.02, 35.0,
          math.radians(20), math.radians(15), math.radians(20), 1.0]
    return rng.uniform(lo, hi, size=(n, len(INPUT_NAMES)))


def test_jacobian_matches_central_differences_everywhere():
    x = _random_inputs(np.random.default_rng(7), 400)
    jac = AERO.jacobian(x)
    assert jac.shape == (400, len(COEFFICIENT_NAMES), len(INPUT_NAMES))
    h = 1e-6
    for j, name in enumerate(INPUT_NAMES):
        dx = np.zeros(len(INPUT_NAMES))
        dx[j] = h
        fd = (AERO.coefficients(x + dx) - AERO.coefficients(x - dx)) / (2.0 * h)
        # Central differences of a piecewise quadratic: exact up to round-off away from knots.
        np.testing.assert_allclose(jac[:, :, j], fd, atol=2e-7, rtol=1e-6, err_msg=name)


def test_lift_curve_is_c1_at_every_break_and_drops_after_stall():
    knots = [AERO.alpha_linear_end, AERO.alpha_stall, AERO.alpha_break_end,
             AERO.alpha_deep_stall]
    for k in knots:
        for eps in (1e-4, 1e-6):
            (l_lo, l_hi), (s_lo, s_hi) = AERO.lift_curve(np.array([k - eps, k + eps]))
            # Continuous value and slope: jumps shrink in proportion to eps.
            assert abs(l_hi - l_lo) <= 6.0 * 2 * eps
            assert abs(s_hi - s_lo) <= 300.0 * 2 * eps
    a = AERO.cl_alpha
    cl_linear_end = AERO.cl0 + a * AERO.alpha_linear_end
    # Hand values of the piecewise parabola: the rounding halves the linear gain to CL_max.
    assert AERO.cl_max == pytest.approx(
        cl_linear_end + 0.5 * a * (AERO.alpha_stall - AERO.alpha_linear_end), abs=1e-12)
    _, slope = AERO.lift_curve(np.array(knots))
    np.testing.assert_allclose(slope, [a, 0.0, -AERO.post_stall_slope, 0.0], atol=1e-12)
    deep, _ = AERO.lift_curve(AERO.alpha_deep_stall + 0.1)
    drop = 0.5 * AERO.post_stall_slope * (AERO.alpha_deep_stall - AERO.alpha_stall)
    assert deep == pytest.approx(AERO.cl_max - drop, abs=1e-12)


def test_truth_derivatives_are_continuous_across_the_stall():
    base = np.array([0.0, 0.01, 0.005, 0.01, 0.02, 0.003, 18.0, -0.05, 0.01, 0.02, 0.3])
    for k in (AERO.alpha_linear_end, AERO.alpha_pitch_break, AERO.alpha_stall,
              AERO.alpha_break_end, AERO.alpha_deep_stall):
        lo, hi = base.copy(), base.copy()
        lo[0], hi[0] = k - 1e-7, k + 1e-7
        assert np.max(np.abs(AERO.jacobian(hi) - AERO.jacobian(lo))) < 1e-4


def test_model_is_affine_in_alpha_dot_hat():
    x = _random_inputs(np.random.default_rng(3), 50)
    x0 = x.copy()
    x0[:, INPUT_NAMES.index('alpha_dot_hat')] = 0.0
    ad = x[:, INPUT_NAMES.index('alpha_dot_hat')]
    np.testing.assert_allclose(AERO.coefficients(x),
                               AERO.coefficients(x0) + ad[:, None] * AERO.alpha_dot_column,
                               atol=1e-14)
    np.testing.assert_array_equal(AERO.jacobian(x)[:, :, INPUT_NAMES.index('alpha_dot_hat')],
                                  np.broadcast_to(AERO.alpha_dot_column, (50, 6)))


def test_every_default_input_has_a_nontrivial_derivative():
    trim_like = np.array([0.05, 0.0, 0.002, 0.0, 0.0, 0.001, 23.0, -0.03, 0.0, 0.0, 0.35])
    jac = AERO.jacobian(trim_like)
    rows = [COEFFICIENT_NAMES.index(c) for c in DEFAULT_COEFFICIENTS]
    for name in DEFAULT_INPUTS:
        column = jac[rows, INPUT_NAMES.index(name)]
        assert np.max(np.abs(column)) > 1e-4, name


def test_signs_and_ranges_of_a_small_uav():
    j = AERO.jacobian(np.array([0.05, 0, 0, 0, 0, 0, 23.0, 0, 0, 0, 0.3]))
    d = {(c, i): j[COEFFICIENT_NAMES.index(c), INPUT_NAMES.index(i)]
         for c in COEFFICIENT_NAMES for i in INPUT_NAMES}
    assert 4.5 <= d['CL', 'alpha'] <= 5.5
    assert 13.0 <= math.degrees(AERO.alpha_stall) <= 15.0 and 1.2 <= AERO.cl_max <= 1.4
    assert -1.0 <= d['Cm', 'alpha'] <= -0.5 and -15.0 <= d['Cm', 'q_hat'] <= -8.0
    assert -1.2 <= d['Cm', 'elevator'] <= -0.8 and 0.3 <= d['CL', 'elevator'] <= 0.5
    assert d['CD', 'airspeed'] < 0.0 < d['CL', 'throttle']
    assert d['Cl', 'aileron'] < 0.0 and d['Cn', 'rudder'] < 0.0 and d['Cn', 'beta'] > 0.0


def test_scalar_and_batched_evaluation_agree():
    x = _random_inputs(np.random.default_rng(11), 5)
    batch = AERO.coefficients(x)
    for row, xi in zip(batch, x):
        np.testing.assert_array_equal(AERO.coefficients(xi), row)
