"""Least-squares baselines: exact recovery, standard errors against Monte Carlo, RLS."""

import numpy as np
import pytest

from aero_sysid.identification.baselines import OlsModel, RecursiveLeastSquares, RlsEstimator
from aero_sysid.sampling.samples import SampleSet

NAMES = ('alpha', 'q_hat', 'elevator')
COEFS = ('CL', 'Cm')
# Truth: rows CL, Cm; columns bias, alpha, q_hat, elevator.
THETA = np.array([[0.25, 5.2, 7.0, 0.45],
                  [0.04, -0.9, -14.0, -1.2]])


def ar1(rng, n, phi, sigma=1.0):
    """Stationary AR(1) series with standard deviation ``sigma``."""
    e = rng.normal(size=n) * sigma * np.sqrt(1 - phi * phi)
    x = np.empty(n)
    x[0] = rng.normal() * sigma
    for i in range(1, n):
        x[i] = phi * x[i - 1] + e[i]
    return x


def regressors(rng, n, phi=0.95):
    """Smooth, manoeuvre-like inputs (rad, -, rad)."""
    return np.column_stack([0.08 + ar1(rng, n, phi, 0.05), ar1(rng, n, phi, 0.004),
                            -0.02 + ar1(rng, n, phi, 0.04)])


def samples(x, y, weights=None):
    return SampleSet(np.arange(len(x)) * 0.02, x, y, NAMES, COEFS, weights)


def truth(x):
    return THETA[:, 0] + x @ THETA[:, 1:].T


def test_ols_recovers_exact_linear_coefficients():
    x = regressors(np.random.default_rng(0), 400)
    ols = OlsModel.fit(samples(x, truth(x)))
    np.testing.assert_allclose(ols.theta, THETA, rtol=1e-9, atol=1e-11)
    assert ols.parameters['Cm']['q_hat'] == pytest.approx(-14.0, rel=1e-9)
    assert ols.parameters['CL']['bias'] == pytest.approx(0.25, rel=1e-9)
    assert ols.parameter_names == ('bias',) + NAMES
    np.testing.assert_allclose(ols.predict(x[:5]), truth(x[:5]), atol=1e-12)
    jac = ols.jacobian(x[:4])
    assert jac.shape == (4, 2, 3)
    np.testing.assert_allclose(jac[3], THETA[:, 1:], rtol=1e-9)


def _monte_carlo(noise, trials=200, n=2000, coloured=True, seed=1):
    """Spread of the estimates over noise draws vs the mean reported standard error."""
    rng = np.random.default_rng(seed)
    x = regressors(rng, n)
    estimates, errors = [], []
    for _ in range(trials):
        y = truth(x) + np.column_stack([noise(rng, n), noise(rng, n)])
        ols = OlsModel.fit(samples(x, y), coloured=coloured)
        estimates.append(ols.theta)
        errors.append(np.sqrt(np.diagonal(ols.covariance, axis1=1, axis2=2)))
    return np.std(estimates, axis=0, ddof=1), np.mean(errors, axis=0)


def test_ols_fits_inputs_of_very_different_units():
    # Calm-air flight: q_hat ~ 1e-4 beside an airspeed ~ 100 m/s. The unscaled information
    # matrix has a condition above 1e12 and was refused as collinear; the fit is well posed.
    rng = np.random.default_rng(5)
    x = regressors(rng, 2000)
    x[:, 1] *= 0.02                                          # q_hat std 8e-5
    x[:, 2] = 100.0 + ar1(rng, 2000, 0.95, 0.5)              # airspeed (m/s) in place of elevator
    assert np.linalg.cond(np.column_stack([np.ones(2000), x]).T
                          @ np.column_stack([np.ones(2000), x])) > 1e12
    fit = OlsModel.fit(samples(x, truth(x)))
    # Noise-free affine data: exact to rounding, relative to each column's scale.
    np.testing.assert_allclose(fit.theta, THETA, rtol=1e-6)


def test_standard_errors_match_monte_carlo_with_white_noise():
    def white(rng, n):
        return rng.normal(size=n) * 0.02
    spread, reported = _monte_carlo(white, coloured=False)
    np.testing.assert_allclose(reported, spread, rtol=0.2)
    spread, reported = _monte_carlo(white, coloured=True)   # the correction costs little here
    np.testing.assert_allclose(reported, spread, rtol=0.2)


