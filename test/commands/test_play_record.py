"""``aero-sysid play`` and ``aero-sysid record`` between two processes, on both storages.

A bag made here (imu, odom, controls from the analytic flight) is played by one process and
recorded by another; the recording must hold the same messages, byte for byte in CDR.
"""

from pathlib import Path

import pytest

from aero_sysid.messages.bagio import BagWriter, read_messages, TYPESTORE

from flight_messages import AnalyticFlight
from ros_helpers import BIN, interrupt, start, wait_for

pytestmark = pytest.mark.ros

PERIODS = {'imu': 0.01, 'odom': 0.02, 'controls': 0.02}
DURATION = 1.0   # s of bag time
CLI = str(BIN / 'aero-sysid')


def _make_bag(path: Path, storage: str) -> Path:
    with BagWriter(path, storage) as writer:
        for kind, t_ns, msg in AnalyticFlight().messages(PERIODS, DURATION):
            writer.write(kind, t_ns, msg)
    return path


def _cdr(msg: object) -> bytes:
    return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


def _play_and_record(tmp_path: Path, bag: Path, storage: str, play_args: list[str],
                     topics: list[str]) -> list[tuple[str, int, object]]:
    out = tmp_path / f'recorded_{storage}'
    recorder = start([CLI, 'record', *topics, '--out', out, '--storage', storage])
    try:
        player = start([CLI, 'play', bag, '--wait-for-subscribers', '--delay', '0.5',
                        *play_args])
        assert player.wait(timeout=30) == 0, player.stderr.read()
    finally:
        code, _, err = interrupt(recorder)
    assert code == 0, err
    assert 'wrote' in err
    return list(read_messages(out))


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_recorded_bag_has_the_played_messages(tmp_path, storage):
    bag = _make_bag(tmp_path / 'flight', storage)
    recorded = _play_and_record(tmp_path, bag, storage, [], list(PERIODS))
    played = list(read_messages(bag))
    for kind in PERIODS:
        want = [_cdr(m) for t, _, m in played if t == kind]
        got = [_cdr(m) for t, _, m in recorded if t == '/' + kind]
        assert len(got) == len(want) == round(DURATION / PERIODS[kind])
        assert got == want


def test_rate_scales_the_timing(tmp_path):
    bag = _make_bag(tmp_path / 'flight', 'mcap')
    recorded = _play_and_record(tmp_path, bag, 'mcap', ['--rate', '4', '--topics', 'imu'],
                                ['imu'])
    stamps = [t for _, t, _ in recorded]
    span = (stamps[-1] - stamps[0]) * 1e-9          # reception times, system clock
    assert len(stamps) == 100
    assert 0.7 * 0.99 / 4 < span < 1.5 * 0.99 / 4


def test_clock_publishes_bag_time(tmp_path):
    bag = _make_bag(tmp_path / 'flight', 'mcap')
    recorded = _play_and_record(tmp_path, bag, 'mcap', ['--clock', '200', '--topics', 'imu'],
                                ['imu', '/clock'])
    clock = [m.clock.sec + m.clock.nanosec * 1e-9 for t, _, m in recorded if t == '/clock']
    imu = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
           for t, _, m in recorded if t == '/imu']
    assert len(imu) == 100
    assert len(clock) >= 100                         # one per message, ticks in between
    assert clock == sorted(clock)
    assert clock[0] == pytest.approx(imu[0]) and clock[-1] == pytest.approx(imu[-1])


def test_loop_restarts_the_bag(tmp_path):
    bag = _make_bag(tmp_path / 'flight', 'mcap')
    out = tmp_path / 'looped'
    recorder = start([CLI, 'record', 'imu', '--out', out])
    player = start([CLI, 'play', bag, '--topics', 'imu', '--loop', '--rate', '5',
                    '--wait-for-subscribers'])
    try:
        assert wait_for(lambda: player.poll() is not None, 3.0) is False
    finally:
        code, _, err = interrupt(player)
        assert code == 0, err
        code, _, err = interrupt(recorder)
        assert code == 0, err
    stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, _, m in read_messages(out)]
    backwards = sum(1 for a, b in zip(stamps, stamps[1:]) if b < a)
    assert backwards >= 1 and len(stamps) > 100


def test_bad_arguments_exit_with_one_line(tmp_path):
    import subprocess
    bag = _make_bag(tmp_path / 'flight', 'mcap')
    for args, expected in ((['play', bag, '--rate', '0'], '--rate must be positive'),
                           (['play', bag, '--topics', 'nope'], 'not in the bag: /nope'),
                           (['play', tmp_path / 'missing'], 'no such bag'),
                           (['record', 'imu', '--out', bag], 'output exists')):
        result = subprocess.run([CLI, *map(str, args)], capture_output=True, text=True,
                                timeout=20)
        assert result.returncode == 2
        assert expected in result.stderr and len(result.stderr.strip().splitlines()) == 1
