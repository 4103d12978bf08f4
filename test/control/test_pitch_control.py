"""The pitch controller: gain design, limits, fallback, the closed loop in the simulator, the node.

- Design: with the RPV's exact derivatives at trim, the closed loop built here by hand from the
  vehicle constants has exactly the target poles (two-state; and with servo, delay and washout),
  and the simulator's own linearisation agrees.
- Rate limits, magnitude limits, fallback reasons and the blend back, on a synthetic clock.
- Closed loop in the simulator: a doublet flown with the controller shows the designed
  short-period damping within 10 % (exact derivatives, and a network trained on the shipped
  baseline flight evaluated live through the estimator's code path); derivatives going invalid
  or stale mid-flight fall back to the fixed gains and blend back.
- The node: derivatives, estimate_status and state messages in, control_command out.
"""

from dataclasses import replace
import math
from pathlib import Path
import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import Odometry
import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray

from aero_sysid.control.pitch_control import (
    Actuator,
    BLENDING,
    DesignError,
    FALLBACK,
    Gains,
    loop_model,
    PitchControlConfig,
    PitchController,
    place_short_period,
    SCHEDULED,
    ShortPeriodModel,
)
from aero_sysid.errors import ConfigError
from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.messages.arrays import encode, LabelledArray
from aero_sysid.nodes.controller_node import ControllerNode, SAMPLER_CONFIG
from aero_sysid.nodes.message_types import rclpy_types, to_rclpy
from aero_sysid.nodes.qos import OUTPUT_QOS
from aero_sysid.parameters import (
    node_values,
    sampler_config_from,
    SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.sampler import CoefficientSampler, sample_bag
from aero_sysid.sim.aerodynamics import COEFFICIENT_NAMES, INPUT_NAMES, RpvAerodynamics
from aero_sysid.sim.aircraft import Aircraft
from aero_sysid.sim.flight import simulate
from aero_sysid.sim.trim import linearise, trim
from aero_sysid.studies.closed_loop import (
    model_derivatives,
    pitch_hook,
    plot_doublet,
    short_period_mode,
    simulator_actuator,
    truth_derivatives,
)

from flight_messages import imu, odom
from ros_helpers import BIN, GraphProbe, interrupt, start, unique, wait_for

REPO = Path(__file__).resolve().parents[2]
PARAMS = REPO / 'config' / 'rpv.yaml'
BASELINE = REPO / 'bags' / 'baseline_noisy'
AIRSPEED, ALTITUDE = 23.0, 150.0
RATE = 50.0                              # Hz, controller rate in the simulator
# Targets: ζ 0.9 against the open loop's 0.70, at a stiffer (10 rad/s) and a softer (6 rad/s,
# static stability relaxed) short period than its 8.85 rad/s. Gains: K_α -0.15 and -0.39,
# |K_q| < 0.04 s, so a 0.03 rad doublet moves the elevator by under 3° from trim (servo range
# ±25°); both targets are at most a third of the 30 rad/s servo bandwidth.
TARGETS = [(10.0, 0.9), (6.0, 0.9)]
DOUBLET = ['trim:duration=1.5', 'doublet:amplitude=0.03,pulse=0.3,delay=0,settle=3']
FREE = (2.3, 2.0)                        # s: the free response after the doublet (ends 2.2 s)


@pytest.fixture(scope='module')
def at_trim(vehicle):
    """The trim point, its exact Jacobian (labelled) and the density there."""
    aircraft = Aircraft(vehicle)
    point = trim(aircraft, AIRSPEED, ALTITUDE)
    _, loads = aircraft.evaluate(point.state, point.controls)
    jacobian = LabelledArray(aircraft.aero.jacobian(np.array(loads.inputs)), COEFFICIENT_NAMES,
                             INPUT_NAMES)
    return {'aircraft': aircraft, 'point': point, 'jacobian': jacobian,
            'density': float(vehicle.density(ALTITUDE))}


def _hand_matrices(vehicle, density):
    """A, B of (α, q) from the aerodynamic constants (α = 3° is on the linear lift curve)."""
    aero = RpvAerodynamics()
    qs = 0.5 * density * AIRSPEED ** 2 * vehicle.wing_area
    k = vehicle.chord / (2.0 * AIRSPEED)
    za = -qs * aero.cl_alpha / (vehicle.mass * AIRSPEED)
    zq = -qs * aero.cl_q * k / (vehicle.mass * AIRSPEED)
    zad = -qs * aero.cl_alpha_dot * k / (vehicle.mass * AIRSPEED)
    zde = -qs * aero.cl_elevator / (vehicle.mass * AIRSPEED)
    moment = qs * vehicle.chord / vehicle.iyy
    ma, mq = moment * aero.cm_alpha, moment * aero.cm_q * k
    mad, mde = moment * aero.cm_alpha_dot * k, moment * aero.cm_elevator
    # α̇ = (za α + (1 + zq) q + zde δ) / (1 - zad); q̇ = ma α + mq q + mad α̇ + mde δ.
    r = np.array([za, 1.0 + zq, zde]) / (1.0 - zad)
    a = np.array([[r[0], r[1]], [ma + mad * r[0], mq + mad * r[1]]])
    return a, np.array([r[2], mde + mad * r[2]])


def _pair(frequency, damping):
    return np.sort_complex(np.roots([1.0, 2.0 * damping * frequency, frequency ** 2]))


def _model(at_trim, vehicle):
    return ShortPeriodModel.from_derivatives(at_trim['jacobian'], airspeed=AIRSPEED,
                                             density=at_trim['density'], vehicle=vehicle)


# --- design --------------------------------------------------------------------------------


def test_short_period_model_is_the_dimensional_two_state_model(at_trim, vehicle):
    a, b = _model(at_trim, vehicle).matrices()
    a_hand, b_hand = _hand_matrices(vehicle, at_trim['density'])
    np.testing.assert_allclose(a, a_hand, rtol=1e-12)
    np.testing.assert_allclose(b, b_hand, rtol=1e-12)
    # The open loop is the simulator's short period (8.85 rad/s, 0.70 from its linearisation).
    (pole,) = [e for e in np.linalg.eigvals(a) if e.imag > 0]
    assert abs(pole) == pytest.approx(8.83, abs=0.01)
    assert -pole.real / abs(pole) == pytest.approx(0.700, abs=0.001)


@pytest.mark.parametrize('frequency,damping', TARGETS + [(12.0, 0.7), (8.0, 1.3)])
def test_two_state_design_has_exactly_the_target_poles(at_trim, vehicle, frequency, damping):
    design = place_short_period(loop_model(_model(at_trim, vehicle)), frequency, damping)
    a, b = _hand_matrices(vehicle, at_trim['density'])
    closed = a + np.outer(b, [design.gains.k_alpha, design.gains.k_q])
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(closed)),
                               _pair(frequency, damping), rtol=1e-9)
    assert design.other.size == 0


