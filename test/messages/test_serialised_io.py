"""Serialised messages in and out: CDR field reading, batch sampling and the fast replay path.

The truth for every byte-level reader and writer here is rosbags' own CDR (de)serialiser; the
truth for the batch paths is the one-message-at-a-time path they must reproduce exactly.
"""

from pathlib import Path
import subprocess

import numpy as np
import pytest

from aero_sysid.errors import InvalidMessage
from aero_sysid.estimation.estimator import Estimator
from aero_sysid.identification.checkpoint import load_model, save_model
from aero_sysid.messages import cdr
from aero_sysid.messages.arrays import (
    ArraySerialiser,
    decode,
    encode,
    LabelledArray,
    rosbags_types,
)
from aero_sysid.messages.bagio import read_messages, TYPESTORE
from aero_sysid.messages.records import KINDS as KINDS_ALL
from aero_sysid.messages.records import (
    MESSAGE_TYPES,
    parse,
    parse_serialised,
    parse_serialised_many,
)
from aero_sysid.parameters import (
    load_vehicle,
    node_values,
    sampler_config_from,
    SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.sampler import CoefficientSampler, sample_bag, SamplerConfig

from fault_cases import CASES, fuzz_message, KINDS, stream
from flight_messages import header, TEST_VEHICLE
from model_factories import fitted_model
from ros_helpers import BIN, REPO

PARAMS = REPO / 'config' / 'rpv.yaml'
T = TYPESTORE.types
FLIGHT_KINDS = ('imu', 'odom', 'controls', 'thrust')   # the shipped bags' state topics
FRAMES = ['', 'base_link', 'é', 'x' * 9, 'odom_frame']


def _vector(rng: np.random.Generator) -> object:
    return T['geometry_msgs/msg/Vector3'](*rng.normal(size=3))


def _message(kind: str, rng: np.random.Generator) -> object:
    """A random, fully populated message of ``kind`` with a random frame_id."""
    hdr = header(int(rng.integers(1, 2**31)) * 10**9 + int(rng.integers(0, 10**9)))
    hdr.frame_id = FRAMES[rng.integers(len(FRAMES))]
    if kind == 'imu':
        return T['sensor_msgs/msg/Imu'](
            hdr, T['geometry_msgs/msg/Quaternion'](*rng.normal(size=4)), rng.normal(size=9),
            _vector(rng), rng.normal(size=9), _vector(rng), rng.normal(size=9))
    if kind == 'odom':
        pose = T['geometry_msgs/msg/Pose'](T['geometry_msgs/msg/Point'](*rng.normal(size=3)),
                                           T['geometry_msgs/msg/Quaternion'](*rng.normal(size=4)))
        twist = T['geometry_msgs/msg/Twist'](_vector(rng), _vector(rng))
        return T['nav_msgs/msg/Odometry'](
            hdr, FRAMES[rng.integers(len(FRAMES))],
            T['geometry_msgs/msg/PoseWithCovariance'](pose, rng.normal(size=36)),
            T['geometry_msgs/msg/TwistWithCovariance'](twist, rng.normal(size=36)))
    if kind == 'controls':
        n = int(rng.integers(0, 5))
        names = [str(rng.choice(['elevator', 'throttle', 'aileron', 'flap'])) for _ in range(n)]
        return T['sensor_msgs/msg/JointState'](hdr, names, rng.normal(size=n),
                                               rng.normal(size=int(rng.integers(0, 3))),
                                               rng.normal(size=int(rng.integers(0, 3))))
    if kind == 'air_velocity':
        return T['geometry_msgs/msg/Vector3Stamped'](hdr, _vector(rng))
    return T['geometry_msgs/msg/WrenchStamped'](
        hdr, T['geometry_msgs/msg/Wrench'](_vector(rng), _vector(rng)))


def _expected_fields(kind: str, msg: object) -> tuple:
    stamp = msg.header.stamp
    if kind == 'controls':
        return stamp.sec, stamp.nanosec, (list(msg.name), tuple(msg.position))
    numbers = []
    for path in cdr.FIELDS[MESSAGE_TYPES[kind]]:
        value = msg
        for part in path.split('.'):
            value = getattr(value, part)
        numbers.append(value)
    return stamp.sec, stamp.nanosec, tuple(numbers)


@pytest.mark.parametrize('little_endian', [True, False])
@pytest.mark.parametrize('kind', FLIGHT_KINDS + ('air_velocity',))
def test_fields_read_from_cdr_bytes_are_those_rosbags_deserialises(kind, little_endian):
    rng = np.random.default_rng(len(kind) + little_endian)
    for _ in range(50):
        msg = _message(kind, rng)
        data = bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__, little_endian=little_endian))
        assert cdr.read_fields(msg.__msgtype__, data) == _expected_fields(kind, msg)


