"""The lateral_controller node: commands from the live derivatives, fallback with its reason.

State messages (level flight at α, rolling at a constant p, yawing at a varying r) and the
simulator's lateral Jacobian at trim go through the node; the same inputs go straight into a
:class:`LateralController`, whose commands are the truth. A derivatives message lacking a
required entry must bring the fixed fallback gains back, with the reason on ``/diagnostics``.
"""

from dataclasses import replace
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray

from aero_sysid.control.lateral_control import (
    lateral_loop,
    LateralControlConfig,
    LateralController,
    LateralGains,
    LateralModel,
    place_lateral,
)
from aero_sysid.errors import ConfigError
from aero_sysid.messages.arrays import encode, LabelledArray
from aero_sysid.nodes.lateral_controller_node import LateralControllerNode, SAMPLER_CONFIG
from aero_sysid.nodes.message_types import rclpy_types, to_rclpy
from aero_sysid.nodes.qos import OUTPUT_QOS
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.sampler import CoefficientSampler
from aero_sysid.sim.aerodynamics import COEFFICIENT_NAMES, INPUT_NAMES
from aero_sysid.sim.aircraft import Aircraft
from aero_sysid.sim.trim import trim

from flight_messages import imu, odom
from ros_helpers import unique

pytestmark = pytest.mark.ros

AIRSPEED, ALTITUDE = 23.0, 150.0              # m/s, m
ALPHA, P, T0 = 0.05, 0.2, 100.0                # rad, rad/s (right wing down), s
ROWS, COLS = ('CY', 'Cl', 'Cn'), ('beta', 'p_hat', 'r_hat', 'aileron', 'rudder')
FALLBACK_GAINS = LateralGains(0.05, 0.1)


def _yaw_rate(k):
    """Yaw rate (rad/s, nose right) at sample k: varying, so the washed-out rudder is not 0."""
    return 0.1 * math.sin(0.7 * k)


def _state_messages(k):
    """The imu and odom messages (rosbags) at T0 + k·10 ms."""
    t_ns = int(round((T0 + 0.01 * k) * 1e9))
    velocity = (AIRSPEED * math.cos(ALPHA), 0.0, -AIRSPEED * math.sin(ALPHA))    # FLU
    return [('imu', imu(t_ns, (P, 0.0, -_yaw_rate(k)), (0.0, 0.0, 9.81))),
            ('odom', odom(t_ns, velocity, altitude=ALTITUDE))]


def _status(stamp):
    """An OK estimate_status as the estimator publishes it."""
    return DiagnosticStatus(level=DiagnosticStatus.OK, name='estimate', message='ok', values=[
        KeyValue(key='stamp', value=f'{stamp:.9f}'), KeyValue(key='valid', value='true'),
        KeyValue(key='model_version', value='1')])


def _lateral_jacobian(vehicle):
    """The simulator's exact lateral derivatives at trim, rows CY, Cl, Cn."""
    aircraft = Aircraft(vehicle)
    point = trim(aircraft, AIRSPEED, ALTITUDE)
    _, loads = aircraft.evaluate(point.state, point.controls)
    full = aircraft.aero.jacobian(np.array(loads.inputs))
    values = full[np.ix_([COEFFICIENT_NAMES.index(r) for r in ROWS],
                         [INPUT_NAMES.index(c) for c in COLS])]
    return LabelledArray(values, ROWS, COLS)


def _vehicle_parameters(vehicle):
    return [Parameter(f'vehicle.{k}', value=v) for k, v in vehicle.to_parameters().items()]