@pytest.mark.parametrize('frequency,damping', TARGETS)
def test_design_with_servo_delay_and_washout_places_the_pair(at_trim, vehicle, frequency,
                                                             damping):
    servo_w, servo_z, delay, tau = 30.0, 0.8, 0.015, 5.0
    design = place_short_period(
        loop_model(_model(at_trim, vehicle), Actuator(servo_w, servo_z, delay), tau),
        frequency, damping)
    ka, kq = design.gains.k_alpha, design.gains.k_q
    # Built here: z = (α, q, δ, δ̇, x_d, α_ref); u = K_α (α - α_ref) + K_q q; the Padé output
    # x_d - u drives the servo; ẋ_d = -(2/T) x_d + (4/T) u; α̇_ref = (α - α_ref)/τ.
    a, b = _hand_matrices(vehicle, at_trim['density'])
    u = np.array([ka, kq, 0.0, 0.0, 0.0, -ka])
    m = np.zeros((6, 6))
    m[0:2, 0:2], m[0:2, 2] = a, b
    m[2, 3] = 1.0
    e = np.eye(6)
    m[3] = servo_w ** 2 * (e[4] - u - e[2]) - 2.0 * servo_z * servo_w * e[3]
    m[4] = -2.0 / delay * e[4] + 4.0 / delay * u
    m[5, 0], m[5, 5] = 1.0 / tau, -1.0 / tau
    poles = np.linalg.eigvals(m)
    for target in _pair(frequency, damping):
        assert np.min(np.abs(poles - target)) < 1e-7 * frequency
    rest = sorted(poles, key=lambda p: np.min(np.abs(p - _pair(frequency, damping))))[2:]
    np.testing.assert_allclose(np.sort_complex(rest), np.sort_complex(design.other), rtol=1e-7)
    assert np.all(design.other.real < 0.0)