@pytest.mark.parametrize('kind', FLIGHT_KINDS)
def test_a_short_or_foreign_buffer_is_malformed(kind):
    msg = _message(kind, np.random.default_rng(3))
    data = bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
    for bad in (data[:len(data) // 2], data[:3], b'\x07\x07' + data[2:], b''):
        with pytest.raises(InvalidMessage, match='malformed'):
            parse_serialised(kind, bad, ('elevator',))


def test_records_from_bytes_equal_records_from_messages():
    """Every state message of a shipped bag, and its rejections, either way."""
    rng = np.random.default_rng(11)
    names = ('elevator', 'throttle')
    cases = [(t, msg) for t, _, msg in read_messages(REPO / 'bags' / 'validation_noisy',
                                                      topics=FLIGHT_KINDS)]
    cases += [(k, _message(k, rng)) for k in FLIGHT_KINDS for _ in range(30)]
    for kind, msg in cases:
        data = bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))
        try:
            expected = parse(kind, msg, names)
        except InvalidMessage as exc:
            with pytest.raises(InvalidMessage) as caught:
                parse_serialised(kind, data, names)
            assert (caught.value.reason, caught.value.detail) == (exc.reason, exc.detail)
            continue
        record = parse_serialised(kind, data, names)
        assert record.stamp_ns == expected.stamp_ns
        assert np.array_equal(record.values, expected.values)


def test_diagnostic_status_bytes_are_rosbags_own():
    status = T['diagnostic_msgs/msg/DiagnosticStatus']
    key_value = T['diagnostic_msgs/msg/KeyValue']
    for level, message, values in ((0, 'ok', {'stamp': '1.5', 'valid': 'true'}),
                                   (2, 'non-finite estimate', {}), (1, 'é', {'a': '', 'bc': 'd'})):
        msg = status(level=level, name='estimate', message=message, hardware_id='estimator',
                     values=[key_value(key=k, value=v) for k, v in values.items()])
        assert cdr.diagnostic_status(level, 'estimate', message, 'estimator', values) == \
            bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))


