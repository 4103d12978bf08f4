"""The estimator core under malformed and extreme input, and the health monitors it reports with.

The node's path without ROS: :class:`CoefficientSampler` (inputs only) then :class:`Estimator`.
A fuzz of more than 10 000 malformed or absurd messages raises nothing and publishes no NaN
(issue 7 cases 1-5 and the fuzz); :class:`StampMonitor` and :class:`SourceWatch` (cases 5 and 6)
are driven with a fake clock.
"""

import numpy as np

from aero_sysid.estimation.estimator import Estimator
from aero_sysid.health import OK, SourceWatch, STALE, StampMonitor, WARN
from aero_sysid.messages.bagio import BagWriter
from aero_sysid.sampling.sampler import CoefficientSampler, sample_bag, SamplerConfig
from aero_sysid.sampling.samples import Sample

from fault_cases import fuzz_message
from flight_messages import AnalyticFlight, controls, NS, TEST_VEHICLE
from model_factories import fitted_model

FLIGHT = AnalyticFlight()
KINDS = ('imu', 'odom', 'controls')
STEP = 10_000_000
CONFIG = SamplerConfig(with_coefficients=False)


def good_messages(n: int) -> list:
    return [(kind, FLIGHT.message(kind, NS + k * STEP)) for k in range(n) for kind in KINDS]


def extreme_message(kind: str, t_ns: int, rng: np.random.Generator) -> object:
    """A well-formed message at ``t_ns`` with finite but absurd values (up to 1e308)."""
    msg = FLIGHT.message(kind, t_ns)
    exponent = rng.uniform(1, 300) if rng.uniform() < 0.5 else rng.uniform(306, 308.2)
    big = float(rng.choice([-1.0, 1.0]) * 10.0 ** exponent)
    if kind == 'imu':
        setattr(msg.angular_velocity, 'xyz'[rng.integers(3)], big)
    elif kind == 'odom':
        setattr(msg.twist.twist.linear, 'xyz'[rng.integers(3)], big)
    else:
        positions = np.array(msg.position, dtype=float)
        positions[rng.integers(len(positions))] = big
        msg = controls(t_ns, list(msg.name), positions)
    return msg


def test_fuzz_ten_thousand_bad_messages_through_sampler_and_estimator(tmp_path):
    flight = tmp_path / 'flight'
    with BagWriter(flight) as writer:
        for kind, t_ns, msg in FLIGHT.messages({k: 0.01 for k in KINDS}, 3.0):
            writer.write(kind, t_ns, msg)
    x = sample_bag(flight, TEST_VEHICLE, CONFIG).inputs
    estimator = Estimator(fitted_model(CONFIG.inputs, ('CL', 'CD', 'Cm'), x))
    sampler = CoefficientSampler(TEST_VEHICLE, CONFIG)
    rng = np.random.default_rng(77)
    n_bad = 0
    published, withheld, levels = [], 0, set()
    for kind, msg in good_messages(1200):
        batch = [(kind, msg)]
        t_ns = msg.header.stamp.sec * NS + msg.header.stamp.nanosec
        for _ in range(rng.poisson(3.0)):
            defect = rng.uniform()
            if defect < 0.1:     # well-formed, repeating this topic's stamp
                batch.append((kind, FLIGHT.message(kind, t_ns)))
            elif defect < 0.2:   # well-formed, older than this topic's last stamp
                batch.append((kind, FLIGHT.message(kind, t_ns - int(rng.integers(1, 50)) * STEP)))
            else:
                bad_kind = KINDS[rng.integers(3)]
                batch.append((bad_kind, fuzz_message(bad_kind, t_ns, rng)))
            n_bad += 1
        if kind == 'controls' and rng.uniform() < 0.3:
            # Absurd but well-formed, stamped between two good stamps: accepted and aligned.
            for bad_kind in KINDS:
                batch.append((bad_kind, extreme_message(bad_kind, t_ns + STEP // 2, rng)))
                n_bad += 1
        for k, m in batch:
            for sample in sampler.add(k, m):
                estimate = estimator.estimate(sample)
                levels.add(estimate.status()[0])
                if estimate.finite:
                    published.append(estimate)
                else:
                    assert estimate.status()[0] == 2 and not estimate.valid
                    withheld += 1
    assert n_bad >= 10_000
    assert all(np.all(np.isfinite(e.coefficients)) and np.all(np.isfinite(e.jacobian))
               for e in published)
    # The good stream still gets through, the extremes were flagged or withheld.
    assert len(published) > 900, dict(sampler.counters)
    assert withheld > 0 and levels == {0, 1, 2}
    for reason in ('nan', 'malformed', 'bad_stamp', 'duplicate', 'out_of_order',
                   'joint_mismatch', 'missing_control', 'alpha_limit'):
        assert sampler.counters[reason] > 50, (reason, dict(sampler.counters))


def test_non_finite_estimate_is_an_error_status_and_a_finite_one_is_published():
    x = np.array([[0.05, 0.0, 25.0, 0.0, 0.5]] * 10) + 0.01 * np.arange(10)[:, None]
    estimator = Estimator(fitted_model(CONFIG.inputs, ('CL', 'CD', 'Cm'), x))
    overflow = estimator.estimate(Sample(1.0, np.array([0.05, 0.0, 25.0, 1e308, 0.5]), None))
    assert not overflow.finite and overflow.status()[:2] == (2, 'non-finite estimate')
    outside = estimator.estimate(Sample(1.0, np.array([0.05, 0.0, 40.0, 0.0, 0.5]), None))
    assert outside.finite and outside.status()[0] == 1


class FakeClock:
    def __init__(self) -> None:
        self.now = 10.0

    def __call__(self) -> float:
        return self.now


def test_stamp_monitor_reports_rejections_per_topic_like_timestampstatus():
    monitor = StampMonitor()
    monitor.observe('imu', 0.004)
    monitor.observe('imu', 0.012)
    monitor.reject('odom', 'zero_stamp')
    monitor.reject('imu', 'out_of_order', n=3)
    status = monitor.status('estimator')
    assert (status.name, status.level) == ('estimator: stamps', WARN)
    assert status.message == 'rejected stamps: imu out_of_order x3, odom zero_stamp x1'
    assert status.values['imu/earliest delay (s)'] == '0.0040'
    assert status.values['imu/latest delay (s)'] == '0.0120'
    assert status.values['odom/zero_stamp'] == '1'
    # The next interval without rejections is OK, the totals stay.
    again = monitor.status('estimator')
    assert (again.level, again.message, again.values) == (OK, 'ok', {
        'imu/out_of_order': '3', 'odom/zero_stamp': '1'})


def test_source_watch_flags_a_silent_topic_once_and_its_return():
    clock = FakeClock()
    watch = SourceWatch(0.5, clock)
    assert watch.status('estimator').message == 'no input yet'
    watch.seen('imu')
    watch.seen('odom')
    clock.now += 0.3
    watch.seen('imu')
    assert watch.update() == ([], [])
    clock.now += 0.3                      # odom last seen 0.6 s ago, imu 0.3 s ago
    watch.seen('imu')
    assert watch.update() == (['odom'], [])
    assert watch.update() == ([], [])     # reported once
    status = watch.status('estimator')
    assert (status.level, status.message) == (STALE, 'stale: odom silent for 0.6 s')
    watch.seen('odom')
    assert watch.update() == ([], ['odom']) and watch.stale == set()
    assert watch.status('estimator').level == OK