def test_design_matches_the_simulator_linearisation(at_trim):
    """Signs and scalings against the full equations of motion (speed and height coupled)."""
    frequency, damping = TARGETS[0]
    aircraft, point = at_trim['aircraft'], at_trim['point']
    design = place_short_period(
        loop_model(_model(at_trim, aircraft.vehicle), Actuator(30.0, 0.8)), frequency, damping)
    names = ['u', 'w', 'q', 'theta', 'down', 'elevator', 'elevator_rate']
    a = linearise(aircraft, point).block(names)
    u0, w0 = point.state[3], point.state[5]
    d_alpha = np.array([-w0, u0, 0, 0, 0, 0, 0]) / (u0 ** 2 + w0 ** 2)
    command = design.gains.k_alpha * d_alpha + design.gains.k_q * np.eye(7)[2]
    a[6] += aircraft.actuators.servos[0].natural_frequency ** 2 * command
    poles = np.linalg.eigvals(a)
    pole = poles[np.argmin(np.abs(poles - _pair(frequency, damping)[1]))]
    assert abs(pole) == pytest.approx(frequency, rel=0.02)
    assert -pole.real / abs(pole) == pytest.approx(damping, rel=0.02)


def test_design_refuses_an_uncontrollable_model_and_an_unreachable_target(at_trim, vehicle):
    model = _model(at_trim, vehicle)
    dead = replace(model, z_elevator=0.0, m_elevator=0.0)
    with pytest.raises(DesignError, match='not controllable'):
        place_short_period(loop_model(dead), 10.0, 0.9)
    with pytest.raises(DesignError, match='not reachable with this actuator'):
        place_short_period(loop_model(model, Actuator(30.0, 0.8, 0.015)), 40.0, 0.9)


def test_missing_derivatives_are_named(at_trim, vehicle):
    j = at_trim['jacobian']
    keep = [c for c in j.cols if c != 'elevator']
    partial = LabelledArray(j.values[:, [j.cols.index(c) for c in keep]], j.rows, tuple(keep))
    with pytest.raises(ValueError, match='lack Cm/elevator'):
        ShortPeriodModel.from_derivatives(partial, airspeed=AIRSPEED, density=1.2,
                                          vehicle=vehicle)
    # Without the optional alpha_dot_hat column the design still runs (its terms are 0).
    network_like = LabelledArray(j.values[:, [j.cols.index(c) for c in ('alpha', 'q_hat',
                                                                         'elevator')]],
                                 j.rows, ('alpha', 'q_hat', 'elevator'))
    model = ShortPeriodModel.from_derivatives(network_like, airspeed=AIRSPEED, density=1.2,
                                              vehicle=vehicle)
    assert model.m_alpha_dot == model.z_alpha_dot == 0.0


# --- the controller on a synthetic clock ----------------------------------------------------

FAST = PitchControlConfig(gain_rate_limit=Gains(100.0, 100.0), blend_time=0.0)


def _step(controller, t, alpha=0.05, q=0.1):
    return controller.command(t, alpha, q, AIRSPEED, 1.2)


def _designed(derivatives, vehicle, config, density=1.2):
    model = ShortPeriodModel.from_derivatives(derivatives, airspeed=AIRSPEED, density=density,
                                              vehicle=vehicle)
    return place_short_period(loop_model(model, config.actuator, config.alpha_washout),
                              config.target_frequency, config.target_damping).gains


def _garbled(jacobian, **entries):
    values = jacobian.values.copy()
    for key, value in entries.items():
        row, col = key.split('__')
        values[jacobian.rows.index(row), jacobian.cols.index(col)] = value
    return LabelledArray(values, jacobian.rows, jacobian.cols)


def _sigma(jacobian, relative, **entries):
    """Standard deviations of ``jacobian``: ``relative`` × |value|, other ratios by entry."""
    ratio = np.full(jacobian.values.shape, relative)
    for key, value in entries.items():
        row, col = key.split('__')
        ratio[jacobian.rows.index(row), jacobian.cols.index(col)] = value
    return LabelledArray(ratio * np.abs(jacobian.values), jacobian.rows, jacobian.cols)


