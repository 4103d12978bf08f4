"""The sampler core under faults: every rejection counted, nothing raised, sampling goes on.

Message-level rejections and a 10 000-message fuzz; clock jumps of the sender without sim time,
the optional-topic start grace, the specific-force gate and bounded memory under a 10x burst.
"""

import math
import tracemalloc

import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.sampling.alignment import MAX_BUFFER
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig

from fault_cases import CASES, FLIGHT, fuzz_message, KINDS, odom_velocity, STEP, stream
from flight_messages import imu, NS, TEST_VEHICLE


def run(messages, config=SamplerConfig(differentiator='centred')):
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    samples = []
    for kind, msg in messages:
        samples += sampler.add(kind, msg)
    return samples + sampler.flush(), sampler


@pytest.mark.parametrize('reason', sorted(CASES))
def test_each_rejection_is_counted_and_sampling_goes_on(reason):
    faults, count, overrides = CASES[reason]
    config = SamplerConfig(differentiator='centred', **overrides)
    clean, _ = run(stream(120), config)
    samples, sampler = run(stream(120, faults), config)
    assert sampler.counters[reason] == count, dict(sampler.counters)
    assert reason in sampler.last_detail
    # Sampling continues: the last stamps are still produced, and no NaN comes out.
    assert samples[-1].stamp == clean[-1].stamp
    assert len(samples) >= len(clean) - 40
    assert all(np.all(np.isfinite(s.inputs)) and np.all(np.isfinite(s.coefficients))
               for s in samples)


def test_details_name_the_topic_and_joint():
    _, sampler = run(stream(40, CASES['missing_control'][0]))
    assert 'controls' in sampler.last_detail['missing_control']
    assert "'elevator'" in sampler.last_detail['missing_control']
    _, sampler = run(stream(40, CASES['nan'][0]))
    assert 'odom' in sampler.last_detail['nan']
    assert 'twist.twist.linear.x' in sampler.last_detail['nan']


def test_a_non_unit_quaternion_is_accepted():
    faults = {(30, 'odom'): odom_velocity([24.0, 0.0, -2.0], (0.0, 0.0, 0.0, 7.0))}
    _, sampler = run(stream(40, faults))
    assert sampler.counters['accepted_odom'] == 40 and sampler.counters['zero_quaternion'] == 0


def test_limit_rejection_restarts_the_differentiator_window():
    # A rejected stretch is not spanned by a window: the samples after it start a new segment.
    faults = {(k, 'odom'): odom_velocity([3.0, 0.0, 0.0]) for k in range(30, 33)}
    samples, sampler = run(stream(80, faults), SamplerConfig(differentiator='causal', window=9))
    assert sampler.counters['low_airspeed'] == 3
    assert sampler.counters['warmup'] == 2 * 8   # start, and again after the stretch


