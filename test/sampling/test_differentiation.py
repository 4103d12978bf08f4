"""Savitzky–Golay differentiation: exactness, accuracy, delay and measured noise amplification."""

import numpy as np
import pytest

from aero_sysid.sampling.differentiation import (
    delay_samples,
    derivative_weights,
    differentiate,
    noise_gain,
    StreamingDifferentiator,
)
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig

from flight_messages import AnalyticFlight, NS, TEST_VEHICLE

DT = 0.01  # s


def jittered_stamps(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return 1.0 + np.cumsum(DT * (1.0 + 0.3 * rng.uniform(-1.0, 1.0, n)))


@pytest.mark.parametrize('mode', ['causal', 'centred'])
@pytest.mark.parametrize('window,order', [(5, 2), (9, 2), (9, 3), (11, 4)])
def test_polynomial_of_the_fit_order_is_differentiated_exactly(mode, window, order):
    t = jittered_stamps(60)
    x = t - 1.3
    coeffs = np.array([0.7, -1.1, 2.3, 0.4, -0.9])[:order + 1]
    y = np.polyval(coeffs[::-1], x)
    dy = np.polyval(np.polyder(coeffs[::-1]), x)
    d = differentiate(t, y, window, order, mode)
    have = ~np.isnan(d)
    assert have.sum() == (60 if mode == 'centred' else 60 - window + 1)
    np.testing.assert_allclose(d[have], dy[have], rtol=0, atol=1e-9)


def test_sinusoid_within_the_analytic_truncation_bound():
    # A least-squares line (order 1 or its centred equal, order 2) over ±h samples has slope
    # error y'''·dt²·Σk⁴/(6·Σk²) for a cubic term; for window 9, Σk⁴/Σk² = 708/60 = 11.8.
    omega = 2 * np.pi * 1.5
    t = np.arange(0.0, 3.0, DT)
    d = differentiate(t, np.sin(omega * t), 9, 2, 'centred')
    bound = omega ** 3 * DT ** 2 * 11.8 / 6.0
    err = np.abs(d - omega * np.cos(omega * t))[4:-4]
    assert err.max() <= 1.01 * bound
    assert err.max() >= 0.9 * bound   # the bound is the actual leading error, not slack
    # Causal order 2: the end-point slope of np.polyfit's quadratic over the last 9 samples (an
    # independent least-squares implementation); its truncation error is larger, < 6% of ω here.
    d = differentiate(t, np.sin(omega * t), 9, 2, 'causal')
    for k in range(8, len(t), 37):
        fit = np.polyfit(t[k - 8:k + 1] - t[k], np.sin(omega * t[k - 8:k + 1]), 2)
        assert d[k] == pytest.approx(fit[1], abs=1e-9)
    assert np.nanmax(np.abs(d - omega * np.cos(omega * t))) < 0.06 * omega


def test_weights_are_the_classic_savitzky_golay_coefficients():
    # Window 5, order 2, centre: (-2, -1, 0, 1, 2) / 10 per sample period (tabulated).
    np.testing.assert_allclose(derivative_weights(np.arange(-2.0, 3.0), 2),
                               [-0.2, -0.1, 0, 0.1, 0.2], atol=1e-14)
    # End point of a 3-point quadratic: (1, -4, 3) / 2 (the one-sided difference formula).
    np.testing.assert_allclose(derivative_weights(np.array([-2.0, -1.0, 0.0]), 2),
                               [0.5, -2, 1.5], atol=1e-13)


@pytest.mark.parametrize('mode', ['causal', 'centred'])
def test_measured_noise_amplification_matches_the_weights(mode, capsys):
    rng = np.random.default_rng(7)
    sigma, n = 0.01, 40000
    t = np.arange(n) * DT
    d = differentiate(t, sigma * rng.normal(size=n), 9, 2, mode)
    inner = d[9:-9]
    measured = inner.std() * DT / sigma
    assert measured == pytest.approx(noise_gain(9, 2, mode), rel=0.03)
    with capsys.disabled():
        print(f'\n[noise] window 9, order 2, {mode}: derivative std = {measured:.3f} σ/dt '
              f'(analytic {noise_gain(9, 2, mode):.3f}); delay {delay_samples(9, mode)} samples')


def test_causal_costs_noise_centred_costs_delay():
    assert delay_samples(9, 'centred') == 4 and delay_samples(9, 'causal') == 0
    # The centred derivative is the same least-squares fit evaluated in the middle: lower noise.
    assert noise_gain(9, 2, 'causal') / noise_gain(9, 2, 'centred') > 3.0


@pytest.mark.parametrize('mode', ['causal', 'centred'])
def test_streaming_equals_batch_and_emits_after_the_delay(mode):
    t = jittered_stamps(40, seed=2)
    y = np.stack([np.sin(3 * t), np.cos(2 * t)], -1)
    dropped = []
    diff = StreamingDifferentiator(9, 2, mode, max_gap_ns=NS,
                                   on_drop=lambda r, d: dropped.append(r))
    stamps_ns = np.round(t * NS).astype(np.int64)
    got = {}
    for k, t_ns in enumerate(stamps_ns):
        for index, derivative in diff.push(int(t_ns), y[k], k):
            # Causal: the sample itself; centred, once running: the sample `lag` back.
            assert index == k if mode == 'causal' else index <= k - diff.lag
            got[index] = derivative
    for index, derivative in diff.end_segment():
        got[index] = derivative
    batch = differentiate(stamps_ns / NS, y, 9, 2, mode)
    for index, derivative in got.items():
        np.testing.assert_allclose(derivative, batch[index], rtol=1e-9)
    expected = 40 if mode == 'centred' else 32
    assert len(got) == expected and dropped == ['warmup'] * (40 - expected)


def test_a_gap_splits_the_segment():
    dropped = []
    diff = StreamingDifferentiator(5, 2, 'centred', max_gap_ns=NS // 10,
                                   on_drop=lambda r, d: dropped.append(r))
    out = []
    for k in range(8):
        out += diff.push(NS + k * NS // 100, np.array([float(k)]), k)
    # 0.5 s later: the first segment is closed and emitted whole, the new one starts empty.
    out += diff.push(2 * NS, np.array([0.0]), 99)
    assert [i for i, _ in out] == list(range(8))
    assert diff.end_segment() == [] and dropped == ['warmup']


def test_sampler_delay_in_seconds():
    flight = AnalyticFlight()
    msgs = flight.messages({'imu': 0.01, 'odom': 0.01, 'controls': 0.01}, 0.5)
    for mode, lag in (('centred', 5), ('causal', 0)):   # the default window is 11
        sampler = CoefficientSampler(TEST_VEHICLE, SamplerConfig(differentiator=mode))
        for kind, _, msg in msgs:
            sampler.add(kind, msg)
        assert sampler.delay_samples == lag
        assert sampler.delay == pytest.approx(lag * 0.01, abs=1e-9)
    inputs_only = CoefficientSampler(TEST_VEHICLE, SamplerConfig(differentiator='centred',
                                                                 with_coefficients=False))
    assert inputs_only.delay == 0.0