@pytest.mark.parametrize('sigma', ['small', 'unknown', 'at_limit'])
def test_derivatives_with_small_or_unknown_sigma_are_used(at_trim, vehicle, sigma):
    j = at_trim['jacobian']
    std = {'small': _sigma(j, 0.1), 'unknown': _sigma(j, math.nan),
           'at_limit': _sigma(j, FAST.max_relative_std)}[sigma]   # not above the limit
    controller = PitchController(vehicle, FAST)
    controller.update_derivatives(j, 1.0, True, '', std)
    _step(controller, 0.99)
    _step(controller, 1.0)
    assert controller.status.mode == SCHEDULED, controller.status.reason


@pytest.mark.parametrize('case,reason', [
    ('none', 'no derivatives yet'),
    ('flagged', 'derivatives invalid: outside the training envelope'),
    ('nan', 'derivatives invalid: non-finite derivatives'),
    ('unreadable', 'derivatives invalid: no readable derivatives'),
    ('stale', 'derivatives stale: 0.600 s old'),
    ('future', 'derivatives stamped 0.700 s after the command'),
    ('missing', 'derivatives unusable: derivatives lack Cm/q_hat'),
    ('sign', 'derivatives unusable: Cm/elevator = 0.5: expected < 0'),
    ('uncertain', 'derivatives uncertain: Cm/q_hat σ'),
])
def test_fallback_reasons(at_trim, vehicle, case, reason):
    j = at_trim['jacobian']
    controller = PitchController(vehicle, FAST)
    updates = {
        'flagged': (j, 1.0, False, 'outside the training envelope'),
        'nan': (_garbled(j, Cm__alpha=math.nan), 1.0, True, ''),
        'unreadable': (None, 1.0, True, ''),
        'stale': (j, 0.4, True, ''),
        'future': (j, 1.7, True, ''),
        'missing': (LabelledArray(j.values[:, :2], j.rows, j.cols[:2]), 1.0, True, ''),
        'sign': (_garbled(j, Cm__elevator=0.5), 1.0, True, ''),
        'uncertain': (j, 1.0, True, '', _sigma(j, 0.1, Cm__q_hat=0.6)),
    }
    if case in updates:
        controller.update_derivatives(*updates[case])
    for t in (0.99, 1.0):
        increment = _step(controller, t, q=0.1)
    s = controller.status
    assert (s.mode, s.scheduled, s.blend) == (FALLBACK, None, 0.0)
    assert s.reason.startswith(reason), s.reason
    assert s.gains == FAST.fallback
    assert increment == pytest.approx(FAST.fallback.k_q * 0.1, rel=1e-12)   # α held: no K_α


def test_gains_are_rate_limited_on_the_way_to_the_design(at_trim, vehicle):
    config = replace(PitchControlConfig(), blend_time=0.0)
    controller = PitchController(vehicle, config)
    designed = _designed(at_trim['jacobian'], vehicle, config).as_array()
    start, rate, dt = config.fallback.as_array(), config.gain_rate_limit.as_array(), 0.01
    history, modes = [], []
    for k in range(60):
        controller.update_derivatives(at_trim['jacobian'], k * dt)
        _step(controller, k * dt)
        history.append(controller.status.gains.as_array())
        modes.append(controller.status.mode)
    history = np.array(history)
    # Each gain walks at its rate limit from the fallback value until it reaches the design.
    expected = start + np.clip(designed - start, -rate * dt * np.arange(60)[:, None],
                               rate * dt * np.arange(60)[:, None])
    np.testing.assert_allclose(history, expected, atol=1e-12)
    settle = int(np.ceil(np.max(np.abs(designed - start) / (rate * dt))))
    assert settle == 30                                   # K_α: 0.15 at 0.5 /s = 0.3 s
    assert set(modes[:settle]) == {BLENDING} and set(modes[settle + 1:]) == {SCHEDULED}


def test_blend_back_after_recovery_is_smooth(at_trim, vehicle):
    config = replace(FAST, blend_time=0.5)
    controller = PitchController(vehicle, config)
    j, dt = at_trim['jacobian'], 0.01
    designed = _designed(at_trim['jacobian'], vehicle, config).as_array()
    fallback = config.fallback.as_array()
    t = 0.0
    for _ in range(60):                         # scheduled after the first blend
        controller.update_derivatives(j, t)
        _step(controller, t)
        t += dt
    assert controller.status.mode == SCHEDULED
    controller.update_derivatives(j, t, False, 'outside the training envelope')
    _step(controller, t)
    assert controller.status.mode == FALLBACK
    np.testing.assert_allclose(controller.status.gains.as_array(), fallback, atol=1e-12)
    for k in range(1, 61):                      # valid again: a linear blend over 0.5 s
        t += dt
        controller.update_derivatives(j, t)
        _step(controller, t)
        w = min(1.0, k * dt / config.blend_time)
        assert controller.status.blend == pytest.approx(w, abs=1e-12)
        np.testing.assert_allclose(controller.status.gains.as_array(),
                                   w * designed + (1 - w) * fallback, atol=1e-12)
    assert controller.status.mode == SCHEDULED