@pytest.mark.parametrize('mode', ['causal', 'centred'])
def test_reset_after_a_clock_jump_back(mode):
    config = SamplerConfig(differentiator=mode)
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    before = [s for kind, msg in stream(60) for s in sampler.add(kind, msg)]
    assert before
    # The clock jumps back 0.5 s (a restarted simulator): every message is now out of order...
    replay = stream(60, start=NS // 2 + 7 * STEP // 10)
    assert [s for kind, msg in replay[:9] for s in sampler.add(kind, msg)] == []
    assert sampler.counters['out_of_order'] == 9
    # ...until the node resets. Nothing from before the reset reaches a later sample: the output
    # is what a fresh sampler gives on the same messages.
    sampler.reset()
    after = [s for kind, msg in replay[9:] for s in sampler.add(kind, msg)] + sampler.flush()
    fresh, _ = run(replay[9:], config)
    assert [s.stamp for s in after] == [s.stamp for s in fresh]
    assert all(np.array_equal(a.coefficients, b.coefficients) for a, b in zip(after, fresh))
    assert sampler.counters['resets'] == 1


def test_fuzz_ten_thousand_malformed_messages():
    rng = np.random.default_rng(2024)
    good_messages = stream(1000)
    messages = []
    n_bad = 0
    for kind, msg in good_messages:
        messages.append((kind, msg))
        t_ns = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        for _ in range(rng.poisson(3.4)):
            defect = rng.uniform()
            if defect < 0.1:    # well-formed, but stamped before this topic's last stamp
                bad = (kind, FLIGHT.message(kind, t_ns - int(rng.integers(1, 3 * NS))))
            elif defect < 0.2:  # well-formed, but repeating this topic's last stamp
                bad = (kind, FLIGHT.message(kind, t_ns))
            elif defect < 0.3:  # well-formed, but more than max_future ahead
                bad_kind = KINDS[rng.integers(3)]
                bad = (bad_kind, FLIGHT.message(bad_kind, t_ns + int(rng.uniform(5.1, 1e6) * NS)))
            else:
                bad_kind = KINDS[rng.integers(3)]
                bad = (bad_kind, fuzz_message(bad_kind, t_ns, rng))
            messages.append(bad)
            n_bad += 1
    assert n_bad >= 10_000
    samples, sampler = run(messages, SamplerConfig(differentiator='causal'))
    assert all(np.all(np.isfinite(s.inputs)) and np.all(np.isfinite(s.coefficients))
               for s in samples)
    rejected = sum(v for k, v in sampler.counters.items()
                   if not k.startswith(('accepted_', 'ignored_')) and k not in ('samples',))
    assert rejected >= n_bad
    # The good stream still gets through: most of its 1000 stamps become samples.
    assert len(samples) > 900, dict(sampler.counters)
    for reason in ('out_of_order', 'duplicate', 'future', 'nan', 'malformed', 'bad_stamp',
                   'joint_mismatch', 'missing_control'):
        assert sampler.counters[reason] > 100, reason


def test_config_errors_name_the_field():
    with pytest.raises(ConfigError, match='sampler.inputs.*gamma'):
        SamplerConfig(inputs=('alpha', 'gamma'))
    with pytest.raises(ConfigError, match='sampler.window'):
        SamplerConfig(window=8)
    with pytest.raises(ConfigError, match='sampler.window'):
        SamplerConfig(window=3, order=2)
    with pytest.raises(ConfigError, match='sampler.differentiator'):
        SamplerConfig(differentiator='forward')
    with pytest.raises(ConfigError, match='sampler.coefficients.*repeated'):
        SamplerConfig(coefficients=('CL', 'CL'))
    with pytest.raises(ConfigError, match='sampler.max_gap'):
        SamplerConfig(max_gap=-1.0)
    with pytest.raises(ConfigError, match='sampler.use_thrust'):
        SamplerConfig(use_thrust='yes')
    assert SamplerConfig(inputs=['alpha', 'elevator']).inputs == ('alpha', 'elevator')


def test_unknown_kind_is_a_programming_error():
    with pytest.raises(ValueError, match='unknown message kind'):
        CoefficientSampler(TEST_VEHICLE).add('gps', None)


def feed(sampler: CoefficientSampler, messages: list) -> list:
    return [s for kind, msg in messages for s in sampler.add(kind, msg)]


def same(a: list, b: list) -> bool:
    """Identical sample streams: stamps, inputs and coefficients bit for bit."""
    return len(a) == len(b) and all(
        x.stamp == y.stamp and np.array_equal(x.inputs, y.inputs)
        and np.array_equal(x.coefficients, y.coefficients) for x, y in zip(a, b))


def test_a_looped_stream_without_sim_time_is_a_time_jump_and_sampling_resumes():
    config = SamplerConfig(differentiator='centred')
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    first = feed(sampler, stream(300))                   # 1.00 .. 3.99 s
    assert first
    second = feed(sampler, stream(300))                  # the bag starts again at 1.00 s
    assert sampler.counters['time_jump'] == 1 and sampler.counters['resets'] == 1
    assert sampler.rejections[('imu', 'time_jump')] == 1
    assert 'jumped from 3.990 s to 1.000 s' in sampler.last_detail['time_jump']
    assert sampler.counters['out_of_order'] == 0        # nothing of the new pass was lost
    # No sample spans the jump: the second pass is exactly what a fresh sampler makes of it.
    assert same(second, feed(CoefficientSampler(TEST_VEHICLE, config), stream(300)))


def test_a_forward_jump_beyond_max_future_resumes_instead_of_refusing_forever():
    sampler = CoefficientSampler(TEST_VEHICLE)
    feed(sampler, stream(100))
    later = feed(sampler, stream(100, start=600 * NS))  # the simulator restarted 10 min on
    assert sampler.counters['time_jump'] == 1 and sampler.counters['future'] == 0
    assert later and later[-1].stamp == 600 + 99 * STEP / NS


def test_stray_old_or_future_stamps_never_reset_the_sampler():
    start = 10 * NS
    clean = feed(CoefficientSampler(TEST_VEHICLE), stream(200, start=start))
    messages = stream(200, start=start)
    # Two stray IMU messages 3 s old (a stream needs three), one an hour ahead, an old odom.
    strays = [(60, 'imu', imu(start + 60 * STEP - 3 * NS, [0, 0, 0], [0, 0, -9.8])),
              (61, 'imu', imu(start + 62 * STEP - 3 * NS, [0, 0, 0], [0, 0, -9.8])),
              (90, 'imu', FLIGHT.message('imu', start + 3600 * NS)),
              (120, 'odom', FLIGHT.message('odom', start))]
    for offset, (index, kind, msg) in enumerate(strays):
        messages.insert(3 * index + offset, (kind, msg))
    sampler = CoefficientSampler(TEST_VEHICLE)
    assert same(feed(sampler, messages), clean)
    assert sampler.counters['resets'] == 0 and sampler.counters['time_jump'] == 0
    assert sampler.counters['out_of_order'] == 3 and sampler.counters['future'] == 1
    assert sampler.rejections[('imu', 'out_of_order')] == 2
    assert sampler.rejections[('odom', 'out_of_order')] == 1


def test_auto_thrust_is_subtracted_from_the_first_sample_on():
    kinds = KINDS + ('thrust',)                           # thrust arrives last at each stamp
    required = feed(CoefficientSampler(TEST_VEHICLE, SamplerConfig(use_thrust=True)),
                    stream(60, kinds=kinds))
    auto = CoefficientSampler(TEST_VEHICLE, SamplerConfig(use_thrust=None))
    assert same(feed(auto, stream(60, kinds=kinds)), required)
    # Thrust starting 50 ms late (within the max_gap grace): the samples before it are dropped,
    # not computed without it.
    late = [(k, m) for k, m in stream(60, kinds=kinds)
            if k != 'thrust' or m.header.stamp.nanosec >= 50_000_000]
    auto = CoefficientSampler(TEST_VEHICLE, SamplerConfig(use_thrust=None))
    got = feed(auto, late)
    by_stamp = {s.stamp: s for s in required}
    assert got and got[0].stamp >= 1.05
    assert same(got, [by_stamp[s.stamp] for s in got])
    # No thrust at all: after the grace the samples are computed without it, none lost.
    absent = feed(CoefficientSampler(TEST_VEHICLE, SamplerConfig(use_thrust=None)), stream(60))
    assert same(absent, feed(CoefficientSampler(TEST_VEHICLE, SamplerConfig(use_thrust=False)),
                             stream(60)))


def test_specific_force_beyond_the_physical_limit_is_gated():
    messages = stream(120)
    for k in (40, 41, 80):                                # 100 g accelerometer glitches
        messages[3 * k] = ('imu', imu(NS + k * STEP, [0, 0, 0], [0.0, 0.0, 100 * 9.81]))
    sampler = CoefficientSampler(TEST_VEHICLE, SamplerConfig(differentiator='centred'))
    samples = feed(sampler, messages) + sampler.flush()
    assert sampler.counters['specific_force_limit'] == 3
    assert '981.0 m/s² > 196.133' in sampler.last_detail['specific_force_limit']
    stamps = {round(s.stamp * 100) for s in samples}
    assert not stamps & {140, 141, 180} and max(stamps) == 219
    # Within the limit (and for inputs only, which do not use it) nothing is gated.
    gentle = CoefficientSampler(TEST_VEHICLE, SamplerConfig(max_specific_force=2000.0))
    inputs_only = CoefficientSampler(TEST_VEHICLE, SamplerConfig(with_coefficients=False))
    for s in (gentle, inputs_only):
        feed(s, messages)
        assert s.counters['specific_force_limit'] == 0


def _traced_bytes(sampler: CoefficientSampler, messages: list) -> int:
    for kind, msg in messages:
        sampler.add(kind, msg)
    return tracemalloc.get_traced_memory()[0]


def test_memory_is_bounded_under_a_ten_times_burst_with_a_silent_stream():
    # A 10x IMU burst (1 kHz) while odometry has stopped: every sample waits for it. The
    # buffers are bounded by count, so memory stops growing once they are full.
    period = STEP // 10
    burst = [('imu', FLIGHT.message('imu', NS + k * period)) for k in range(3 * MAX_BUFFER)]
    sampler = CoefficientSampler(TEST_VEHICLE, SamplerConfig(max_wait=1e6))
    feed(sampler, stream(5))
    tracemalloc.start()
    try:
        full = _traced_bytes(sampler, burst[:MAX_BUFFER + 500])
        after = _traced_bytes(sampler, burst[MAX_BUFFER + 500:])
    finally:
        tracemalloc.stop()
    assert sampler.counters['overflow'] >= 2 * MAX_BUFFER - 500
    assert after - full < 200_000, (full, after)         # measured: a few kB
    # And it is still serving: odometry and controls back, samples come out again.
    restart = 4 * MAX_BUFFER * period
    assert feed(sampler, stream(30, start=NS + restart))


def test_non_finite_physics_from_finite_extremes_is_dropped_not_emitted():
    # Finite but absurd values (a 1e200 m/s velocity) overflow in the kinematics: counted 'nan'.
    messages = stream(40)
    t = NS + 20 * STEP
    msg = FLIGHT.message('odom', t)
    msg.twist.twist.linear.x = 1e200
    messages[3 * 20 + 1] = ('odom', msg)
    sampler = CoefficientSampler(TEST_VEHICLE)
    samples = feed(sampler, messages)
    assert all(np.all(np.isfinite(s.inputs)) and np.all(np.isfinite(s.coefficients))
               for s in samples)
    assert sum(sampler.counters[k] for k in ('nan', 'alpha_limit', 'beta_limit')) >= 1
    assert samples[-1].stamp == 1.39
    assert math.isfinite(sampler.delay)
