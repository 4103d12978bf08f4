"""Simulator bags: kinematics vs truth; rosbags/rclpy on both storages; reproducible content."""

import copy
import importlib
import json

import numpy as np
import pytest

from aero_sysid import cli
from aero_sysid.commands.make_bags import bag_differences, BAG_RTOL, sha256
from aero_sysid.messages.arrays import decode
from aero_sysid.messages.bagio import bag_topics, open_bag, read_messages, TYPESTORE
from aero_sysid.sampling.atmosphere import isa_density
from aero_sysid.sim.aerodynamics import COEFFICIENT_NAMES, INPUT_NAMES
from aero_sysid.sim.bag_export import START_TIME_NS, write_bag
from aero_sysid.sim.flight import simulate
from aero_sysid.sim.scenarios import SCENARIOS

INTERFACE_TOPICS = {'imu': 'sensor_msgs/msg/Imu', 'odom': 'nav_msgs/msg/Odometry',
                    'controls': 'sensor_msgs/msg/JointState',
                    'thrust': 'geometry_msgs/msg/WrenchStamped'}
TRUTH_TOPICS = {t: 'std_msgs/msg/Float64MultiArray'
                for t in ('truth/coefficients', 'truth/derivatives', 'truth/inputs')}
FLU = np.array([1.0, -1.0, -1.0])   # base_link FLU ↔ aerospace FRD


@pytest.fixture(scope='module')
def manifest(bags):
    return json.loads((bags / 'MANIFEST.json').read_text())


def _kinematic_coefficients(path, vehicle):
    """CL, CD, Cm by plain rigid-body kinematics from imu, odom and thrust, and the truth."""
    imu, odom, thrust, truth = [], [], [], []
    for topic, t, m in read_messages(path, ('imu', 'odom', 'thrust', 'truth/coefficients')):
        if topic == 'imu':
            w, f = m.angular_velocity, m.linear_acceleration
            imu.append([t, w.x, w.y, w.z, f.x, f.y, f.z])
        elif topic == 'odom':
            v = m.twist.twist.linear
            odom.append([t, m.pose.pose.position.z, v.x, v.y, v.z])
        elif topic == 'thrust':
            thrust.append([t, m.wrench.force.x, m.wrench.torque.y])
        else:
            a = decode(m)
            truth.append([a.get('CL'), a.get('CD'), a.get('Cm')])
    imu, odom, thrust, truth = map(np.array, (imu, odom, thrust, truth))
    t = (imu[:, 0] - imu[0, 0]) * 1e-9
    p, q, r = (imu[:, 1:4] * FLU).T
    force = vehicle.mass * imu[:, 4:7] * FLU           # m × specific force, body FRD
    # Odometry and thrust come at 50 Hz on other stamps: interpolate them to the IMU stamps.
    t_odom = (odom[:, 0] - imu[0, 0]) * 1e-9
    u, v, w = (np.interp(t, t_odom, odom[:, 2 + j]) * FLU[j] for j in range(3))
    altitude = np.interp(t, t_odom, odom[:, 1])
    t_thrust = (thrust[:, 0] - imu[0, 0]) * 1e-9
    thrust_x = np.interp(t, t_thrust, thrust[:, 1])
    thrust_my = -np.interp(t, t_thrust, thrust[:, 2])   # FLU y → FRD y
    alpha = np.arctan2(w, u)
    qbar_s = 0.5 * isa_density(altitude) * (u * u + v * v + w * w) * vehicle.wing_area
    cx, cz = (force[:, 0] - thrust_x) / qbar_s, force[:, 2] / qbar_s
    cl = cx * np.sin(alpha) - cz * np.cos(alpha)
    cd = -cx * np.cos(alpha) - cz * np.sin(alpha)
    q_dot = np.gradient(q, t)
    pitching = (vehicle.iyy * q_dot + (vehicle.ixx - vehicle.izz) * p * r
                + vehicle.ixz * (p * p - r * r) - thrust_my)
    cm = pitching / (qbar_s * vehicle.chord)
    return np.stack([cl, cd, cm], -1), truth