def test_command_sign_washout_and_limit(at_trim, vehicle):
    controller = PitchController(vehicle, FAST)
    controller.update_derivatives(at_trim['jacobian'], 0.0)
    _step(controller, 0.0, alpha=0.05, q=0.0)
    _step(controller, 0.01, alpha=0.05, q=0.0)
    gains = controller.status.gains
    assert gains == controller.status.scheduled and gains.k_q > 0.0
    # Nose-up pitch rate → positive (trailing-edge-down, nose-down) elevator.
    assert _step(controller, 0.02, alpha=0.05, q=0.2) == pytest.approx(gains.k_q * 0.2)
    # An α step: K_α Δα, then washed out with the time constant (α_ref follows α).
    tau, d_alpha = FAST.alpha_washout, 0.01
    for k in range(3, 300):
        t = 0.01 * k
        controller.update_derivatives(at_trim['jacobian'], t)
        increment = _step(controller, t, alpha=0.05 + d_alpha, q=0.0)
        assert increment == pytest.approx(gains.k_alpha * d_alpha * math.exp(-(t - 0.03) / tau)
                                          * math.exp(-0.01 / tau), rel=1e-9)
    # Bounded by max_increment.
    assert _step(controller, 3.0, q=100.0) == FAST.max_increment


@pytest.mark.parametrize('change,match', [
    ({'target_damping': 0.0}, 'target_damping must be > 0'),
    ({'fallback': Gains(0.9, 0.0)}, 'fallback.k_alpha must be within'),
    ({'gain_rate_limit': Gains(0.5, -1.0)}, 'gain_rate_limit.k_q must be > 0'),
    ({'stale_timeout': math.inf}, 'stale_timeout must be a finite number'),
])
def test_config_refuses_bad_values(change, match):
    with pytest.raises(ConfigError, match=match):
        replace(PitchControlConfig(), **change)
    with pytest.raises(ConfigError, match='actuator.delay must be'):
        Actuator(30.0, 0.8, -0.01)


# --- closed loop in the simulator -----------------------------------------------------------

shipped = pytest.mark.skipif(not (BASELINE / 'metadata.yaml').exists(),
                             reason='shipped bags not built (make bags)')


def _config(frequency, damping):
    return PitchControlConfig(target_frequency=frequency, target_damping=damping,
                              actuator=simulator_actuator(RATE))


def _fly(vehicle, source, config, manoeuvres=DOUBLET):
    """Simulate with the controller; also (t, status, increment) at every controller tick."""
    controller = PitchController(vehicle, config)
    hook = pitch_hook(controller, vehicle, source)
    ticks = []

    def observed(t, measured):
        command = hook(t, measured)
        ticks.append((t, controller.status, command['elevator']))
        return command
    return simulate(vehicle, manoeuvres, controller=observed, controller_rate=RATE), ticks


@pytest.fixture(scope='module')
def network(vehicle):
    """A small network trained on the shipped baseline flight as ``aero-sysid fit`` samples it."""
    values = node_values(PARAMS, 'sampler', VEHICLE_SPECS + SAMPLER_SPECS)
    samples = sample_bag(BASELINE, vehicle_from(values), sampler_config_from(values))
    model, _ = fit_model(samples, TrainingConfig(hidden=(16, 16), ensemble=1, max_epochs=300,
                                                 patience=50, seed=0))
    return model


@pytest.fixture(scope='module')
def open_loop(vehicle):
    return simulate(vehicle, DOUBLET)


@pytest.fixture(scope='module')
def flights(vehicle, request):
    """Closed-loop doublets by (source, target), flown on first use."""
    cache = {}

    def fly(source, target):
        if (source, target) not in cache:
            derivatives = (truth_derivatives(vehicle) if source == 'truth'
                           else model_derivatives(request.getfixturevalue('network'), vehicle))
            cache[source, target] = _fly(vehicle, derivatives, _config(*target))
        return cache[source, target]
    return fly


