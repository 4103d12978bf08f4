"""The nodes live against the offline code paths on the same 100 Hz analytic flight.

- The estimator started from its console script with ``-p model:=FILE`` and no trainer, fed by
  ``aero-sysid play``: every state sample gives exactly one estimate, equal to ``aero-sysid
  replay``'s to 1e-9 (the same sampler and estimator code, one path over DDS, one from the bag).
- The estimator hot-swapping models from the ``model`` topic, refusing a corrupt one.
- The sampler node's ``samples`` equal to :func:`~aero_sysid.sampling.sampler.sample_bag`'s.
- The trainer publishing a model on ``model``, writing its checkpoint, and resuming from it.
- A backward /clock jump resetting the sampler; /diagnostics without model or input.
"""

from dataclasses import replace
from pathlib import Path
import subprocess
import threading
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64MultiArray, UInt8MultiArray
import yaml

from aero_sysid.identification.checkpoint import (
    load_model,
    model_from_bytes,
    model_to_bytes,
    save_model,
)
from aero_sysid.identification.uncertainty import METADATA_KEY, NoiseModel, UncertainModel
from aero_sysid.messages.arrays import decode, encode
from aero_sysid.messages.bagio import BagWriter, read_messages
from aero_sysid.messages.sample_arrays import sample_array, sample_from_array
from aero_sysid.nodes.estimator_node import EstimatorNode
from aero_sysid.nodes.message_types import rclpy_types, to_rclpy
from aero_sysid.nodes.qos import MODEL_QOS
from aero_sysid.nodes.sampler_node import SamplerNode
from aero_sysid.nodes.state_input import STATE_TYPES
from aero_sysid.nodes.trainer_node import TrainerNode
from aero_sysid.parameters import (
    load_vehicle,
    node_values,
    sampler_config_from,
    TRAINING_SAMPLER_SPECS,
)
from aero_sysid.sampling.sampler import CoefficientSampler, sample_bag, SamplerConfig
from aero_sysid.sampling.samples import SampleSet
from aero_sysid.sampling.vehicle import SensorGeometry

from flight_messages import AnalyticFlight
from model_factories import fitted_model
from ros_helpers import BIN, GraphProbe, interrupt, REPO, start, unique, wait_for

pytestmark = pytest.mark.ros

PERIODS = {'imu': 0.01, 'odom': 0.01, 'controls': 0.01, 'thrust': 0.01}   # 100 Hz
DURATION = 3.0
PARAMS = REPO / 'config' / 'rpv.yaml'
OUTPUTS = ('coefficients', 'derivatives', 'coefficients_std', 'derivatives_std',
           'estimate_status')


