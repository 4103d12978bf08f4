"""The nodes under faults: each one injected live, the count asserted, the node still serving.

Nodes run in this process on one executor with a driver node (issue 7 cases 1-8, 10, 13, 15 and
the trainer's side of 1); the memory bound under a 10x flood (case 9) is measured on a real
estimator process. Every test ends by checking that good input still gives output.
"""

from pathlib import Path
import pickle
import subprocess
import time
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray, UInt8MultiArray
import yaml

from aero_sysid.identification.checkpoint import model_to_bytes, save_model
from aero_sysid.messages.arrays import decode, encode
from aero_sysid.messages.sample_arrays import sample_array
from aero_sysid.nodes.controller_node import ControllerNode
from aero_sysid.nodes.estimator_node import EstimatorNode
from aero_sysid.nodes.message_types import rclpy_types, to_rclpy
from aero_sysid.nodes.qos import MODEL_QOS
from aero_sysid.nodes.sampler_node import SamplerNode
from aero_sysid.nodes.state_input import STATE_TYPES
from aero_sysid.nodes.trainer_node import TrainerNode
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig

from flight_messages import AnalyticFlight, controls, odom
from model_factories import fitted_model
from ros_helpers import BIN, GraphProbe, interrupt, REPO, rss_mb, start_estimator, unique, wait_for

pytestmark = pytest.mark.ros

PARAMS = REPO / 'config' / 'rpv.yaml'
VEHICLE = load_vehicle(PARAMS)
FLIGHT = AnalyticFlight()
NS, STEP = 1_000_000_000, 10_000_000        # 100 Hz
KINDS = ('imu', 'odom', 'controls')
STALE, ERROR = b'\x03', b'\x02'


def messages(n: int, start: int = NS) -> list[tuple[str, int, object]]:
    """(kind, stamp ns, rosbags message) of the analytic flight at n stamps, IMU first."""
    return [(kind, start + k * STEP, FLIGHT.message(kind, start + k * STEP))
            for k in range(n) for kind in KINDS]