@pytest.mark.parametrize('target', TARGETS, ids=lambda t: f'{t[0]:g}rad_s')
@pytest.mark.parametrize('source', ['truth', pytest.param('network', marks=shipped)])
def test_closed_loop_doublet_shows_the_designed_short_period(flights, open_loop, source,
                                                             target):
    frequency, damping = target
    record, ticks = flights(source, target)
    # The target is clearly not the open loop's short period.
    open_frequency, open_damping = short_period_mode(open_loop, *FREE)
    assert open_frequency == pytest.approx(8.85, abs=0.05)
    assert abs(open_damping - damping) > 0.15
    # The derivatives were good all along: scheduled gains from the end of the blend on.
    assert {s.mode for t, s, _ in ticks if t >= 1.0} == {SCHEDULED}
    measured_frequency, measured_damping = short_period_mode(record, *FREE)
    print(f'\n[{source}, target {frequency:g} rad/s, {damping:g}] measured '
          f'{measured_frequency:.3f} rad/s, damping {measured_damping:.3f} '
          f'(open loop {open_frequency:.3f}, {open_damping:.3f})')
    assert measured_damping == pytest.approx(damping, rel=0.10)
    assert measured_frequency == pytest.approx(frequency, rel=0.10)
    if source == 'truth':      # exact derivatives: only the linearisation and Padé remain
        assert measured_damping == pytest.approx(damping, rel=0.02)
        assert measured_frequency == pytest.approx(frequency, rel=0.02)


FAULT_FLIGHT = ['trim:duration=1.5', 'doublet:amplitude=0.03,pulse=0.3,delay=0,settle=3.5',
                'trim:duration=1.4', 'doublet:amplitude=0.03,pulse=0.3,delay=0,settle=3']
FAULT = (1.0, 5.0)            # s: derivatives bad over this window
SECOND_FREE = (7.8, 2.0)      # s: free response after the second doublet (7.0 s to 7.7 s)


@pytest.mark.parametrize('fault', ['invalid', 'stale'])
def test_bad_derivatives_mid_flight_fall_back_safely_and_blend_back(vehicle, at_trim, fault):
    truth = truth_derivatives(vehicle)

    def source(t, measured):
        estimate = truth(t, measured)
        if not FAULT[0] <= t < FAULT[1]:
            return estimate
        if fault == 'stale':
            return None                   # the estimator went silent
        # Flagged invalid and wrong (elevator reversed): must not be used.
        return _garbled(estimate[0], Cm__elevator=1.0), False, 'outside the training envelope'

    frequency, damping = TARGETS[0]
    config = _config(frequency, damping)
    record, ticks = _fly(vehicle, source, config, FAULT_FLIGHT)
    t = np.array([tick[0] for tick in ticks])
    gains = np.array([tick[1].gains.as_array() for tick in ticks])
    increments = np.array([tick[2] for tick in ticks])
    modes = [tick[1].mode for tick in ticks]
    fallback, scheduled = config.fallback.as_array(), ticks[40][1].scheduled.as_array()
    # Gains never move faster than their rate limits, in either direction.
    assert np.all(np.abs(np.diff(gains, axis=0))
                  <= config.gain_rate_limit.as_array() / RATE + 1e-12)
    # Fallback from the first bad tick (after stale_timeout when silent), and its reason.
    lost = FAULT[0] + (config.stale_timeout + 1e-9 if fault == 'stale' else 0.0)
    bad = (t >= lost) & (t < FAULT[1])
    assert {modes[i] for i in np.flatnonzero(bad)} == {FALLBACK}
    assert ticks[np.flatnonzero(bad)[0]][1].reason.startswith(
        'derivatives stale' if fault == 'stale' else 'derivatives invalid: outside')
    ramp = np.max(np.abs(scheduled - fallback) / config.gain_rate_limit.as_array())
    np.testing.assert_allclose(gains[bad & (t > lost + ramp + 0.02)], fallback[None].repeat(
        np.sum(bad & (t > lost + ramp + 0.02)), 0), atol=1e-12)
    # The first doublet, flown on the fallback gains: the short period the loop model predicts
    # for them (a mild pitch damper), stable and settled before the derivatives return.
    model = _model(at_trim, vehicle)
    loop = loop_model(model, config.actuator, config.alpha_washout)
    predicted = [p for p in np.linalg.eigvals(loop.closed_loop(config.fallback))
                 if p.imag > 0 and 2.0 < abs(p) < 20.0]
    fallback_frequency, fallback_damping = short_period_mode(record, *FREE)
    assert fallback_damping == pytest.approx(-predicted[0].real / abs(predicted[0]), rel=0.03)
    assert fallback_frequency == pytest.approx(abs(predicted[0]), rel=0.03)
    q = record.states[:, 11]
    assert np.abs(q[(record.time > 4.3) & (record.time < 5.0)]).max() < 0.02 * np.abs(q).max()
    # Back: a smooth blend to the scheduled gains, no step in the elevator, the target again.
    back = t >= FAULT[1]
    assert modes[np.flatnonzero(back)[0]] == BLENDING
    assert {modes[i] for i in np.flatnonzero(t >= 6.5)} == {SCHEDULED}
    assert np.abs(np.diff(increments[back & (t < 7.0)])).max() < math.radians(0.01)
    measured_frequency, measured_damping = short_period_mode(record, *SECOND_FREE)
    assert measured_damping == pytest.approx(damping, rel=0.10)
    assert measured_frequency == pytest.approx(frequency, rel=0.10)