@pytest.mark.parametrize('cols', [None, ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')])
def test_array_serialiser_writes_the_bytes_of_the_encoded_message(cols):
    types = rosbags_types(TYPESTORE)
    rows = ('CL', 'CD', 'Cm')

    def serialise(msg: object) -> bytes:
        return bytes(TYPESTORE.serialize_cdr(msg, 'std_msgs/msg/Float64MultiArray'))

    serialiser = ArraySerialiser(rows, cols, types, serialise)
    rng = np.random.default_rng(5)
    for _ in range(5):
        values = rng.normal(size=serialiser.shape)
        array = LabelledArray(values, rows, cols)
        data = serialiser(values)
        assert data == serialise(encode(array, types))
        back = decode(TYPESTORE.deserialize_cdr(data, 'std_msgs/msg/Float64MultiArray'))
        assert np.array_equal(back.values, values) and back.cols == cols
    with pytest.raises(ValueError, match='shape'):
        serialiser(np.zeros(7))
    with pytest.raises(ValueError, match='little-endian'):
        ArraySerialiser(rows, cols, types, lambda m: bytes(TYPESTORE.serialize_cdr(
            m, 'std_msgs/msg/Float64MultiArray', little_endian=False)))


def _one_by_one(sampler: CoefficientSampler, messages, serialised: bool) -> list:
    add = sampler.add_serialised if serialised else sampler.add
    out = []
    for kind, msg in messages:
        out += add(kind, msg)
    return out


def _same_samples(a: list, b: list) -> None:
    assert [s.stamp for s in a] == [s.stamp for s in b]
    for x, y in zip(a, b):
        assert np.array_equal(x.inputs, y.inputs)
        assert (x.coefficients is None) == (y.coefficients is None)
        if x.coefficients is not None:
            assert np.array_equal(x.coefficients, y.coefficients)


@pytest.mark.parametrize('bag', ['baseline_turbulent', 'stall_noisy'])
@pytest.mark.parametrize('config', [
    SamplerConfig(with_coefficients=False),
    SamplerConfig(differentiator='centred', interpolation='cubic'),
    SamplerConfig(inputs=('alpha', 'alpha_dot_hat', 'q_hat', 'airspeed', 'elevator'),
                  with_coefficients=False, max_alpha=0.2)], ids=['estimator', 'centred', 'adot'])
def test_add_many_gives_the_samples_and_counters_of_adding_one_by_one(bag, config):
    messages = [(t, bytes(d)) for t, _, d in read_messages(REPO / 'bags' / bag,
                                                           topics=KINDS_ALL, serialised=True)]
    vehicle = load_vehicle(PARAMS)
    single, batch = CoefficientSampler(vehicle, config), CoefficientSampler(vehicle, config)
    expected = _one_by_one(single, messages, serialised=True)
    got = []
    for start in range(0, len(messages), 1000):    # chunks, as the replay feeds it
        got += batch.add_many(messages[start:start + 1000], serialised=True)
    assert len(expected) > 1000
    _same_samples(got, expected)
    assert dict(batch.counters) == dict(single.counters)
    _same_samples(batch.flush(), single.flush())


def test_add_many_reproduces_every_fault_path():
    """Each rejection case, a clock jump back and a fuzz of malformed messages, in one batch."""
    rng = np.random.default_rng(8)
    messages = []
    for faults, _, _ in CASES.values():
        messages += stream(60, faults, start=len(messages) * 10**9 + 10**9)
    messages += stream(60, start=10**9)                          # the clock jumps back
    for kind, msg in stream(400, start=10**12):
        messages.append((kind, msg))
        t_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        for _ in range(rng.poisson(3)):
            bad = KINDS[rng.integers(3)]
            messages.append((bad, fuzz_message(bad, t_ns, rng)))
    config = SamplerConfig(differentiator='centred')
    single, batch = CoefficientSampler(TEST_VEHICLE, config), CoefficientSampler(TEST_VEHICLE,
                                                                                  config)
    _same_samples(batch.add_many(messages), _one_by_one(single, messages, serialised=False))
    assert dict(batch.counters) == dict(single.counters)
    assert batch.counters['time_jump'] >= 1 and batch.counters['malformed'] > 100


def test_replay_publishes_what_the_per_message_path_computes(tmp_path: Path):
    """The replay's bag against the sampler and estimator fed one message at a time."""
    bag, model_file = REPO / 'bags' / 'validation_turbulent', tmp_path / 'model.pt'
    values = node_values(PARAMS, 'estimator', VEHICLE_SPECS + SAMPLER_SPECS)
    config = sampler_config_from(values, with_coefficients=False)
    samples = sample_bag(bag, vehicle_from(values), config)
    # A model whose envelope leaves out the fastest tenth of the flight: some invalid estimates.
    inside = samples.inputs[:, 2] < np.quantile(samples.inputs[:, 2], 0.9)
    save_model(fitted_model(config.inputs, config.coefficients, samples.inputs[inside]),
               model_file)
    out = tmp_path / 'replayed'
    result = subprocess.run([str(BIN / 'aero-sysid'), 'replay', str(bag), '--vehicle',
                             str(PARAMS), '--model', str(model_file), '--out', str(out)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr

    sampler = CoefficientSampler(vehicle_from(values), config)
    estimator = Estimator(load_model(model_file, input_names=config.inputs), config.inputs)
    expected = [estimator.estimate(s) for s in _one_by_one(   # air_velocity too: turbulence
        sampler, [(t, m) for t, _, m in read_messages(bag, topics=KINDS_ALL)], False)]
    imu_stamps = {t_ns for _, t_ns, _ in read_messages(bag, topics=['imu'])}
    written: dict[str, list] = {'coefficients': [], 'derivatives': [], 'coefficients_std': [],
                                'derivatives_std': [], 'estimate_status': []}
    for topic, t_ns, msg in read_messages(out):
        written[topic].append((t_ns, msg))
    assert len(written['estimate_status']) == len(expected) > 2000
    invalid = 0
    for e, (t_ns, status), (_, c), (_, d) in zip(expected, written['estimate_status'],
                                                 written['coefficients'], written['derivatives']):
        assert t_ns == e.stamp_ns and t_ns in imu_stamps   # exactly the IMU stamp
        level, message, kv = e.status()
        assert (status.level, status.message) == (level, message)
        assert {v.key: v.value for v in status.values} == kv
        np.testing.assert_allclose(decode(c).values, e.coefficients, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(decode(d).values, e.jacobian, rtol=1e-12, atol=1e-12)
        invalid += not e.valid
    assert 0 < invalid < len(expected) // 2


def _faulty_buffers(kind: str, rng: np.random.Generator) -> list[bytes]:
    """Good, bad and odd serialised messages of ``kind``, shuffled."""
    out = []
    for k in range(300):
        msg = _message(kind, rng)
        fault = k % 10
        if fault == 1:
            msg.header.stamp.sec, msg.header.stamp.nanosec = 0, 0
        elif fault == 2:
            msg.header.stamp.nanosec = 1_500_000_000
        elif fault == 3:
            msg.header.stamp.sec = -4
        elif fault == 4:
            bad = [np.nan, np.inf, -np.inf][k % 3]
            if kind == 'controls':
                msg.position = np.full(len(msg.name), bad)
            else:
                target = {'imu': lambda: msg.angular_velocity,
                          'odom': lambda: msg.pose.pose.position,
                          'air_velocity': lambda: msg.vector,
                          'thrust': lambda: msg.wrench.torque}[kind]()
                target.z = bad
        elif fault == 5 and kind == 'odom':
            q = msg.pose.pose.orientation
            q.x = q.y = q.z = 0.0
            q.w = [0.0, 1e-6, 1.5e-6, 2.5e-6][k // 10 % 4]   # at and near the zero-norm limit
        data = bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__, little_endian=fault != 6))
        if fault == 7:
            data = data[:int(rng.integers(0, len(data)))]             # truncated
        elif fault == 8:
            data = data + bytes(int(rng.integers(1, 9)))               # trailing bytes
        elif fault == 9:
            flip = int(rng.integers(4, len(data)))                     # one corrupt byte
            data = data[:flip] + bytes([data[flip] ^ 0xFF]) + data[flip + 1:]
        out.append(data)
    rng.shuffle(out)
    return out


@pytest.mark.parametrize('kind', FLIGHT_KINDS + ('air_velocity',))
def test_bulk_parsing_gives_the_records_and_rejections_of_parsing_one_by_one(kind):
    rng = np.random.default_rng(17 + len(kind))
    names = ('elevator', 'throttle')
    data = _faulty_buffers(kind, rng)
    bulk = parse_serialised_many(kind, data, names)
    reasons = set()
    for d, got in zip(data, bulk):
        try:
            expected = parse_serialised(kind, d, names)
        except InvalidMessage as exc:
            assert isinstance(got, InvalidMessage) and \
                (got.reason, got.detail) == (exc.reason, exc.detail)
            reasons.add(exc.reason)
            continue
        assert got.stamp_ns == expected.stamp_ns and np.array_equal(got.values, expected.values)
    assert {'malformed', 'bad_stamp', 'zero_stamp'} <= reasons
    if kind == 'odom':
        assert {'nan', 'zero_quaternion'} <= reasons


def test_add_many_from_bytes_reproduces_faults_in_a_flight():
    """The shipped flight with faulty buffers mixed in: batch and one-by-one agree."""
    rng = np.random.default_rng(23)
    messages = []
    bag = REPO / 'bags' / 'stall_noisy'
    for kind, _, data in read_messages(bag, topics=KINDS_ALL, serialised=True):
        messages.append((kind, bytes(data)))
        if rng.uniform() < 0.2:
            messages.append((kind, _faulty_buffers(kind, rng)[0]))
    config = SamplerConfig(differentiator='centred')
    vehicle = load_vehicle(PARAMS)
    single, batch = CoefficientSampler(vehicle, config), CoefficientSampler(vehicle, config)
    got = []
    for start in range(0, len(messages), 777):
        got += batch.add_many(messages[start:start + 777], serialised=True)
    _same_samples(got, _one_by_one(single, messages, serialised=True))
    assert dict(batch.counters) == dict(single.counters)
    assert batch.counters['malformed'] > 10 and batch.counters['samples'] > 1000