@pytest.fixture(scope='module')
def flight(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The bag, a model whose envelope covers it, and the replayed estimates."""
    root = tmp_path_factory.mktemp('pipeline')
    bag = root / 'flight'
    with BagWriter(bag, 'mcap') as writer:
        for kind, t_ns, msg in AnalyticFlight().messages(PERIODS, DURATION):
            writer.write(kind, t_ns, msg)
    samples = sample_bag(bag, load_vehicle(PARAMS), SamplerConfig(with_coefficients=False))
    model = root / 'model.pt'
    fitted = fitted_model(samples.input_names, ('CL', 'CD', 'Cm'), samples.inputs)
    # A small noise model, so the σ topics carry numbers (and no derivative is flagged).
    n_in, n_out = len(samples.input_names), 3
    noise = NoiseModel(np.broadcast_to(1e-8 * np.eye(n_in + 1), (n_out, n_in + 1, n_in + 1)),
                       np.full(n_out, 1e-3), np.zeros((n_out, n_in)), len(samples),
                       np.zeros((n_out, n_in)))
    save_model(fitted.with_metadata(**{METADATA_KEY: noise.to_dict()}), model)
    replayed = root / 'replayed'
    result = subprocess.run([BIN / 'aero-sysid', 'replay', bag, '--vehicle', PARAMS, '--model',
                             model, '--out', replayed], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    return {'bag': bag, 'model': model, 'replayed': replayed, 'root': root}


class _Collector:
    """Subscribes to the estimator's outputs in this process and keeps what arrives."""

    def __init__(self, probe: GraphProbe) -> None:
        self.received: dict[str, list] = {t: [] for t in OUTPUTS}
        types = {'coefficients': Float64MultiArray, 'derivatives': Float64MultiArray,
                 'coefficients_std': Float64MultiArray, 'derivatives_std': Float64MultiArray,
                 'estimate_status': DiagnosticStatus}
        self._subs = [probe.node.create_subscription(
            types[t], t, self.received[t].append, QoSProfile(depth=1000)) for t in OUTPUTS]
        self._executor = SingleThreadedExecutor(context=probe.context)
        self._executor.add_node(probe.node)
        self._running = True
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running:
            self._executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self._running = False
        self._thread.join()
        self._executor.shutdown()

    def count(self) -> int:
        return len(self.received['estimate_status'])


def test_estimator_from_a_model_file_matches_replay(flight, tmp_path):
    params = tmp_path / 'vehicle.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'vehicle': load_vehicle(PARAMS).to_parameters()}}}))
    name = unique('estimator')
    probe = GraphProbe()
    collector = _Collector(probe)
    estimator = start([BIN / 'estimator', '--ros-args', '--params-file', params,
                       '-p', f'model:={flight["model"]}', '-p', 'use_model_topic:=false',
                       '-r', f'__node:={name}'])
    try:
        assert wait_for(lambda: probe.node_ready(name), 15), 'estimator never appeared'
        player = start([BIN / 'aero-sysid', 'play', flight['bag'], '--wait-for-subscribers',
                        '--delay', '0.5'])
        assert player.wait(timeout=30) == 0, player.stderr.read()
        replayed = list(read_messages(flight['replayed']))
        expected = sum(1 for t, _, _ in replayed if t == 'estimate_status')
        assert expected == round(DURATION / PERIODS['imu'])
        wait_for(lambda: collector.count() >= expected, 5)
    finally:
        code, _, err = interrupt(estimator)
        collector.stop()
        probe.close()
    assert code == 0, err
    assert 'model version 1 from' in err

    got = dict(collector.received)
    # Once the bag has ended the sources go silent: a STALE status (1 s later) may come before
    # the node stops. It reports that silence correctly and has no counterpart in the replay.
    got['estimate_status'] = [s for s in got['estimate_status'] if s.level != b'\x03']
    assert [len(got[t]) for t in OUTPUTS] == [expected] * len(OUTPUTS)
    want = {t: [m for topic, _, m in replayed if topic == t] for t in OUTPUTS}
    for live, offline in zip(got['estimate_status'], want['estimate_status']):
        assert {kv.key: kv.value for kv in live.values} == \
            {kv.key: kv.value for kv in offline.values}
        assert live.level == bytes([offline.level]) and live.message == offline.message == 'ok'
    for topic in OUTPUTS[:-1]:
        for live, offline in zip(got[topic], want[topic]):
            a, b = decode(live), decode(offline)
            assert (a.rows, a.cols) == (b.rows, b.cols)
            assert a.values == pytest.approx(b.values, abs=1e-9, rel=0)


class _Driver:
    """Nodes under test plus a driver node in one context and one executor.

    The driver publishes state messages (and models) and keeps what arrives on ``outputs``
    (topic → message class).
    """

    def __init__(self, context: Context, nodes: list, outputs: dict[str, type]) -> None:
        self.node = rclpy.create_node(unique('driver'), context=context)
        self.pubs = {k: self.node.create_publisher(cls, k, 100) for k, cls in STATE_TYPES.items()}
        self.model_pub = self.node.create_publisher(UInt8MultiArray, 'model', MODEL_QOS)
        self.received: dict[str, list] = {t: [] for t in outputs}
        for topic, cls in outputs.items():
            qos = MODEL_QOS if topic == 'model' else QoSProfile(depth=1000)
            self.node.create_subscription(cls, topic, self.received[topic].append, qos)
        self.executor = SingleThreadedExecutor(context=context)
        for node in [self.node, *nodes]:
            self.executor.add_node(node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end and not predicate():
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    def send(self, messages: list, progress: str, lag: int = 1) -> None:
        """Publish state messages in chunks, spinning after each until the node caught up.

        Caught up: the ``progress`` topic grew by the IMU messages sent so far less ``lag``
        (what the sampler holds back).
        """
        got = self.received[progress]
        start_count, n_imu = len(got), 0
        for first in range(0, len(messages), 30):
            chunk = messages[first:first + 30]
            for kind, _, msg in chunk:
                self.pubs[kind].publish(to_rclpy(msg))
            n_imu += sum(1 for k, _, _ in chunk if k == 'imu')
            self.spin_until(lambda: len(got) >= start_count + n_imu - lag, 5.0)
        self.spin_until(lambda: False, 0.3)

    def send_model(self, data: bytes) -> None:
        msg = UInt8MultiArray()
        msg.data = data
        self.model_pub.publish(msg)


def _vehicle_overrides() -> list[Parameter]:
    return [Parameter(f'vehicle.{k}', value=v)
            for k, v in load_vehicle(PARAMS).to_parameters().items()]


def test_estimator_swaps_models_from_the_topic_and_refuses_a_corrupt_one(flight, context):
    vehicle = load_vehicle(PARAMS)
    samples = sample_bag(flight['bag'], vehicle, SamplerConfig(with_coefficients=False))
    early = samples.stamps < 1.8
    inputs, outputs = samples.input_names, ('CL', 'CD', 'Cm')
    v1 = fitted_model(inputs, outputs, samples.inputs, seed=1, version=1)
    v2 = fitted_model(inputs, outputs, samples.inputs[early], seed=2, version=2)
    messages = list(read_messages(flight['bag']))
    offline = CoefficientSampler(vehicle, SamplerConfig(with_coefficients=False))
    n_samples = sum(len(offline.add(t, m)) for t, _, m in messages)

    node = EstimatorNode(context=context, parameter_overrides=_vehicle_overrides())
    driver = _Driver(context, [node], {'estimate_status': DiagnosticStatus,
                                       'coefficients': Float64MultiArray})
    status, coefficients = driver.received['estimate_status'], driver.received['coefficients']
    try:
        third = len(messages) // 3
        driver.send(messages[:third], 'estimate_status')    # no model yet
        n_before = len(status)
        assert n_before > 0 and not coefficients
        assert {s.level for s in status} == {b'\x02'}
        assert {s.message for s in status} == {'no model loaded'}

        driver.send_model(model_to_bytes(v1))
        assert driver.spin_until(lambda: node._estimator is not None)
        driver.send_model(model_to_bytes(v1)[:-100])        # truncated: refused, v1 kept
        driver.spin_until(lambda: 'bad_model' in node._health.counts)
        assert node._health.counts == {'bad_model': 1}
        driver.send(messages[third:2 * third], 'estimate_status')
        n_v1 = len(status) - n_before

        driver.send_model(model_to_bytes(v2))               # narrower envelope
        assert driver.spin_until(lambda: node._estimator.model.version == 2)
        driver.send(messages[2 * third:], 'estimate_status')
    finally:
        node.destroy_node()
        driver.node.destroy_node()

    assert len(status) == n_samples                        # one status per sample, none lost
    versions = [dict((kv.key, kv.value) for kv in s.values)['model_version'] for s in status]
    assert versions == [''] * n_before + ['1'] * n_v1 + ['2'] * (n_samples - n_before - n_v1)
    assert len(coefficients) == n_samples - n_before
    late = [s for s, v in zip(status, versions) if v == '2']
    outside = [s for s in late if s.level == b'\x01']     # v2 saw only t < 1.8 s; these are later
    assert outside and all(s.message.startswith('outside the training envelope') for s in outside)


def _sampler_values() -> dict:
    values = node_values(PARAMS, 'sampler', TRAINING_SAMPLER_SPECS)
    values['sampler.thrust'] = 'require'   # 'auto' would sample the first stamp before thrust
    return values


def _live_samples(flight, context, values: dict, *extra: Parameter) -> SampleSet:
    """What the sampler node publishes for the flight's bag, with these parameters."""
    overrides = _vehicle_overrides() + [Parameter(k, value=v) for k, v in values.items()]
    node = SamplerNode(context=context, parameter_overrides=overrides + list(extra))
    driver = _Driver(context, [node], {'samples': Float64MultiArray})
    try:
        driver.send(list(read_messages(flight['bag'])), 'samples', lag=5)
    finally:
        node.destroy_node()
        driver.node.destroy_node()
    return SampleSet.concatenate([sample_from_array(decode(m))
                                  for m in driver.received['samples']])


def test_sampler_node_publishes_the_offline_samples(flight, context):
    values = _sampler_values()
    live = _live_samples(flight, context, values)
    config = sampler_config_from(values)
    assert config.differentiator == 'centred'
    offline = sample_bag(flight['bag'], load_vehicle(PARAMS), config)
    held = (config.window - 1) // 2                  # the flush at the bag's end emits these
    assert len(live) == len(offline) - held
    assert (live.input_names, live.coefficient_names) == (offline.input_names,
                                                          offline.coefficient_names)
    assert np.array_equal(live.stamps, offline.stamps[:-held])
    assert np.allclose(live.inputs, offline.inputs[:-held], rtol=0, atol=1e-12)
    assert np.allclose(live.coefficients, offline.coefficients[:-held], rtol=0, atol=1e-12)


def test_trainer_publishes_checkpoints_and_resumes(flight, context, tmp_path):
    vehicle = load_vehicle(PARAMS)
    samples = sample_bag(flight['bag'], vehicle, SamplerConfig())
    # The throttle held at one setting, as on a glide: no noise model can be fitted
    # (the regressors are collinear), which the trainer must say and survive.
    inputs = samples.inputs.copy()
    throttle = samples.input_names.index('throttle')
    inputs[:, throttle] = inputs[0, throttle]
    samples = replace(samples, inputs=inputs)
    checkpoint = tmp_path / 'trainer.pt'
    overrides = [Parameter('min_samples', value=100), Parameter('update_period', value=0.1),
                 Parameter('time_budget', value=0.2), Parameter('checkpoint',
                                                                value=str(checkpoint)),
                 Parameter('training.hidden', value=[4]), Parameter('training.ensemble',
                                                                    value=1)]
    trainer = TrainerNode(context=context, parameter_overrides=overrides)
    driver = _Driver(context, [trainer], {'model': UInt8MultiArray})
    pub = driver.node.create_publisher(Float64MultiArray, 'samples', 1000)
    try:
        for i in range(len(samples)):
            pub.publish(encode(sample_array(samples.stamps[i], samples.inputs[i],
                                            samples.coefficients[i], samples.input_names,
                                            samples.coefficient_names), rclpy_types()))
        assert driver.spin_until(lambda: bool(driver.received['model']), 20)
        assert driver.spin_until(lambda: checkpoint.exists(), 5)
        # The model topic is latched with depth 1: a version may be superseded before delivery,
        # so the versions received are increasing from 1, not necessarily consecutive.
        versions = [model_from_bytes(bytes(m.data)).version for m in driver.received['model']]
        assert versions[0] >= 1 and versions == sorted(set(versions))
    finally:
        trainer.destroy_node()
        driver.node.destroy_node()
    saved = load_model(checkpoint)
    assert saved.version >= 1
    # The trainer said so and still published the model, with σ = NaN.
    assert UncertainModel(saved).noise is None
    assert trainer._health.counts['no_uncertainty'] >= 1

    resumed = TrainerNode(context=context, parameter_overrides=overrides + [
        Parameter('resume', value=True)])
    driver = _Driver(context, [resumed], {'model': UInt8MultiArray})
    try:                                  # latched: the late subscriber gets the resumed model
        assert driver.spin_until(lambda: bool(driver.received['model']), 10)
    finally:
        resumed.destroy_node()
        driver.node.destroy_node()
    again = model_from_bytes(bytes(driver.received['model'][0].data))
    assert again.version == saved.version
    x = samples.inputs[:5]
    assert np.array_equal(again.predict(x), saved.predict(x))


def test_backward_clock_jump_resets_the_sampler(context):
    overrides = _vehicle_overrides() + [Parameter('use_sim_time', value=True)]
    node = SamplerNode(context=context, parameter_overrides=overrides)
    driver = _Driver(context, [node], {})
    clock = driver.node.create_publisher(Clock, '/clock', 10)
    try:
        for sec in (50, 51, 52, 10, 11):                 # a looped bag: 52 s -> 10 s
            msg = Clock()
            msg.clock.sec = sec
            clock.publish(msg)
            driver.spin_until(lambda s=sec: node.get_clock().now().nanoseconds == s * 10**9, 5)
    finally:
        node.destroy_node()
        driver.node.destroy_node()
    assert node._input.traffic['resets'] == 1


def test_diagnostics_report_no_model_and_no_input(context):
    node = EstimatorNode(context=context, parameter_overrides=_vehicle_overrides())
    driver = _Driver(context, [node], {'/diagnostics': DiagnosticArray})
    try:
        assert driver.spin_until(lambda: bool(driver.received['/diagnostics']), 5)
    finally:
        node.destroy_node()
        driver.node.destroy_node()
    status = {s.name: s for s in driver.received['/diagnostics'][0].status}
    assert status['estimator: model'].level == DiagnosticStatus.ERROR
    assert status['estimator: model'].message == 'no model loaded'
    assert status['estimator: input'].level == DiagnosticStatus.STALE
    assert all(s.hardware_id == '/estimator' for s in status.values())


def test_the_sampler_node_corrects_an_offset_imu_as_the_offline_sampler_does(flight, context):
    values = _sampler_values()
    position = [0.4, -0.05, 0.1]                     # IMU ahead of, right of and above the CG
    live = _live_samples(flight, context, values, Parameter('vehicle.imu_position',
                                                            value=position))
    config = sampler_config_from(values)
    geometry = SensorGeometry(imu_position=tuple(position))
    offline = sample_bag(flight['bag'], load_vehicle(PARAMS), config, geometry=geometry)
    at_cg = sample_bag(flight['bag'], load_vehicle(PARAMS), config)
    held = (config.window - 1) // 2
    # The same code on the same numbers: equal to rounding; and the correction is not nothing.
    assert np.allclose(live.coefficients, offline.coefficients[:-held], rtol=0, atol=1e-12)
    assert not np.allclose(live.coefficients, at_cg.coefficients[:-held], rtol=0, atol=1e-6)
