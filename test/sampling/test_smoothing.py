"""Zero-phase smoothing of the offline samples: the filter, its runs, and what it buys a fit."""

from dataclasses import replace

import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.differentiation import smooth, smoothing_gain, value_weights
from aero_sysid.sampling.sampler import OFFLINE_DEFAULTS, SamplerConfig, smooth_samples
from aero_sysid.sampling.samples import measured_noise_variance, NoiseMeter, SampleSet
from aero_sysid.shipped import shipped_path
from aero_sysid.studies import rpv_study

# Savitzky & Golay (1964), table I, smoothing (value) coefficients, quadratic/cubic.
PUBLISHED = {7: np.array([-2, 3, 6, 7, 6, 3, -2]) / 21.0,
             11: np.array([-36, 9, 44, 69, 84, 89, 84, 69, 44, 9, -36]) / 429.0}


@pytest.mark.parametrize('window', sorted(PUBLISHED))
def test_value_weights_are_the_published_savitzky_golay_table(window):
    offsets = np.arange(window, dtype=float) - window // 2
    # A pseudo-inverse of a small well-conditioned Vandermonde matrix: rounding only.
    np.testing.assert_allclose(value_weights(offsets, 3), PUBLISHED[window], rtol=1e-12,
                               atol=1e-14)


def test_a_cubic_on_jittered_stamps_passes_unchanged():
    rng = np.random.default_rng(0)
    t = np.cumsum(0.02 * (1.0 + 0.3 * rng.uniform(-1.0, 1.0, 80)))
    y = np.stack([0.3 - 1.2 * t + 0.8 * t ** 2 - 0.25 * t ** 3, np.cos(0.0 * t)], axis=1)
    # Exact for degree <= 3 at every sample, the off-centre ends too; rounding of the fits.
    np.testing.assert_allclose(smooth(t, y, 11, 3), y, rtol=0, atol=1e-12)


def test_white_noise_leaves_with_the_norm_of_the_weights():
    noise = np.random.default_rng(1).standard_normal((40000, 1))
    out = smooth(np.arange(40000) * 0.01, noise, 11, 3)[100:-100, 0]
    # Interior std = ||w|| of the published weights, sqrt(89/429) = 0.455. The smoothed noise
    # is correlated over 11 samples (about 3600 independent values): the std's standard error
    # is about 1.2 %, so 5 % is four of them.
    assert np.std(out) == pytest.approx(np.linalg.norm(PUBLISHED[11]), rel=0.05)


def test_smoothing_gain_is_the_norm_of_the_published_weights():
    # sqrt(89/429) from table I's 11-point cubic; rounding of a 4x11 pseudo-inverse only.
    assert smoothing_gain(11, 3) == pytest.approx(np.linalg.norm(PUBLISHED[11]), rel=1e-12)


def test_measured_noise_variance_recovers_white_noise_on_a_smooth_signal():
    rng = np.random.default_rng(0)
    t = np.arange(20000) * 0.01
    x = np.column_stack([np.sin(0.7 * t) + 0.01 * rng.normal(size=t.size),
                         3.0 * np.sin(0.2 * t) + 0.002 * rng.normal(size=t.size)])
    # The MAD of 20000 Gaussian second differences has a ~1.1 % standard error (variance:
    # ~2.2 %); 8 % is more than 3σ, and the signal's lag-2 curvature adds < 1e-3 of the noise.
    assert measured_noise_variance(x) == pytest.approx([1e-4, 4e-6], rel=0.08)


def test_smoothed_samples_carry_the_noise_they_were_measured_with():
    rng = np.random.default_rng(3)
    t = np.arange(20000) * 0.01
    clean = np.column_stack([np.sin(0.7 * t), 3.0 * np.sin(0.2 * t)])
    sigma = np.array([0.01, 0.002])
    samples = SampleSet(t, clean + sigma * rng.standard_normal(clean.shape),
                        clean[:, :1], ('alpha', 'airspeed'), ('CL',))
    out = smooth_samples(samples, 0.1, 0.1)           # 11 samples at 100 Hz: gain² 89/429
    left = np.var((out.inputs - clean)[100:-100], axis=0)
    # The noise left in the smoothed inputs is sigma² x 89/429 (the smoothed noise is
    # correlated over 11 samples, ~1800 independent values: the variance's standard error is
    # ~3.3 %; 12 % is over 3 of them plus the 8 % of the raw measurement above).
    np.testing.assert_allclose(left, sigma ** 2 * 89 / 429, rtol=0.12)
    np.testing.assert_allclose(out.noise_variance(), left, rtol=0.12)
    # Measured again from the smoothed inputs, the same rule sees a fifth of it (0.20 here):
    # the lag-2 differences of smoothed noise are mostly cancelled.
    assert np.all(measured_noise_variance(out.inputs) < 0.3 * left)
    # Selecting reorders it; joining two sets averages it by their sizes.
    assert out.select(('airspeed', 'alpha'), ()).noise_variance() == pytest.approx(
        out.noise_variance()[::-1], rel=1e-15)
    joined = SampleSet.concatenate([out, replace(out.subset(np.arange(100)),
                                                 input_noise=np.zeros(2))])
    assert joined.noise_variance() == pytest.approx(out.noise_variance() * 20000 / 20100,
                                                    rel=1e-12)


