"""Errors in variables: corrected least squares against slopes known by construction.

- White noise on two correlated inputs attenuates OLS's slopes; the correction recovers the
  slopes the labels were made with.
- The noise measurement's growth with the lag: 1 for white noise, 2 for a random walk (both
  by construction); an input rough at the sample rate is left uncorrected, and noise above
  half a direction's variance corrects nothing.
- ``with_uncertainty(..., correct_input_noise=True)`` moves a model's slopes to the corrected
  ones, keeps its coefficients at the samples' mean, and records what it corrected.
"""

from dataclasses import replace

import numpy as np
import pytest

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.checkpoint import model_from_bytes, model_to_bytes
from aero_sysid.identification.errors_in_variables import (
    input_noise_correction,
    MIN_CONDITION,
    WHITE_GROWTH,
    why_uncorrected,
)
from aero_sysid.identification.uncertainty import NoiseModel, with_uncertainty
from aero_sysid.sampling.sampler import smooth_samples
from aero_sysid.sampling.samples import measured_noise_growth, SampleSet

from model_factories import linear_model

NAMES = (('alpha', 'q_hat'), ('CL', 'Cm'))
SLOPES = np.array([[3.0, -2.0], [-0.5, 1.5]])     # (n_out, n_in): what the labels are made of
N = 8000


def _flight(noise_std: tuple[float, float], *, rough: float = 0.0, seed: int = 5) -> SampleSet:
    """50 Hz samples: two smooth correlated inputs with white noise, exact linear labels.

    ``rough``: the step standard deviation of a slowly reverting random walk (AR(1), 0.99)
    added to the second input's signal (labels and input both: a signal rough at the sample
    rate, as turbulence is, not noise).
    """
    rng = np.random.default_rng(seed)
    t = np.arange(N) * 0.02
    first = 0.1 * np.sin(0.9 * t) + 0.05 * np.sin(2.3 * t + 0.4)
    second = 0.6 * first + 0.08 * np.sin(1.7 * t + 1.1)
    signal = np.column_stack([first, second])
    if rough:
        steps, walk = rough * rng.normal(size=N), np.zeros(N)
        for i in range(1, N):
            walk[i] = 0.99 * walk[i - 1] + steps[i]
        signal[:, 1] += walk
    labels = np.array([0.2, 0.01]) + signal @ SLOPES.T + 1e-4 * rng.normal(size=(N, 2))
    measured = signal + np.asarray(noise_std) * rng.normal(size=(N, 2))
    return SampleSet(t, measured, labels, *NAMES)


def test_corrected_least_squares_recovers_the_slopes_white_input_noise_attenuated():
    flight = _flight((0.03, 0.025))        # noise 20-25 % of each input's variance
    ols = OlsModel.fit(flight)
    correction = input_noise_correction(flight, ols)
    assert correction.correctable and correction.corrected.all()
    corrected = ols.theta[:, 1:] + correction.shift
    # OLS is biased well beyond its sampling error (the attenuation is about a fifth)...
    assert np.max(np.abs(ols.theta[:, 1:] / SLOPES - 1.0)) > 0.15
    # ...and the correction takes it out. Tolerance: the lag-2 noise measurement's sampling
    # error over 8000 samples (about 3 % of the noise variance, so about 1 % of a slope
    # attenuated by a fifth), with a factor 2 of margin.
    np.testing.assert_allclose(corrected, SLOPES, rtol=0.03)
    # Its σ is half the range of the corrections over the noise scales 0.8-1.4: about 0.3 of the
    # shift (first order: 0.5 × 0.6), never more than the shift itself.
    ratio = correction.range_std / np.abs(correction.shift)
    assert np.all((ratio > 0.2) & (ratio < 0.5))


def test_the_noise_measurement_grows_by_1_for_white_noise_and_by_2_for_a_random_walk():
    rng = np.random.default_rng(2)
    white, walk = rng.normal(size=N), np.cumsum(rng.normal(size=N))
    growth = measured_noise_growth(np.column_stack([white, walk]))
    # By construction: the lag-2L second difference of white noise has the lag-L one's
    # variance, of a random walk twice it (2·2L against 2L steps). Tolerance: the ratio of two
    # robust variance estimates over 8000 samples, about ±5 %.
    np.testing.assert_allclose(growth, [1.0, 2.0], rtol=0.1)