@pytest.fixture(scope='module')
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A model whose envelope covers the analytic flight (version 1)."""
    sampler = CoefficientSampler(VEHICLE, SamplerConfig(with_coefficients=False))
    x = np.stack([s.inputs for kind, _, msg in messages(400) for s in sampler.add(kind, msg)])
    path = tmp_path_factory.mktemp('model') / 'model.pt'
    save_model(fitted_model(sampler.input_names, ('CL', 'CD', 'Cm'), x), path)
    return path


def _vehicle() -> list[Parameter]:
    return [Parameter(f'vehicle.{k}', value=v) for k, v in VEHICLE.to_parameters().items()]


class Driver:
    """A node publishing state messages and keeping what arrives on ``outputs``."""

    def __init__(self, context: Context, nodes: list, outputs: dict[str, type]) -> None:
        self.node = rclpy.create_node(unique('driver'), context=context)
        self.pubs = {k: self.node.create_publisher(cls, k, 100) for k, cls in STATE_TYPES.items()}
        self.received: dict[str, list] = {t: [] for t in outputs}
        for topic, cls in outputs.items():
            self.node.create_subscription(cls, topic, self.received[topic].append,
                                          QoSProfile(depth=1000))
        self.executor = SingleThreadedExecutor(context=context)
        self.nodes = nodes
        for node in [self.node, *nodes]:
            self.executor.add_node(node)

    def spin(self, seconds: float, until: Callable[[], bool] = lambda: False) -> bool:
        """Spin for ``seconds`` (at least once) or until ``until()`` holds; return it."""
        end = time.monotonic() + seconds
        while True:
            self.executor.spin_once(timeout_sec=0.005)
            if until() or time.monotonic() >= end:
                return until()

    def send(self, batch: list, pace: float = 0.02) -> None:
        """Publish (kind, msg) pairs (rosbags or rclpy messages) in tens, spinning ``pace`` s.

        Spinning after every 10 keeps the best-effort queues from overflowing.
        """
        for i, (kind, msg) in enumerate(batch):
            self.pubs[kind].publish(msg if not hasattr(msg, '__msgtype__') else to_rclpy(msg))
            if i % 10 == 9:
                self.spin(pace)
        self.spin(0.3)

    def close(self) -> None:
        for node in self.nodes:
            node.destroy_node()
        self.node.destroy_node()


def _estimator(context: Context, model_file: Path, *extra: Parameter) -> EstimatorNode:
    return EstimatorNode(context=context, parameter_overrides=_vehicle() + [
        Parameter('model', value=str(model_file)), Parameter('use_model_topic', value=False),
        *extra])


def _status(diagnostics: list, name: str) -> DiagnosticStatus:
    """The latest /diagnostics status called ``name``."""
    return [s for array in diagnostics for s in array.status if s.name == name][-1]


def _per_sample(statuses: list) -> list:
    """The per-sample statuses (not the STALE notices of a silent source)."""
    return [s for s in statuses if s.level != STALE]


def _stamps(statuses: list) -> list[float]:
    return [float({kv.key: kv.value for kv in s.values}['stamp']) for s in statuses]


def _finite(arrays: list) -> bool:
    return all(np.all(np.isfinite(decode(m).values)) for m in arrays)


def test_every_bad_message_is_counted_and_the_estimator_keeps_serving(context, model_file,
                                                                     capfd):
    good = {(kind, k): msg for kind, t, msg in messages(100) for k in [(t - NS) // STEP]}

    def at(k, kind, **changes):
        msg = FLIGHT.message(kind, NS + k * STEP)
        for path, value in changes.items():
            obj = msg
            *parents, leaf = path.split('.')
            for p in parents:
                obj = getattr(obj, p)
            setattr(obj, leaf, value)
        return msg

    faults = {
        (10, 'imu'): [at(10, 'imu', **{'linear_acceleration.y': float('nan')})],
        (12, 'odom'): [at(12, 'odom', **{'twist.twist.linear.x': float('inf')})],
        (14, 'imu'): [at(14, 'imu', **{'header.stamp.sec': 0, 'header.stamp.nanosec': 0})],
        (16, 'odom'): [good[('odom', 16)], good[('odom', 11)]],              # out of order
        (18, 'controls'): [good[('controls', 18)]] * 2,                      # duplicate
        (20, 'imu'): [good[('imu', 20)], at(20, 'imu', **{'header.stamp.sec': 60})],
        (22, 'controls'): [controls(NS + 22 * STEP, ['elevator', 'throttle'], [0.1])],
        (24, 'controls'): [controls(NS + 24 * STEP, ['elevator', 'throttle'], [])],
        (26, 'controls'): [controls(NS + 26 * STEP, ['aileron', 'throttle'], [0.0, 0.5])],
        (28, 'odom'): [odom(NS + 28 * STEP, [24.0, 0.0, -2.0], 150.0, (0, 0, 0, 0))],
        (30, 'odom'): [odom(NS + 30 * STEP, [24.0, 0.0, -2.0], 150.0, (0, 0, 0, 9.0))],
        (40, 'odom'): [odom(NS + 40 * STEP, [3.0, 0.0, 0.0], 150.0)],         # low airspeed
        (50, 'odom'): [odom(NS + 50 * STEP, [10.0, 0.0, -15.0], 150.0)],      # alpha 56 deg
    }
    batch = []
    for k in range(100):
        for kind in KINDS:
            batch += [(kind, m) for m in faults.get((k, kind), [good[(kind, k)]])]
    node = _estimator(context, model_file)
    driver = Driver(context, [node], {'coefficients': Float64MultiArray,
                                      'derivatives': Float64MultiArray,
                                      'estimate_status': DiagnosticStatus,
                                      '/diagnostics': DiagnosticArray})
    try:
        driver.send(batch)
        driver.spin(1.5, lambda: bool(driver.received['/diagnostics']))
        # Still serving: a clean second stretch is estimated sample for sample.
        before = len(driver.received['estimate_status'])
        driver.send([(kind, msg) for kind, _, msg in messages(50, NS + 100 * STEP)])
        driver.spin(1.5, lambda: len(driver.received['/diagnostics']) >= 2)
    finally:
        driver.close()
    counts = node._health.counts
    expected = {'nan': 2, 'zero_stamp': 1, 'out_of_order': 1, 'duplicate': 1, 'future': 1,
                'joint_mismatch': 2, 'missing_control': 1, 'zero_quaternion': 1,
                'low_airspeed': 1, 'alpha_limit': 1}
    assert {k: counts.get(k) for k in expected} == expected, counts
    got = _stamps(_per_sample(driver.received['estimate_status'][before:]))
    assert got == pytest.approx([1 + k * 0.01 for k in range(100, 150)], abs=1e-9)
    assert _finite(driver.received['coefficients']) and _finite(driver.received['derivatives'])
    # Warnings are rate limited (one per reason per 5 s) and name the joint.
    log = capfd.readouterr().err
    mismatch = [line for line in log.splitlines() if 'joint_mismatch' in line]
    assert len(mismatch) == 1 and "('elevator', 'throttle')" in mismatch[0], mismatch
    assert "no joint 'elevator'" in log
    # Per-topic stamp rejections in /diagnostics, TimeStampStatus-style.
    stamps = _status(driver.received['/diagnostics'], 'estimator: stamps')
    values = {kv.key: kv.value for kv in stamps.values}
    assert {values[k] for k in ('imu/zero_stamp', 'odom/out_of_order', 'controls/duplicate',
                                'imu/future')} == {'1'}
    assert 'imu/latest delay (s)' in values
    first = _status(driver.received['/diagnostics'][:1], 'estimator: stamps')
    assert first.level == DiagnosticStatus.WARN and 'imu zero_stamp x1' in first.message


def test_a_silent_source_is_flagged_stale_and_estimates_resume_with_it(context, model_file):
    node = _estimator(context, model_file, Parameter('source_timeout', value=0.5))
    driver = Driver(context, [node], {'coefficients': Float64MultiArray,
                                      'estimate_status': DiagnosticStatus,
                                      '/diagnostics': DiagnosticArray})
    status = driver.received['estimate_status']
    # Built beforehand, so the sends follow each other with no pause every source would show.
    start = [(kind, msg) for kind, _, msg in messages(30)]
    # Odometry stops for 1.5 s of wall and data time; IMU and controls go on at 100 Hz.
    gap = [(kind, msg) for kind, _, msg in messages(150, NS + 30 * STEP) if kind != 'odom']
    try:
        driver.send(start)
        n_before = len(driver.received['coefficients'])
        driver.send(gap, pace=0.1)
        in_gap = len(driver.received['coefficients']) - n_before
        stale = [s for s in status if s.level == STALE]
        sources = _status(driver.received['/diagnostics'], 'estimator: sources')
        driver.send([(kind, msg) for kind, _, msg in messages(60, NS + 180 * STEP)])
        driver.spin(1.5, lambda: _status(driver.received['/diagnostics'],
                                         'estimator: sources').level == DiagnosticStatus.OK)
    finally:
        driver.close()
    assert n_before == 30 and in_gap == 0              # nothing estimated without odometry
    # One notice for odometry (imu and controls only go silent when the test ends).
    assert [s.message for s in stale if 'odom' in s.message] == [
        'stale: odom silent for more than 0.5 s']
    assert {kv.key: kv.value for kv in stale[0].values}['valid'] == 'false'
    assert sources.level == DiagnosticStatus.STALE and 'odom silent for' in sources.message
    assert node._health.counts['stale_source'] >= 1 and node._health.counts['stale'] > 0
    after = _stamps(_per_sample(status)[30:])
    assert after[-1] == pytest.approx(1 + 239 * 0.01) and len(after) >= 55


def test_a_bag_looped_without_sim_time_resets_and_estimation_goes_on(context, model_file):
    node = _estimator(context, model_file)
    driver = Driver(context, [node], {'estimate_status': DiagnosticStatus})
    try:
        for _ in range(2):                          # the same 1 s of flight twice
            driver.send([(kind, msg) for kind, _, msg in messages(300)])
    finally:
        driver.close()
    assert node._health.counts.get('time_jump') == 1 and node._input.traffic['resets'] == 1
    assert 'out_of_order' not in node._health.counts
    assert _stamps(_per_sample(driver.received['estimate_status'])) == pytest.approx(
        [1 + k * 0.01 for k in range(300)] * 2, abs=1e-9)
    assert node._input.stamps.totals[('imu', 'time_jump')] == 1


def test_bad_models_are_refused_and_the_last_good_one_keeps_serving(context, model_file,
                                                                   tmp_path):
    pickled = tmp_path / 'pickle.pt'
    pickled.write_bytes(pickle.dumps({'format': 'aero_sysid.model', 'state': 'os.system'}))
    other = tmp_path / 'other.pt'
    x = np.random.default_rng(1).normal(size=(50, 3))
    save_model(fitted_model(('alpha', 'q_hat', 'airspeed'), ('CL', 'CD', 'Cm'), x), other)
    node = EstimatorNode(context=context, parameter_overrides=_vehicle() + [
        Parameter('model', value=str(model_file))])
    driver = Driver(context, [node], {'coefficients': Float64MultiArray})
    model_pub = driver.node.create_publisher(UInt8MultiArray, 'model', MODEL_QOS)
    try:
        for path, reason in ((pickled, 'refused without unpickling'),
                             (other, 'model inputs alpha, q_hat, airspeed differ'),
                             (tmp_path / 'truncated.pt', 'cannot read model checkpoint')):
            [result] = node.set_parameters([Parameter('model', value=str(path))])
            assert not result.successful and reason in result.reason, result.reason
        bad = (pickle.dumps({'state': 'os.system'}), model_to_bytes(fitted_model(
            ('alpha', 'q_hat', 'airspeed'), ('CL', 'CD', 'Cm'), x, version=9)))
        for count, data in enumerate(bad, start=1):
            msg = UInt8MultiArray()
            msg.data = data
            model_pub.publish(msg)
            assert driver.spin(3.0, lambda c=count: node._health.counts.get('bad_model') == c)
        driver.send([(kind, msg) for kind, _, msg in messages(50)])
    finally:
        driver.close()
    assert node._estimator.model.version == 1 and node._model_file == str(model_file)
    assert node._health.counts['bad_model'] == 2
    assert len(driver.received['coefficients']) == 50


def test_a_restarted_estimator_takes_the_latched_model(context, model_file):
    driver = Driver(context, [], {'coefficients': Float64MultiArray,
                                  'estimate_status': DiagnosticStatus})
    model_pub = driver.node.create_publisher(UInt8MultiArray, 'model', MODEL_QOS)
    msg = UInt8MultiArray()
    msg.data = model_file.read_bytes()
    model_pub.publish(msg)                          # before any estimator exists
    node = EstimatorNode(context=context, parameter_overrides=_vehicle())
    driver.nodes.append(node)
    driver.executor.add_node(node)
    try:
        assert driver.spin(5.0, lambda: node._estimator is not None)
        driver.send([(kind, msg) for kind, _, msg in messages(40)])
    finally:
        driver.close()
    assert len(driver.received['coefficients']) == 40
    assert {s.level for s in driver.received['estimate_status']} <= {b'\x00', b'\x01'}


def test_the_trainer_drops_non_finite_samples_and_still_trains(context):
    sampler = CoefficientSampler(VEHICLE)
    samples = [s for kind, _, m in messages(200) for s in sampler.add(kind, m)]
    trainer = TrainerNode(context=context, parameter_overrides=[
        Parameter('min_samples', value=50), Parameter('update_period', value=0.2),
        Parameter('time_budget', value=0.2), Parameter('training.hidden', value=[4]),
        Parameter('training.ensemble', value=1)])
    driver = Driver(context, [trainer], {'model': UInt8MultiArray})
    pub = driver.node.create_publisher(Float64MultiArray, 'samples', 1000)
    types = rclpy_types()
    try:
        for i, s in enumerate(samples):
            coefficients = s.coefficients.copy()
            if i % 20 == 0:
                coefficients[1] = float('nan')
            pub.publish(encode(sample_array(s.stamp, s.inputs, coefficients,
                                            sampler.input_names, sampler.coefficient_names),
                               types))
        # Until a model came out and every sample was taken (a loaded machine trains the
        # first model before the trainer has taken them all).
        assert driver.spin(20.0, lambda: bool(driver.received['model']) and (
            trainer._health.counts['nan'] + len(trainer._trainer.buffer) >= len(samples)))
    finally:
        driver.close()
    n_bad = len(range(0, len(samples), 20))
    assert trainer._health.counts['nan'] == n_bad
    assert len(trainer._trainer.buffer) == len(samples) - n_bad
    assert np.all(np.isfinite(trainer._trainer.samples().coefficients))


@pytest.mark.parametrize('exe, override, expected', [
    ('sampler', 'vehicle.wing_area:=0.0', 'vehicle.wing_area must be positive'),
    ('sampler', 'sampler.max_gap:=.nan', 'sampler.max_gap: must be finite, got nan'),
    ('sampler', 'sampler.max_specific_force:=-1.0', 'sampler.max_specific_force: must be >= 0'),
    ('estimator', 'source_timeout:=0.0', 'source_timeout: must be >= 0.01'),
    ('estimator', 'sampler.inputs:=[alpha, gamma]', 'sampler.inputs: unknown name(s) gamma'),
])
def test_a_bad_parameter_at_start_up_is_one_line_naming_it(tmp_path, exe, override, expected):
    params = tmp_path / 'vehicle.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {
        'vehicle': VEHICLE.to_parameters()}}}))
    result = subprocess.run([str(BIN / exe), '--ros-args', '--params-file', str(params),
                             '-p', override], capture_output=True, text=True, timeout=15)
    lines = [ln for ln in (result.stdout + result.stderr).splitlines() if ln.strip()]
    assert result.returncode == 1 and len(lines) == 1 and expected in lines[0], lines
    assert 'Traceback' not in result.stderr


def test_a_refused_parameter_change_leaves_the_sampler_serving(context):
    node = SamplerNode(context=context, parameter_overrides=_vehicle())
    driver = Driver(context, [node], {'samples': Float64MultiArray})
    try:
        for name, value in (('sampler.max_specific_force', -5.0),
                            ('sampler.jump_threshold', float('nan')),
                            ('sampler.min_airspeed', float('inf'))):
            [result] = node.set_parameters([Parameter(name, value=value)])
            assert not result.successful and name in result.reason, result.reason
        driver.send([(kind, msg) for kind, _, msg in messages(60)])
    finally:
        driver.close()
    # The sampler node's own defaults (training data: centred over 9 samples), unchanged.
    config = SamplerConfig(differentiator='centred', window=9, order=2)
    assert node._input.sampler.config == config
    core = CoefficientSampler(VEHICLE, config)   # the same messages through the core alone
    assert len(driver.received['samples']) == sum(
        len(core.add(kind, msg)) for kind, _, msg in messages(60))


def test_every_queue_is_keep_last_and_bounded(context, model_file):
    nodes = [SamplerNode(context=context, parameter_overrides=_vehicle()),
             _estimator(context, model_file),
             TrainerNode(context=context), ControllerNode(context=context,
                                                         parameter_overrides=_vehicle())]
    try:
        for node in nodes:
            endpoints = list(node.subscriptions) + list(node.publishers)
            # Every node has its inputs and outputs (and rclpy's /parameter_events, /rosout).
            assert len(endpoints) >= 4, (node.get_name(), len(endpoints))
            for endpoint in endpoints:
                qos = endpoint.qos_profile
                assert qos.history == HistoryPolicy.KEEP_LAST, (node.get_name(), endpoint.topic)
                assert 1 <= qos.depth <= 2000, (node.get_name(), endpoint.topic, qos.depth)
    finally:
        for node in nodes:
            node.destroy_node()


RSS_GROWTH_MB = 20.0        # measured: about 2 MB (buffers and DDS queues are bounded)


def test_a_flooded_estimator_process_stays_within_its_memory_bound(model_file, tmp_path):
    estimator, name = start_estimator(tmp_path, VEHICLE.to_parameters(), model_file,
                                      '-p', 'sampler.max_wait:=1000.0')   # buffers fill up
    probe = GraphProbe()
    received: list = []
    probe.node.create_subscription(DiagnosticStatus, 'estimate_status', received.append, 100)
    pubs = {'imu': probe.node.create_publisher(Imu, 'imu', 100),
            'odom': probe.node.create_publisher(Odometry, 'odom', 100),
            'controls': probe.node.create_publisher(JointState, 'controls', 100)}
    template = {kind: to_rclpy(FLIGHT.message(kind, NS)) for kind in KINDS}
    executor = SingleThreadedExecutor(context=probe.context)
    executor.add_node(probe.node)

    def flood(first: int, n: int, kinds=KINDS, pause: float = 0.0) -> None:
        """Publish n stamps of ``kinds`` from stamp index ``first``, ``pause`` s apart."""
        for k in range(first, first + n):
            for kind in kinds:
                msg = template[kind]
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(NS + k * STEP, NS)
                pubs[kind].publish(msg)
            executor.spin_once(timeout_sec=pause)    # also collects estimate_status

    try:
        assert wait_for(lambda: probe.node_ready(name), 15), 'estimator never appeared'
        wait_for(lambda: all(p.get_subscription_count() for p in pubs.values()), 5)
        flood(0, 300, pause=0.002)                          # warm up: every path exercised
        time.sleep(1.0)
        baseline = rss_mb(estimator.pid)
        flood(300, 4000, pause=0.0005)                      # all topics, 10-20x the rate
        flood(4300, 6000, kinds=('imu',), pause=0.0002)     # odometry silent: samples wait
        time.sleep(1.0)
        flooded = rss_mb(estimator.pid)
        received.clear()
        flood(10_300, 200, pause=0.005)                     # still serving
        assert wait_for(lambda: executor.spin_once(timeout_sec=0.05) or len(received) >= 150, 5)
        assert estimator.poll() is None
    finally:
        code, _, err = interrupt(estimator)
        executor.shutdown()
        probe.close()
    assert code == 0, err
    assert flooded - baseline < RSS_GROWTH_MB, (baseline, flooded)
    assert 'overflow' in err                                # the bounded buffer dropped


def test_a_training_change_at_run_time_keeps_refit_off_and_lbfgs_is_refused(context):
    trainer = TrainerNode(context=context, parameter_overrides=[
        Parameter('training.hidden', value=[4]), Parameter('training.ensemble', value=1)])
    try:
        result = trainer.set_parameters([Parameter('training.learning_rate', value=0.02)])[0]
        assert result.successful
        assert trainer._trainer.config.learning_rate == 0.02
        assert trainer._trainer.config.refit is False
        refused = trainer.set_parameters([Parameter('training.lbfgs_polish', value=3)])[0]
        assert not refused.successful and 'training.lbfgs_polish' in refused.reason
        assert trainer._trainer.config.lbfgs_polish == 0
    finally:
        trainer.destroy_node()
