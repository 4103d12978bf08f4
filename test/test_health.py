"""Health counters, rate-limited warnings and diagnostic summaries, with a fake clock."""

import pytest

from aero_sysid.health import ERROR, Health, OK, Rates, STALE, summarise, WARN


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_one_warning_per_reason_per_period_with_the_running_count():
    clock = FakeClock()
    health = Health(warn_period_s=5.0, clock=clock)
    assert health.count('nan', 'imu at 1.0 s') == 'nan (1 so far): imu at 1.0 s'
    clock.now += 1.0
    assert health.count('nan', 'imu at 2.0 s') is None
    assert health.count('late') == 'late (1 so far)'        # another reason is not held back
    clock.now += 4.0
    assert health.count('nan', 'odom', n=3) == 'nan (5 so far): odom'
    assert health.counts == {'nan': 5, 'late': 1}


def test_new_since_last_report_holds_only_what_grew():
    health = Health(clock=FakeClock())
    health.count('nan')
    health.count('late')
    assert health.new_since_last_report() == {'nan': 1, 'late': 1}
    health.count('nan', n=2)
    assert health.new_since_last_report() == {'nan': 2}
    assert health.new_since_last_report() == {}


def test_rates_over_the_interval_between_updates():
    clock = FakeClock()
    rates = Rates(clock)
    clock.now += 2.0
    assert rates.update({'imu': 200, 'odom': 100}) == {'imu': 100.0, 'odom': 50.0}
    clock.now += 0.5
    assert rates.update({'imu': 250, 'odom': 100}) == {'imu': 100.0, 'odom': 0.0}


@pytest.mark.parametrize('age, new_faults, level, message', [
    (None, {}, STALE, 'no input yet'),
    (3.0, {}, STALE, 'no input for 3.0 s'),
    (0.1, {'nan': 2}, WARN, 'faults: nan x2'),
    (0.1, {}, OK, 'ok'),
])
def test_input_status_levels(age, new_faults, level, message):
    [status] = summarise('sampler', counters={'nan': 7}, new_faults=new_faults,
                         rates={'imu': 99.96}, input_age_s=age, stale_after_s=1.0)
    assert (status.name, status.level, status.message) == ('sampler: input', level, message)
    assert status.values == {'rate/imu (Hz)': '100.0', 'faults/nan': '7'}


def test_model_status_is_an_error_until_a_model_is_loaded():
    common = dict(counters={}, new_faults={}, rates={}, input_age_s=0.0, stale_after_s=1.0,
                  needs_model=True)
    assert summarise('estimator', **common)[1].level == ERROR
    loaded = summarise('estimator', model_version=4, **common)[1]
    assert (loaded.level, loaded.message, loaded.values) == (OK, 'version 4', {'version': '4'})
