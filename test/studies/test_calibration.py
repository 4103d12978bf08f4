"""Uncertainty calibration on the shipped simulator flights (train baseline, score validation).

The derivative errors on these flights are mostly a steady errors-in-variables bias, the same on
every sample, so a calibrated interval either holds it on (nearly) every sample or on none: the
coverage saturates at 1 once the interval is wider than the bias. What is asserted is therefore
the lower bound (at least 80 % of the samples inside ±1.645σ) together with sharpness (median
half-width at most 4 median absolute errors), which is what keeps a saturated coverage from being
bought with a uselessly wide interval. The measured table is in docs/results.md. The shared
per-derivative figures are checked against Gaussian errors of known σ, where coverage and
sharpness are analytic.
"""

import math

import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.identification.uncertainty import with_uncertainty
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.samples import SampleSet
from aero_sysid.studies.calibration import (
    calibrate_flight,
    chi2_quantile,
    derivative_calibration,
    format_table,
    run_variant,
    sigma_scale,
    Z90,
)
from aero_sysid.studies.rpv_study import Flight, LINEAR_ALPHA

from model_factories import inputs, OUTPUTS, random_model

N = 20000


def test_known_gaussian_errors_give_the_nominal_coverage():
    rng = np.random.default_rng(7)
    truth = rng.normal(-1.0, 0.2, N)
    std = 0.05 * np.exp(rng.normal(0.0, 0.5, N))        # a different known σ on every sample
    d = derivative_calibration('Cm/alpha', truth + std * rng.normal(size=N), std, truth)
    # Each sample is inside ±1.645σ with probability 0.90 exactly, so the coverage is
    # Binomial(N, 0.9) / N with standard error sqrt(0.9 · 0.1 / N) = 0.0021; 4 of them.
    assert abs(d.coverage - 0.90) <= 4.0 * math.sqrt(0.09 / N), d


def test_known_constant_sigma_gives_the_analytic_sharpness():
    rng = np.random.default_rng(8)
    truth = np.full(N, 4.9)
    d = derivative_calibration('CL/alpha', truth + 0.1 * rng.normal(size=N), np.full(N, 0.1),
                               truth)
    # The median of |N(0, σ²)| is 0.67449σ, so the half-width over it is 1.6449 / 0.67449 =
    # 2.4387. The sample median's standard error is 1 / (2 f(m) √N) with f(m) = 2φ(0.67449)/σ
    # the density of |e| at it: 0.0056σ, 0.82 % relative; 4 of them.
    median = 0.6744897501960817
    assert d.sharpness == pytest.approx(Z90 / median, rel=4.0 * 0.0082), d
    assert d.median_error == pytest.approx(0.1 * median, rel=4.0 * 0.0082), d


def test_chi2_quantiles_match_the_published_table():
    # Abramowitz & Stegun table 26.8 (and every statistics text), to the digits printed there;
    # the bisection itself is good to ~1e-13, the table's rounding sets the tolerance.
    for dof, p, table in ((1, 0.95, 3.841459), (6, 0.05, 1.635383), (6, 0.95, 12.591587),
                          (10, 0.5, 9.341818), (30, 0.99, 50.892181)):
        assert chi2_quantile(dof, p) == pytest.approx(table, abs=1e-6), (dof, p)
    # dof 2 is the exponential: P(χ² ≤ x) = 1 - exp(-x/2), so x = -2 ln(1 - p) exactly.
    assert chi2_quantile(2, 0.9) == pytest.approx(-2.0 * math.log(0.1), rel=1e-12)
    with pytest.raises(ConfigError, match='dof >= 1'):
        chi2_quantile(0, 0.5)


def test_sigma_scale_interval_holds_the_true_scale_on_ninety_percent_of_repeats():
    rng = np.random.default_rng(11)
    trials, flights = 4000, 6
    held = 0
    for c in rng.uniform(0.1, 10.0, trials):                 # σ off by the factor c
        scale, (low, high) = sigma_scale(c * rng.normal(size=flights))
        held += low <= c <= high
        assert low < scale < high
    # Exact for normal errors: each trial holds c with probability 0.90, so the count is
    # Binomial(4000, 0.9), standard deviation 19; 4 of them.
    assert abs(held - 0.9 * trials) <= 4.0 * math.sqrt(0.09 * trials), held
    # Errors of exactly their σ on every flight: the scale is 1 and the interval holds it.
    scale, (low, high) = sigma_scale([1.0] * flights)
    assert scale == pytest.approx(1.0) and low < 1.0 < high
    assert sigma_scale([1.0, math.inf])[1] == (math.inf, math.inf)   # a σ of 0: too narrow
    with pytest.raises(ConfigError, match='at least one'):
        sigma_scale([])


def _flight(alpha: float) -> Flight:
    x = inputs(50)
    x[:, 0] = alpha
    samples = SampleSet(np.arange(50) * 0.02, x, np.zeros((50, 3)),
                        ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle'), OUTPUTS)
    return Flight('synthetic', samples, x, np.zeros((50, 3)), (('CL', 'alpha'),),
                  {'CL_alpha': np.full(50, 5.0)}, {})


def test_calibrate_flight_refuses_a_model_without_noise_model_or_linear_samples():
    model = random_model()
    with pytest.raises(ConfigError, match='synthetic: the model has no noise model'):
        calibrate_flight(model, _flight(0.05))
    x = inputs(200, seed=3)
    training = SampleSet(np.arange(200) * 0.02, x,
                         np.random.default_rng(4).normal(size=(200, 3)), model.input_names,
                         model.output_names)
    with pytest.raises(ConfigError, match='synthetic: no sample with true alpha below'):
        calibrate_flight(with_uncertainty(model, training), _flight(LINEAR_ALPHA + 0.01))


def test_noisy_flight_intervals_hold_the_truth_and_are_sharp(bags, vehicle_file):
    result = run_variant(bags, 'noisy', load_vehicle(vehicle_file))
    assert [d.name for d in result.derivatives] == [
        'CL/alpha', 'Cm/alpha', 'Cm/q_hat', 'Cm/elevator']
    assert result.n_samples > 1000
    for d in result.derivatives:
        # Measured 1.000 for all four with sharpness 1.1-1.6 (see the module docstring).
        assert d.coverage >= 0.8, d
        assert d.sharpness <= 4.0, d


@pytest.mark.slow
def test_calibration_table_noisy_and_turbulent(bags, vehicle_file):
    vehicle = load_vehicle(vehicle_file)
    results = [run_variant(bags, v, vehicle) for v in ('noisy', 'turbulent')]
    print(format_table(results))
    turbulent = {d.name: d for d in results[1].derivatives}
    # In turbulence the lift derivative holds; the Cm reference itself is approximate there
    # (gust-driven alpha-dot, see rpv_study), which no sigma of an alpha-dot-free model sees.
    assert turbulent['CL/alpha'].coverage >= 0.8 and turbulent['CL/alpha'].sharpness <= 4.0
    for d in results[1].derivatives:
        assert d.sharpness <= 4.0, d