@pytest.mark.parametrize('name', ['baseline_clean', 'validation_clean'])
def test_noise_free_bag_kinematics_match_the_truth(bags, vehicle, name):
    measured, truth = _kinematic_coefficients(bags / name, vehicle)
    assert measured.shape == truth.shape and len(truth) > 2000
    assert np.max(np.abs(measured - truth), axis=0) == pytest.approx(0.0, abs=1e-3)


def test_accelerometer_reads_one_g_up_base_link_z_in_trim(bags):
    first = next(m for _, _, m in read_messages(bags / 'baseline_clean', ('imu',)))
    f = first.linear_acceleration
    assert 9.7 < f.z < 9.81 and 0.0 < f.x < 1.0 and f.y == 0.0   # nose up by alpha: x > 0


def _rclpy_class(msgtype):
    package, _, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.msg'), name)


def _check_readable(path, expected_topics, rclpy_every=20):
    """Every message deserialises with rosbags; every n-th also with rclpy, to the same values."""
    from rclpy.serialization import deserialize_message
    assert bag_topics(path) == expected_topics
    counts = dict.fromkeys(expected_topics, 0)
    with open_bag(path) as reader:
        for conn, log_time, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            if hasattr(msg, 'header'):
                stamp = msg.header.stamp
                assert log_time == stamp.sec * 10 ** 9 + stamp.nanosec
            if counts[conn.topic] % rclpy_every == 0:
                ros = deserialize_message(bytes(raw), _rclpy_class(conn.msgtype))
                if conn.msgtype == 'sensor_msgs/msg/Imu':
                    assert ros.angular_velocity.y == msg.angular_velocity.y
                    assert ros.orientation_covariance[0] == -1.0
                elif conn.msgtype == 'std_msgs/msg/Float64MultiArray':
                    np.testing.assert_array_equal(np.array(ros.data), msg.data)
                elif conn.msgtype == 'sensor_msgs/msg/JointState':
                    assert list(ros.name) == ['elevator', 'aileron', 'rudder', 'throttle']
            counts[conn.topic] += 1
    return counts


@pytest.mark.parametrize('name', sorted(SCENARIOS))
def test_every_shipped_bag_opens_with_rosbags_and_rclpy(bags, name):
    expected = {**INTERFACE_TOPICS, **TRUTH_TOPICS}
    if SCENARIOS[name].turbulence != 'none':
        expected['air_velocity'] = 'geometry_msgs/msg/Vector3Stamped'
    counts = _check_readable(bags / name, expected)
    assert counts['truth/derivatives'] == counts['imu']
    assert abs(counts['imu'] - 2 * counts['odom']) <= 1


@pytest.fixture(scope='module')
def short_flight(vehicle):
    return simulate(vehicle, ['doublet:pulse=0.2,delay=0.1,settle=0.5'], noise='realistic',
                    turbulence='light', seed=4)


@pytest.mark.parametrize('storage,compression', [('sqlite3', 'none'), ('mcap', 'none'),
                                                 ('mcap', 'zstd')])
def test_both_storages_hold_the_same_messages(tmp_path, short_flight, storage, compression):
    path = write_bag(short_flight, tmp_path / 'flight', storage=storage, compression=compression)
    expected = {**INTERFACE_TOPICS, **TRUTH_TOPICS,
                'air_velocity': 'geometry_msgs/msg/Vector3Stamped'}
    _check_readable(path, expected, rclpy_every=1)
    reference = write_bag(short_flight, tmp_path / 'reference', storage='mcap')
    with open_bag(path) as a, open_bag(reference) as b:
        assert ([(c.topic, t, bytes(raw)) for c, t, raw in a.messages()]
                == [(c.topic, t, bytes(raw)) for c, t, raw in b.messages()])