def test_an_input_rough_at_the_sample_rate_is_left_to_the_sigma():
    flight = _flight((0.03, 0.025), rough=0.03)
    assert flight.input_noise_growth()[0] <= WHITE_GROWTH < flight.input_noise_growth()[1]
    ols = OlsModel.fit(flight)
    correction = input_noise_correction(flight, ols)
    assert correction.corrected.tolist() == [True, False]
    # Only the first input's noise is taken out: its own attenuation (a fifth) is undone where
    # it acts alone, so the slopes move toward the truth on the first column.
    corrected = ols.theta[:, 1:] + correction.shift
    assert np.all(np.abs(corrected[:, 0] - SLOPES[:, 0]) < np.abs(ols.theta[:, 1] - SLOPES[:, 0]))


def test_noise_above_half_an_inputs_variance_leaves_that_input_to_the_sigma():
    flight = _flight((0.09, 0.01))         # the first input's noise ~70 % of its variance
    ols = OlsModel.fit(flight)
    correction = input_noise_correction(flight, ols)
    assert correction.corrected.tolist() == [False, True]
    assert correction.condition >= MIN_CONDITION
    # The second input's noise alone is taken out: the same as correcting a flight with only
    # its noise known (the first input's measured noise set to zero).
    alone = replace(flight, input_noise=np.array([0.0, flight.noise_variance()[1]]))
    np.testing.assert_allclose(correction.shift, input_noise_correction(alone, ols).shift,
                               rtol=1e-12)
    both = _flight((0.09, 0.09))            # both inputs' noise above half their variance
    none = input_noise_correction(both, OlsModel.fit(both))
    assert not none.correctable and not none.shift.any() and not none.range_std.any()
    assert 'more than half the variance' in why_uncorrected(none)


def test_with_uncertainty_moves_a_models_slopes_to_the_corrected_ones_and_says_so():
    flight = _flight((0.03, 0.025))
    ols = OlsModel.fit(flight)
    plain = linear_model(ols.theta[:, 1:], ols.theta[:, 0], flight.inputs, NAMES)
    model = with_uncertainty(plain, flight, correct_input_noise=True)
    centre = flight.inputs.mean(axis=0)
    y0, jac = model.evaluate_one(centre)
    np.testing.assert_allclose(jac, SLOPES, rtol=0.03)              # as the first test
    np.testing.assert_allclose(y0, plain.evaluate_one(centre)[0], atol=1e-12)   # rounding
    noise = NoiseModel.from_model(model_from_bytes(model_to_bytes(model)))
    assert noise.input_noise_corrected == NAMES[0]
    correction = input_noise_correction(flight, ols)
    np.testing.assert_allclose(noise.slope_bias, correction.range_std, rtol=1e-12)
    # Without the option nothing moves, and the σ carries the first-order bias −S⁻¹ Σ_n β̂.
    untouched = with_uncertainty(plain, flight)
    np.testing.assert_array_equal(untouched.evaluate_one(centre)[1], plain.evaluate_one(centre)[1])
    kept = NoiseModel.from_model(untouched)
    assert kept.input_noise_corrected == ()
    assert np.all(np.abs(kept.slope_bias) > np.abs(correction.range_std))


def test_smoothing_keeps_the_growth_measured_before_it():
    flight = _flight((0.03, 0.025))
    smoothed = smooth_samples(flight, 0.2, 0.1)
    np.testing.assert_array_equal(smoothed.noise_growth, flight.input_noise_growth())
    # Measured after the smoothing the noise is no longer white: it would read as signal.
    assert np.all(measured_noise_growth(smoothed.inputs) > WHITE_GROWTH)
    assert smoothed.select(('q_hat',)).noise_growth.tolist() == [smoothed.noise_growth[1]]
    joined = SampleSet.concatenate([smoothed, smoothed])
    np.testing.assert_array_equal(joined.noise_growth, smoothed.noise_growth)


@pytest.mark.parametrize('growth', [np.array([1.0]), np.ones((2, 2))])
def test_a_growth_of_the_wrong_shape_is_refused(growth):
    flight = _flight((0.03, 0.025))
    with pytest.raises(ValueError, match='noise_growth shape'):
        SampleSet(flight.stamps, flight.inputs, flight.coefficients, *NAMES,
                  noise_growth=growth)
