"""Bad messages and samples: every rejection reason counted, nothing raised, sampling goes on."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.sampling import CoefficientSampler, SamplerConfig
from flight_messages import AnalyticFlight, controls, imu, NS, odom, TEST_VEHICLE

STEP = 10_000_000  # 100 Hz, every stream stamped together
FLIGHT = AnalyticFlight()
KINDS = ('imu', 'odom', 'controls')


def stream(n: int, faults=None, start: int = NS):
    """Good (kind, msg) triples at n stamps; ``faults[(k, kind)]`` replaces or adds messages."""
    faults = faults or {}
    out = []
    for k in range(n):
        t_ns = start + k * STEP
        for kind in KINDS:
            if (k, kind) in faults:
                out += [(kind, m) for m in faults[(k, kind)](t_ns)]
            else:
                out.append((kind, FLIGHT.message(kind, t_ns)))
    return out


def run(messages, config=SamplerConfig(differentiator='centred')):
    sampler = CoefficientSampler(TEST_VEHICLE, config)
    samples = []
    for kind, msg in messages:
        samples += sampler.add(kind, msg)
    return samples + sampler.flush(), sampler


def good(kind):
    return lambda t_ns: [FLIGHT.message(kind, t_ns)]


def nan_imu(t_ns):
    return [imu(t_ns, [0.0, 0.0, 0.0], [0.0, math.nan, 9.8])]


def with_stamp(kind, sec, nanosec):
    def make(t_ns):
        msg = FLIGHT.message(kind, t_ns)
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        return [msg]
    return make


def odom_velocity(velocity_flu, orientation=(0.0, 0.0, 0.0, 1.0)):
    return lambda t_ns: [odom(t_ns, velocity_flu, 150.0, orientation)]


# reason -> (faults injected at sample 30 (and 31), expected count, config overrides)
CASES = {
    'nan': ({(30, 'imu'): nan_imu,
             (31, 'odom'): odom_velocity([math.inf, 0.0, 0.0])}, 2, {}),
    'zero_stamp': ({(30, 'imu'): with_stamp('imu', 0, 0)}, 1, {}),
    'bad_stamp': ({(30, 'odom'): with_stamp('odom', 5, 2_000_000_000)}, 1, {}),
    'out_of_order': ({(30, 'odom'): lambda t: [FLIGHT.message('odom', t),
                                               FLIGHT.message('odom', t - 5 * STEP)]}, 1, {}),
    'duplicate': ({(30, 'controls'): lambda t: [FLIGHT.message('controls', t)] * 2}, 1, {}),
    'future': ({(30, 'imu'): lambda t: [FLIGHT.message('imu', t + 6 * NS),
                                        FLIGHT.message('imu', t)]}, 1, {}),
    'joint_mismatch': ({(30, 'controls'): lambda t: [
        controls(t, ['elevator', 'throttle'], [0.1])]}, 1, {}),
    'missing_control': ({(30, 'controls'): lambda t: [
        controls(t, ['aileron', 'throttle'], [0.1, 0.5])]}, 1, {}),
    'zero_quaternion': ({(30, 'odom'): odom_velocity([24.0, 0.0, -2.0], (0, 0, 0, 0))}, 1, {}),
    'low_airspeed': ({(30, 'odom'): odom_velocity([3.0, 0.0, 0.0])}, 1, {}),
    'alpha_limit': ({(30, 'odom'): odom_velocity([10.0, 0.0, -15.0])}, 1, {}),
    'beta_limit': ({(30, 'odom'): odom_velocity([20.0, 15.0, 0.0])}, 1, {}),
    'low_dynamic_pressure': ({(30, 'odom'): odom_velocity([10.0, 0.0, 0.0])}, 1,
                             {'min_dynamic_pressure': 100.0}),
    'malformed': ({(30, 'imu'): lambda t: [SimpleNamespace(header=None)],
                   (31, 'odom'): lambda t: [SimpleNamespace()]}, 2, {}),
    'stale': ({(k, 'odom'): lambda t: [] for k in range(30, 50)}, 20, {}),
}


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


GARBAGE = [math.nan, math.inf, -math.inf, None, 'x', 1e308, -1e308, 1e200, 2 ** 70, -3, [],
           [1.0, 2.0], object(), True, 0, -0.0]


def fuzz_message(kind, t_ns, rng):
    """A message of ``kind`` near ``t_ns`` with at least one defect (garbage or bad stamp)."""
    def g():
        return GARBAGE[rng.integers(len(GARBAGE))]

    def num():
        return g() if rng.uniform() < 0.3 else float(rng.normal(0, 50))

    def vec():
        return SimpleNamespace(x=num(), y=num(), z=num()) if rng.uniform() > 0.05 else g()

    sec = int(t_ns // NS) + int(rng.integers(-3, 8)) if rng.uniform() < 0.8 else g()
    nsec = int(rng.integers(0, NS)) if rng.uniform() < 0.9 else int(rng.integers(-NS, 3 * NS))
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nsec))
    if kind == 'imu':
        msg = SimpleNamespace(header=header, angular_velocity=vec(), linear_acceleration=vec())
    elif kind == 'odom':
        pose = SimpleNamespace(position=SimpleNamespace(z=num()),
                               orientation=SimpleNamespace(x=num(), y=num(), z=num(), w=num()))
        msg = SimpleNamespace(header=header, pose=SimpleNamespace(pose=pose),
                              twist=SimpleNamespace(twist=SimpleNamespace(linear=vec())))
    else:
        names = list(rng.choice(['elevator', 'throttle', 'aileron', 'flap', '', 'elevator'],
                                size=rng.integers(0, 5)))
        positions = [num() for _ in range(len(names) + int(rng.integers(-1, 2)))]
        msg = SimpleNamespace(header=header, name=names if rng.uniform() > 0.05 else g(),
                              position=positions if rng.uniform() > 0.05 else g())
    # Guarantee a defect: corrupt one used field outright.
    if kind == 'controls':
        msg.position = [math.nan] * len(msg.name) if isinstance(msg.name, list) else None
    elif kind == 'imu' and isinstance(msg.linear_acceleration, SimpleNamespace):
        msg.linear_acceleration.x = math.nan
    elif kind == 'odom':
        msg.pose.pose.orientation.w = math.nan
    return msg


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