def test_stamps_are_multi_rate_and_truth_is_labelled(tmp_path, short_flight):
    path = write_bag(short_flight, tmp_path / 'flight')
    stamps: dict[str, list[int]] = {}
    labelled = {}
    for topic, t, msg in read_messages(path):
        stamps.setdefault(topic, []).append(t - START_TIME_NS)
        if topic.startswith('truth/'):
            labelled[topic] = decode(msg)
    ms = 1_000_000
    for topic, (period, phase) in {'imu': (10, 0), 'odom': (20, 5), 'air_velocity': (20, 5),
                                   'controls': (20, 10), 'thrust': (20, 15)}.items():
        s = np.array(stamps[topic])
        assert s[0] == phase * ms and np.all(np.diff(s) == period * ms), topic
    for topic in TRUTH_TOPICS:
        assert stamps[topic] == stamps['imu']
    assert labelled['truth/coefficients'].rows == COEFFICIENT_NAMES
    assert labelled['truth/inputs'].rows == INPUT_NAMES
    assert labelled['truth/derivatives'].rows == COEFFICIENT_NAMES
    assert labelled['truth/derivatives'].cols == INPUT_NAMES


def test_simulate_command_writes_a_bag_and_refuses_bad_input(tmp_path, vehicle_file, capsys):
    out = tmp_path / 'sim'
    base = ['simulate', '--vehicle', str(vehicle_file), '--manoeuvre', 'doublet', '3211',
            '--noise', '0.5', '--turbulence', 'light', '--seed', '3', '--duration', '2',
            '--storage', 'sqlite3', '--out', str(out)]
    assert cli.main(base) == 0
    assert 'air_velocity' in bag_topics(out)
    assert cli.main(base) == 2
    assert 'output exists' in capsys.readouterr().err
    assert cli.main(base + ['--overwrite']) == 0
    assert cli.main(base[:-1] + [str(tmp_path / 'x'), '--noise', 'loud']) == 2
    assert "--noise 'loud'" in capsys.readouterr().err


def test_shipped_bag_files_match_the_manifest(bags, manifest):
    assert set(manifest['bags']) == set(SCENARIOS)
    for name, entry in manifest['bags'].items():
        assert sorted(entry['files']) == sorted(f.name for f in (bags / name).iterdir())
        for file, digest in entry['files'].items():
            assert sha256(bags / name / file) == digest, f'{name}/{file}'   # the same bytes
    total = sum(f.stat().st_size for f in bags.rglob('*') if f.is_file())
    # 9.5 MB of longitudinal and stall flights plus 7.5 MB of the six lateral-directional ones
    # (153 s, the 6-DOF identification data); 18 MB keeps a check on any further growth.
    assert total <= 18_000_000


def test_make_bags_regenerates_every_shipped_bag_s_decoded_content(tmp_path, bags, manifest,
                                                                   vehicle_file):
    # The bytes are the CPU's (numpy/libm kernels differ in the last bit); the decoded content
    # is every machine's: topics, counts, stamps and labels exactly, floats within BAG_RTOL
    # (1e-9) of each field's scale (measured 8.3e-15 under the three kernel settings).
    assert cli.main(['make-bags', '--out', str(tmp_path), '--vehicle', str(vehicle_file),
                     '--compare', str(bags)]) == 0
    fresh = json.loads((tmp_path / 'MANIFEST.json').read_text())
    assert fresh['vehicle'] == manifest['vehicle']
    for name, entry in manifest['bags'].items():
        mine = fresh['bags'][name]
        assert (mine['description'], mine['duration_s']) == (entry['description'],
                                                             entry['duration_s'])
        assert sorted(mine['files']) == sorted(entry['files'])


def test_bag_differences_names_a_changed_field(tmp_path, short_flight):
    reference = write_bag(short_flight, tmp_path / 'reference')
    assert bag_differences(reference, reference) == []
    flight = copy.deepcopy(short_flight)               # the fixture is shared: change a copy
    imu = flight.streams['imu'].data
    key = next(iter(imu))
    imu[key] = imu[key] * (1 + 100 * BAG_RTOL)         # 100x the tolerance on one field
    changed = write_bag(flight, tmp_path / 'changed')
    assert any(line.startswith('imu ') for line in bag_differences(changed, reference))