def test_lateral_controller_node_commands_from_the_live_derivatives(context, repo_root):
    vehicle = load_vehicle(repo_root / 'config' / 'rpv.yaml')
    overrides = _vehicle_parameters(vehicle) + [
        Parameter('blend_time', value=0.0), Parameter('gain_rate_limit.k_p', value=100.0),
        Parameter('gain_rate_limit.k_r', value=100.0),
        Parameter('fallback.k_p', value=FALLBACK_GAINS.k_p),
        Parameter('fallback.k_r', value=FALLBACK_GAINS.k_r)]
    config = replace(LateralControlConfig(), blend_time=0.0,
                     gain_rate_limit=LateralGains(100.0, 100.0), fallback=FALLBACK_GAINS)
    density = float(vehicle.density(ALTITUDE))
    derivatives = _lateral_jacobian(vehicle)
    # Cn/rudder is required: without the rudder column there is no design.
    no_rudder = LabelledArray(derivatives.values[:, :-1], ROWS, COLS[:-1])
    offline = LateralController(vehicle, config)
    sampler = CoefficientSampler(vehicle, SAMPLER_CONFIG)
    expected: list[list[float]] = []

    namespace = '/' + unique('lateral')
    node = LateralControllerNode(context=context, namespace=namespace,
                                 parameter_overrides=overrides)
    probe = rclpy.create_node(unique('probe'), context=context, namespace=namespace)
    commands, diagnostics = [], []
    probe.create_subscription(JointState, 'lateral_command', commands.append,
                              QoSProfile(depth=100))
    probe.create_subscription(DiagnosticArray, '/diagnostics', diagnostics.append, 10)
    pubs = {'derivatives': probe.create_publisher(Float64MultiArray, 'derivatives', OUTPUT_QOS),
            'estimate_status': probe.create_publisher(DiagnosticStatus, 'estimate_status',
                                                      OUTPUT_QOS),
            'imu': probe.create_publisher(Imu, 'imu', 10),
            'odom': probe.create_publisher(Odometry, 'odom', 10)}
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(probe)

    def spin_until(predicate, timeout):
        end = time.monotonic() + timeout
        while not predicate() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        return predicate()

    def control_statuses():
        return [s for d in diagnostics for s in d.status
                if s.hardware_id.startswith(namespace) and s.name.endswith(': control')]

    def send(array, n_derivatives, stamp, first, last):
        pubs['derivatives'].publish(encode(array, rclpy_types()))
        # The node pairs the status with the latest derivatives: they must be there first.
        assert spin_until(lambda: node._counts['derivatives'] == n_derivatives, 5.0)
        pubs['estimate_status'].publish(_status(stamp))
        offline.update_derivatives(array, stamp, True)
        assert spin_until(lambda: node.controller.derivative_stamp == stamp, 5.0)
        for k in range(first, last):
            for kind, msg in _state_messages(k):
                pubs[kind].publish(to_rclpy(msg))
                for sample in sampler.add(kind, msg):
                    j = round((sample.stamp - T0) / 0.01)
                    out = offline.command(sample.stamp, P, _yaw_rate(j), AIRSPEED, density,
                                          ALPHA)
                    expected.append([out['aileron'], out['rudder']])
            spin_until(lambda: False, 0.005)     # keep the best-effort queues short
        assert spin_until(lambda: len(commands) >= len(expected), 5.0)

    try:
        assert spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()),
                          10.0)
        send(derivatives, 1, T0, 0, 10)
        n_valid = len(expected)
        send(no_rudder, 2, T0 + 0.1, 10, 20)
        seen = len(control_statuses())     # the next report follows the last command
        assert spin_until(lambda: len(control_statuses()) > seen, 3.0), 'no /diagnostics'
    finally:
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()

    assert len(commands) == len(expected) >= 18
    assert all(c.name == ['aileron', 'rudder'] and len(c.position) == 2 for c in commands)
    got = np.array([c.position for c in commands])
    # rtol: the node's α, airspeed and rates pass through the sampler's frame rotations and the
    # p̂, r̂ scaling (rounding ~1e-16), then the Newton design (converged to 1e-9 on its targets).
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)
    # The aileron channel against the design itself: the first command flies the fallback (no
    # time has passed for the gains to move), then K_p·p with the designed K_p, then the fallback
    # again once Cn/rudder is missing. Same rtol reason as above.
    model = LateralModel.from_derivatives(derivatives, airspeed=AIRSPEED, density=density,
                                          vehicle=vehicle, alpha=ALPHA)
    design = place_lateral(lateral_loop(model, config.actuator, config.yaw_washout), model,
                           config.roll_time_constant, config.dutch_roll_damping).gains
    assert abs(design.k_p) < config.gain_limit.k_p        # not saturated: K_p is the design's
    np.testing.assert_allclose(got[0, 0], FALLBACK_GAINS.k_p * P, rtol=1e-9)
    np.testing.assert_allclose(got[1:n_valid, 0], design.k_p * P, rtol=1e-9)
    np.testing.assert_allclose(got[n_valid:, 0], FALLBACK_GAINS.k_p * P, rtol=1e-9)
    assert np.any(np.abs(got[:, 1]) > 1e-4)                # the rudder channel is exercised
    control = control_statuses()[-1]
    assert control.message == 'fallback: derivatives unusable: derivatives lack Cn/rudder'
    values = {kv.key: kv.value for kv in control.values}
    assert (values['mode'], values['k_p'], values['k_r']) == (
        'fallback', f'{FALLBACK_GAINS.k_p:.5f}', f'{FALLBACK_GAINS.k_r:.5f}')
    assert values['scheduled k_p'] == '-'


@pytest.mark.parametrize('name, value, match', [
    ('dutch_roll_damping', 1.0, r'dutch_roll_damping: must be within \[0.05, 0.99\], got 1.0'),
    ('yaw_washout', 0.0, r'^yaw_washout must be > 0, got 0.0$'),
    ('fallback.k_r', 0.9, r'^fallback.k_r must be within ±gain_limit.k_r = 0.5, got 0.9$'),
])
def test_a_bad_parameter_is_refused_at_start_up_naming_it(context, vehicle_file, name, value,
                                                          match):
    overrides = _vehicle_parameters(load_vehicle(vehicle_file)) + [Parameter(name, value=value)]
    with pytest.raises(ConfigError, match=match):
        LateralControllerNode(context=context, parameter_overrides=overrides)
