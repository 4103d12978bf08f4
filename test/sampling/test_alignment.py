"""Stamp alignment: independent of arrival interleaving, bounded interpolation error, waiting."""

import numpy as np
import pytest

from aero_sysid.messages.records import Record
from aero_sysid.sampling.alignment import StampAligner
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig

from flight_messages import AnalyticFlight, NS, TEST_VEHICLE

ALL_INPUTS = ('alpha', 'beta', 'q_hat', 'p_hat', 'r_hat', 'alpha_dot_hat', 'airspeed', 'elevator',
              'aileron', 'rudder', 'throttle')
ALL_COEFFICIENTS = ('CL', 'CD', 'Cm', 'CY', 'Cl', 'Cn')
# Multi-rate like a real flight computer: IMU 100 Hz, odometry 50 Hz, air data 25 Hz, controls
# 20 Hz, thrust 40 Hz, with stamps offset from the IMU's.
PERIODS = {'imu': 0.01, 'odom': 0.02, 'air_velocity': 0.04, 'controls': 0.05, 'thrust': 0.025}
OFFSETS = {'odom': 0.003, 'air_velocity': -0.011, 'controls': 0.007, 'thrust': 0.0015}


def interleave(messages, rng, latency):
    """Random arrival order that keeps each topic's own order (a topic is one FIFO channel).

    Each message arrives at its stamp plus a random per-message latency up to ``latency`` s;
    arrivals on one topic are kept in stamp order, as a transport delivers them.
    """
    arrival = {}
    out = []
    for kind, t_ns, msg in messages:
        a = max(t_ns + int(rng.uniform(0.0, latency) * NS), arrival.get(kind, 0))
        arrival[kind] = a
        out.append((a, t_ns, kind, msg))
    out.sort(key=lambda item: (item[0], item[1]))
    return [(kind, msg) for _, _, kind, msg in out]


def run(messages, config):
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    samples = []
    for kind, msg in messages:
        samples += sampler.add(kind, msg)
    return samples + sampler.flush(), sampler


@pytest.mark.parametrize('mode,interpolation', [('causal', 'linear'), ('centred', 'linear'),
                                                ('centred', 'cubic')])
def test_shuffled_arrival_gives_the_identical_sample_stream(mode, interpolation):
    flight = AnalyticFlight()
    messages = flight.messages(PERIODS, 2.0, OFFSETS)
    config = SamplerConfig(inputs=ALL_INPUTS, coefficients=ALL_COEFFICIENTS, differentiator=mode,
                           interpolation=interpolation, use_air_velocity=True, use_thrust=True)
    reference, _ = run([(kind, msg) for kind, _, msg in messages], config)
    assert len(reference) > 150
    rng = np.random.default_rng(42)
    for _ in range(5):
        shuffled, sampler = run(interleave(messages, rng, latency=0.3), config)
        assert [s.stamp for s in shuffled] == [s.stamp for s in reference]
        for a, b in zip(shuffled, reference):
            assert np.array_equal(a.inputs, b.inputs)
            assert np.array_equal(a.coefficients, b.coefficients)
        assert sampler.counters['out_of_order'] == 0


def test_multi_rate_interpolation_error_is_within_the_linear_bound():
    # Linear interpolation of f between samples Δ apart errs by at most Δ²/8 · max|f''|.
    omega, delta = 3.0, 0.05
    records = []
    for k in range(60):
        t = 1.0 + 0.004 + k * delta
        records.append(Record('odom', int(round(t * NS)),
                              np.array([np.sin(omega * t), 2.0 * t, 0.0, 0.0])))
    imu_stamps = np.round((1.05 + np.arange(250) * 0.01) * NS).astype(np.int64)
    records += [Record('imu', int(t), np.zeros(6)) for t in imu_stamps]
    records.sort(key=lambda r: r.stamp_ns)
    aligner = StampAligner(['odom'], {}, max_gap=0.1, max_wait=1.0, on_drop=lambda r, d: None)
    states = [s for r in records for s in aligner.add(r)]
    t = np.array([s.stamp_ns for s in states]) / NS
    odom = np.stack([s.values['odom'] for s in states])
    assert len(states) == 250
    err = np.abs(odom[:, 0] - np.sin(omega * t))
    assert err.max() <= delta ** 2 / 8 * omega ** 2
    assert err.max() > 0.5 * delta ** 2 / 8 * omega ** 2  # the bound is tight, not vacuous
    np.testing.assert_allclose(odom[:, 1], 2.0 * t, atol=1e-12)  # a linear signal is exact