@shipped
def test_plot_doublet_writes_the_comparison_figure(flights, open_loop, tmp_path):
    target = TARGETS[0]
    path = tmp_path / 'pitch_doublet.png'
    plot_doublet({'open loop': open_loop,
                  'network derivatives': flights('network', target)[0],
                  'truth derivatives': flights('truth', target)[0]}, path)
    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 20_000


# --- the node -------------------------------------------------------------------------------

ESTIMATOR_LAYOUT = (('CL', 'CD', 'Cm'), ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle'))
NODE_ALPHA, NODE_Q, T0 = 0.05, 0.1, 100.0        # rad, rad/s (nose up), s


def _estimator_derivatives(jacobian):
    """The truth Jacobian in the estimator's default layout (no alpha_dot_hat column)."""
    rows, cols = ESTIMATOR_LAYOUT
    values = jacobian.values[np.ix_([jacobian.rows.index(r) for r in rows],
                                    [jacobian.cols.index(c) for c in cols])]
    return LabelledArray(values, rows, cols)


def _status(stamp, valid, message):
    """An estimate_status as the estimator publishes it."""
    level = DiagnosticStatus.OK if valid else DiagnosticStatus.WARN
    return DiagnosticStatus(level=level, name='estimate', message=message, values=[
        KeyValue(key='stamp', value=f'{stamp:.9f}'),
        KeyValue(key='valid', value='true' if valid else 'false'),
        KeyValue(key='model_version', value='1')])


def _state_messages(k):
    """The imu and odom messages (rosbags) at T0 + k·10 ms: level flight, pitching up at q."""
    t_ns = int(round((T0 + 0.01 * k) * 1e9))
    velocity = (AIRSPEED * math.cos(NODE_ALPHA), 0.0, -AIRSPEED * math.sin(NODE_ALPHA))  # FLU
    return [('imu', imu(t_ns, (0.0, -NODE_Q, 0.0), (0.0, 0.0, 9.81))),
            ('odom', odom(t_ns, velocity, altitude=ALTITUDE))]


class _Graph:
    """The controller node and a probe in one context, spun by a background thread."""

    def __init__(self, vehicle, overrides):
        self.namespace = '/' + unique('pitch')
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = ControllerNode(context=self.context, namespace=self.namespace,
                                   parameter_overrides=overrides)
        self.probe = rclpy.create_node(unique('probe'), context=self.context,
                                       namespace=self.namespace)
        self.commands, self.diagnostics = [], []
        self.probe.create_subscription(JointState, 'control_command', self.commands.append,
                                       QoSProfile(depth=100))
        self.probe.create_subscription(DiagnosticArray, '/diagnostics', self.diagnostics.append,
                                       10)
        self.pubs = {
            'derivatives': self.probe.create_publisher(Float64MultiArray, 'derivatives',
                                                       OUTPUT_QOS),
            'estimate_status': self.probe.create_publisher(DiagnosticStatus, 'estimate_status',
                                                           OUTPUT_QOS),
            'imu': self.probe.create_publisher(Imu, 'imu', 10),
            'odom': self.probe.create_publisher(Odometry, 'odom', 10)}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def control_statuses(self):
        return [s for d in self.diagnostics for s in d.status
                if s.hardware_id.startswith(self.namespace) and s.name.endswith(': control')]

    def close(self):
        self._stop.set()
        self._thread.join()
        self.executor.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.mark.ros
def test_controller_node_commands_from_the_live_derivatives(at_trim, vehicle):
    overrides = [Parameter(f'vehicle.{k}', value=v) for k, v in vehicle.to_parameters().items()]
    overrides += [Parameter('blend_time', value=0.0),
                  Parameter('gain_rate_limit.k_alpha', value=100.0),
                  Parameter('gain_rate_limit.k_q', value=100.0)]
    config = replace(FAST, actuator=PitchControlConfig().actuator)   # the node's parameters
    density = float(vehicle.density(ALTITUDE))
    derivatives = _estimator_derivatives(at_trim['jacobian'])
    # The same messages through the core objects, for the expected commands.
    offline = PitchController(vehicle, config)
    sampler = CoefficientSampler(vehicle, SAMPLER_CONFIG)
    expected = []
    graph = _Graph(vehicle, overrides)

    def send(first, last, status):
        stamp = float(status.values[0].value)
        graph.pubs['derivatives'].publish(encode(derivatives, rclpy_types()))
        graph.pubs['estimate_status'].publish(status)
        offline.update_derivatives(derivatives, stamp, status.level == DiagnosticStatus.OK,
                                   status.message)
        assert wait_for(lambda: graph.node.controller.derivative_stamp == stamp, 5.0)
        for k in range(first, last):
            for kind, msg in _state_messages(k):
                graph.pubs[kind].publish(to_rclpy(msg))
                for sample in sampler.add(kind, msg):
                    expected.append(offline.command(sample.stamp, NODE_ALPHA, NODE_Q, AIRSPEED,
                                                    density))
        assert wait_for(lambda: len(graph.commands) >= len(expected), 5.0)

    try:
        assert wait_for(lambda: all(p.get_subscription_count() > 0
                                    for p in graph.pubs.values()), 10.0)
        send(0, 10, _status(T0, True, 'ok'))
        n_valid = len(expected)
        send(10, 20, _status(T0 + 0.1, False, 'outside the training envelope: alpha'))
        assert wait_for(lambda: graph.control_statuses(), 3.0), 'no /diagnostics'
    finally:
        graph.close()                  # a clean shutdown: no exception from any of it

    commands = graph.commands
    assert len(commands) == len(expected) >= 18
    assert all(c.name == ['elevator'] and len(c.position) == 1 for c in commands)
    got = np.array([c.position[0] for c in commands])
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-15)
    stamps = np.array([c.header.stamp.sec + 1e-9 * c.header.stamp.nanosec for c in commands])
    np.testing.assert_allclose(np.diff(stamps), 0.01, atol=1e-6)
    # Sign and size: a nose-up rate gives trailing-edge-down elevator, K_q q with the designed
    # K_q while the derivatives are valid (the first command still flies the fallback: no time
    # has passed for the gains to move), the fallback K_q once they are flagged invalid.
    design = _designed(derivatives, vehicle, config, density)
    assert np.all(got > 0.0)
    np.testing.assert_allclose(got[0], FAST.fallback.k_q * NODE_Q, rtol=1e-9)
    np.testing.assert_allclose(got[1:n_valid], design.k_q * NODE_Q, rtol=1e-9)
    np.testing.assert_allclose(got[n_valid:], FAST.fallback.k_q * NODE_Q, rtol=1e-9)
    control = graph.control_statuses()[-1]
    assert control.message.startswith('fallback: derivatives invalid: outside the training')
    values = {kv.key: kv.value for kv in control.values}
    assert (values['mode'], values['k_q']) == ('fallback', f'{FAST.fallback.k_q:.5f}')


@pytest.mark.ros
def test_controller_console_script_starts_stops_and_refuses_bad_parameters():
    name = unique('controller')
    probe = GraphProbe()
    proc = start([BIN / 'controller', '--ros-args', '--params-file', PARAMS,
                  '-r', f'__node:={name}'])
    try:
        assert wait_for(lambda: probe.node_ready(name), 15), 'controller never appeared'
    finally:
        code, _, err = interrupt(proc)
        probe.close()
    assert code == 0, err
    bad = start([BIN / 'controller', '--ros-args', '--params-file', PARAMS,
                 '-p', 'target_damping:=0.0', '-r', f'__node:={name}'])
    _, err = bad.communicate(timeout=30)
    assert bad.returncode == 1
    assert 'target_damping: must be within [0.05, 5], got 0.0' in err