def test_coloured_residual_correction_matches_monte_carlo():
    def coloured(rng, n):
        return ar1(rng, n, 0.9, 0.02)                         # turbulence-like residuals
    spread, classical = _monte_carlo(coloured, coloured=False)
    _, corrected = _monte_carlo(coloured, coloured=True)
    # The classical formula is far too optimistic; the corrected one is right within 20 %.
    assert np.all(classical[:, 1:] < 0.6 * spread[:, 1:])
    np.testing.assert_allclose(corrected, spread, rtol=0.2)


def test_weighted_fit_uses_sample_weights():
    rng = np.random.default_rng(2)
    x = regressors(rng, 2000)
    sigma = np.where(np.arange(2000) % 2 == 0, 0.002, 0.2)   # every other sample very noisy
    y = truth(x) + rng.normal(size=(2000, 2)) * sigma[:, None]
    plain = OlsModel.fit(samples(x, y), coloured=False)
    weighted = OlsModel.fit(samples(x, y, 1.0 / sigma ** 2), coloured=False)
    err_plain = np.abs(plain.theta - THETA).max()
    err_weighted = np.abs(weighted.theta - THETA).max()
    assert err_weighted < 0.2 * err_plain


def test_ols_refuses_degenerate_data():
    x = regressors(np.random.default_rng(3), 50)
    with pytest.raises(ValueError, match='more than 4 samples'):
        OlsModel.fit(samples(x[:4], truth(x[:4])))
    x[:, 2] = 2 * x[:, 0]
    with pytest.raises(ValueError, match='collinear'):
        OlsModel.fit(samples(x, truth(x)))
    y = truth(x)
    y[3, 0] = np.nan
    with pytest.raises(ValueError, match='non-finite'):
        OlsModel.fit(samples(regressors(np.random.default_rng(3), 50), y))


def test_rls_without_forgetting_equals_batch_least_squares():
    rng = np.random.default_rng(4)
    x = regressors(rng, 800)
    y = truth(x) + rng.normal(size=(800, 2)) * 0.01
    est = RlsEstimator(NAMES, COEFS, forgetting=1.0, initial_covariance=1e8)
    history = est.run(samples(x, y))
    assert history.shape == (800, 2, 3)
    ols = OlsModel.fit(samples(x, y), coloured=False)
    np.testing.assert_allclose(est.rls.theta.T, ols.theta, rtol=1e-5, atol=1e-6)
    for c in COEFS:
        for term in ('bias',) + NAMES:
            assert est.standard_errors[c][term] == pytest.approx(
                ols.standard_errors[c][term], rel=0.1)
    np.testing.assert_allclose(history[-1], ols.theta[:, 1:], rtol=1e-5, atol=1e-6)


def test_rls_with_forgetting_tracks_a_change():
    rng = np.random.default_rng(5)
    n = 3000
    x = regressors(rng, n, phi=0.9)
    y = truth(x)
    y[n // 2:, 1] += 0.5 * x[n // 2:, 0]                      # Cm_alpha: -0.9 -> -0.4
    est = RlsEstimator(NAMES, COEFS, forgetting=0.99)
    history = est.run(samples(x, y))
    assert history[n // 2 - 1, 1, 0] == pytest.approx(-0.9, abs=1e-6)
    assert history[-1, 1, 0] == pytest.approx(-0.4, abs=1e-6)
    assert est.parameters['Cm']['alpha'] == pytest.approx(-0.4, abs=1e-6)
    np.testing.assert_allclose(est.predict(x[-3:]), y[-3:], atol=1e-6)


def test_rls_covariance_stays_bounded_without_excitation():
    rls = RecursiveLeastSquares(3, forgetting=0.95, initial_covariance=1.0)
    for _ in range(5000):                                      # only the first regressor moves
        rls.update(np.array([1.0, 0.0, 0.0]), np.array([2.0]))
    assert np.isfinite(rls.covariance).all()
    assert np.trace(rls.covariance) <= 10 * rls.max_trace
    assert rls.theta[0, 0] == pytest.approx(2.0, abs=1e-3)


def test_rls_rejects_bad_settings():
    with pytest.raises(ValueError, match='forgetting'):
        RecursiveLeastSquares(3, forgetting=1.5)
    with pytest.raises(ValueError, match='n_params'):
        RecursiveLeastSquares(0)