def align_odom(times, signal, imu_times, interpolation):
    records = [Record('odom', int(round(t * NS)), np.array([signal(t), 0.0, 0.0, 0.0]))
               for t in times]
    records += [Record('imu', int(round(t * NS)), np.zeros(6)) for t in imu_times]
    records.sort(key=lambda r: r.stamp_ns)
    aligner = StampAligner(['odom'], {}, max_gap=0.1, max_wait=1.0, on_drop=lambda r, d: None,
                           interpolation=interpolation)
    states = [s for r in records for s in aligner.add(r)]
    return (np.array([s.stamp_ns for s in states]) / NS,
            np.array([s.values['odom'][0] for s in states]))


def test_cubic_interpolation_is_exact_for_cubics_and_beats_linear():
    rng = np.random.default_rng(5)
    times = 1.0 + np.cumsum(rng.uniform(0.015, 0.025, 80))     # jittered 50 Hz
    imu_times = np.arange(1.1, times[-1] - 0.1, 0.01)
    cubic = lambda t: 0.3 * (t - 1.5) ** 3 - (t - 1.5) ** 2 + 2.0  # noqa: E731
    t, got = align_odom(times, cubic, imu_times, 'cubic')
    assert len(t) == len(imu_times)
    np.testing.assert_allclose(got, cubic(t), atol=1e-12)
    # On a sinusoid the 4-point error is at most max|f''''|/24 · max|Π(t - t_m)|, far below
    # linear's Δ²/8 · max|f''|.
    t, lin = align_odom(times, np.sin, imu_times, 'linear')
    _, cub = align_odom(times, np.sin, imu_times, 'cubic')
    assert np.abs(cub - np.sin(t)).max() < 0.05 * np.abs(lin - np.sin(t)).max()
    assert np.abs(cub - np.sin(t)).max() < 1.0 / 24 * (2 * 0.025) ** 2 * 0.025 ** 2


def test_identical_stamps_emit_when_the_last_stream_arrives():
    flight = AnalyticFlight()
    sampler = CoefficientSampler(TEST_VEHICLE, SamplerConfig(with_coefficients=False))
    for k in range(3):
        t_ns = NS + k * 10_000_000
        for kind in ('controls', 'imu'):
            assert sampler.add(kind, flight.message(kind, t_ns)) == []
        samples = sampler.add('odom', flight.message('odom', t_ns))
        assert [s.stamp for s in samples] == [t_ns / NS]


def test_slow_stream_waits_then_a_stale_one_drops():
    drops = []
    aligner = StampAligner(['odom'], {}, max_gap=0.1, max_wait=0.5,
                           on_drop=lambda r, d: drops.append((r, d)))
    odom = lambda t: Record('odom', int(t * NS), np.zeros(4))  # noqa: E731
    imu = lambda t: Record('imu', int(t * NS), np.zeros(6))    # noqa: E731
    assert aligner.add(odom(1.0)) == []
    assert aligner.add(imu(1.05)) == []              # waits for odometry at or after 1.05 s
    assert len(aligner.add(odom(1.1))) == 1          # 0.05 s either side: aligned
    assert aligner.add(imu(1.15)) == []
    # The next odometry comes 0.3 s later: 1.15 s can never have a record within 0.1 s after.
    assert aligner.add(odom(1.4)) == [] and drops[-1][0] == 'stale'
    assert 'odom' in drops[-1][1]
    # A silent stream: the sample waits max_wait of data time, then it is dropped.
    assert aligner.add(imu(1.45)) == []
    assert aligner.add(imu(1.9)) == [] and len(drops) == 1
    aligner.add(imu(2.0))
    assert [r for r, _ in drops] == ['stale', 'stale']


def test_optional_stream_joins_from_its_first_record():
    seen = []
    aligner = StampAligner(['odom'], {'air_velocity': None}, max_gap=0.1, max_wait=1.0,
                           on_drop=lambda r, d: seen.append(r))
    rec = lambda kind, t, n: Record(kind, int(round(t * NS)), np.zeros(n))  # noqa: E731
    out = []
    for t in (1.0, 1.01, 1.02):
        out += aligner.add(rec('odom', t, 4)) + aligner.add(rec('imu', t, 6))
    assert ['air_velocity' in s.values for s in out] == [False] * 3
    out = aligner.add(rec('air_velocity', 1.03, 3))
    out += aligner.add(rec('odom', 1.03, 4)) + aligner.add(rec('imu', 1.03, 6))
    assert len(out) == 1 and 'air_velocity' in out[0].values and not seen