def test_runs_are_smoothed_apart_and_short_ones_are_kept():
    rng = np.random.default_rng(2)
    stamps = np.concatenate([np.arange(40) * 0.01, 1.0 + np.arange(40) * 0.01,
                             3.0 + np.arange(5) * 0.01])
    level = np.concatenate([np.zeros(40), np.ones(40), np.full(5, 2.0)])
    noise = 0.01 * rng.standard_normal(len(stamps))
    noise[-5:] = 0.0
    samples = SampleSet(stamps, (level + noise)[:, None], (level - noise)[:, None],
                        ('alpha',), ('CL',))
    out = smooth_samples(samples, 0.1, 0.1)          # 11 samples at 100 Hz; the gaps are 0.6 s
    # No run sees its neighbour's level: each stays at its own mean to the noise the cubic
    # leaves (0.46 x 0.01 interior, up to about 0.9 x at the ends; 5 sigma).
    for lo, hi, value in ((0, 40, 0.0), (40, 80, 1.0)):
        for column in (out.inputs[lo:hi, 0], out.coefficients[lo:hi, 0]):
            assert np.max(np.abs(column - value)) < 0.045
        assert np.std(out.inputs[lo:hi, 0] - value) < 0.8 * np.std(noise[lo:hi])
    # The 5-sample run is shorter than the window: unchanged, to the bit.
    assert np.array_equal(out.inputs[-5:, 0], samples.inputs[-5:, 0])
    assert smooth_samples(samples, 0.0, 0.1) is samples


def test_a_negative_span_is_refused_by_name():
    with pytest.raises(ConfigError, match='sampler.smoothing_s'):
        SamplerConfig(smoothing_s=-0.1)


def test_smoothing_sharpens_least_squares_on_the_shipped_noisy_flight():
    vehicle = load_vehicle(shipped_path('config/rpv.yaml'))
    bag = shipped_path('bags/baseline_noisy')
    errors = {}
    for span in (0.0, OFFLINE_DEFAULTS['smoothing_s']):
        flight = rpv_study.load_flight(bag, vehicle, replace(rpv_study.SAMPLER, smoothing_s=span))
        ols = OlsModel.fit(flight.samples)
        linear = flight.alpha < rpv_study.LINEAR_ALPHA
        errors[span] = {}
        for c, n in flight.pairs:
            truth = np.median(flight.reference[rpv_study.key(c, n)][linear])
            slope = ols.theta[flight.samples.coefficient_names.index(c),
                              1 + flight.samples.input_names.index(n)]
            errors[span][n, c] = abs(slope / truth - 1.0)
    raw, smoothed = errors[0.0], errors[OFFLINE_DEFAULTS['smoothing_s']]
    # The vane's noise biases CL_alpha 1.3 % low unsmoothed (errors in variables: the bias is
    # the noise-to-signal variance). 0.2 s at 100 Hz is the 21-sample cubic, which keeps
    # 987/9177 = 0.108 of the noise variance: about 0.14 % is predicted, 0.4 % allowed for the
    # label noise (measured 0.01 %).
    assert raw['alpha', 'CL'] > 0.008
    assert smoothed['alpha', 'CL'] < 0.004
    # Every assessed slope improves (measured 1.3-2.5x for the pitch derivatives, 130x CL_alpha).
    for k in raw:
        assert smoothed[k] < 0.8 * raw[k], k


def test_a_noise_meter_joins_batches_into_one_series():
    rng = np.random.default_rng(4)
    t = np.arange(20000) * 0.01
    x = np.column_stack([np.sin(0.7 * t) + 0.01 * rng.normal(size=t.size),
                         3.0 * np.sin(0.2 * t) + 0.002 * rng.normal(size=t.size)])
    meter = NoiseMeter(2, capacity=len(x))
    for lo in range(0, len(x), 3):                  # batches shorter than one difference
        meter.add(x[lo:lo + 3])
    # The same series, the same differences: the one-shot measurement to rounding.
    np.testing.assert_allclose(meter.variance(), measured_noise_variance(x), rtol=1e-12)
    # A bounded memory measures the last `capacity` differences only.
    short = NoiseMeter(2, capacity=1000)
    short.add(x)
    np.testing.assert_allclose(short.variance(), measured_noise_variance(x[-1004:]), rtol=1e-12)
    assert np.all(NoiseMeter(2).variance() == 0.0)
