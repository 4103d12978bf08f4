"""Inverse kinematics against hand-computed cases, in REP-103 (FLU) and aerospace (FRD) frames."""

import math

import numpy as np
import pytest

from aero_sysid.sampling import kinematics
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig
from aero_sysid.sampling.vehicle import Vehicle

from flight_messages import AnalyticFlight, controls, imu, NS, odom, thrust

# Round numbers so every expected value below can be checked on paper.
V = Vehicle(mass=10.0, ixx=2.0, iyy=3.0, izz=4.0, ixz=0.5, wing_area=2.0, chord=0.5, span=4.0,
            air_density=1.2)
G = 9.80665
ALPHA = math.radians(5.0)
AIRSPEED = 20.0
QBAR = 0.5 * 1.2 * 20.0 ** 2          # 240 Pa; q̄S = 480 N
LIFT = V.mass * G                     # level flight: lift = weight = 98.0665 N
DRAG = 9.6                            # N, so CD = 0.02
ALL = ('CL', 'CD', 'Cm', 'CY', 'Cl', 'Cn')
INPUTS = ('alpha', 'beta', 'airspeed', 'q_hat', 'p_hat', 'r_hat', 'alpha_dot_hat', 'elevator',
          'throttle')


def level_flight_flu() -> tuple[list[float], list[float]]:
    """Air velocity and specific force in base_link FLU for level flight at 5 deg alpha.

    Body FRD velocity (V cos a, 0, V sin a) is FLU (V cos a, 0, -V sin a). Lift is along -z of the
    stability axes and drag along -x; in FRD body axes that is
    X = L sin a - D cos a, Z = -L cos a - D sin a, and FLU flips z.
    """
    velocity = [AIRSPEED * math.cos(ALPHA), 0.0, -AIRSPEED * math.sin(ALPHA)]
    fx = (LIFT * math.sin(ALPHA) - DRAG * math.cos(ALPHA)) / V.mass
    fz_frd = (-LIFT * math.cos(ALPHA) - DRAG * math.sin(ALPHA)) / V.mass
    return velocity, [fx, 0.0, -fz_frd]


def feed(sampler: CoefficientSampler, n: int, rates_flu, force_flu, velocity_flu,
         wrench=None, period: float = 0.01) -> list:
    """Feed n identically stamped imu/odom/controls(/thrust) sets; rates may depend on t."""
    out = []
    for k in range(n):
        t_ns = NS + int(round(k * period * NS))
        t = k * period
        rates = rates_flu(t) if callable(rates_flu) else rates_flu
        out += sampler.add('imu', imu(t_ns, rates, force_flu))
        out += sampler.add('odom', odom(t_ns, velocity_flu))
        out += sampler.add('controls', controls(t_ns, ['elevator', 'throttle'], [-0.03, 0.6]))
        if wrench is not None:
            out += sampler.add('thrust', thrust(t_ns, *wrench))
    return out + sampler.flush()


@pytest.mark.parametrize('mode', ['causal', 'centred'])
def test_level_flight_in_flu_gives_hand_computed_cl_cd_alpha(mode):
    velocity, force = level_flight_flu()
    config = SamplerConfig(inputs=INPUTS, coefficients=ALL, differentiator=mode)
    samples = feed(CoefficientSampler(V, config), 20, [0.0, 0.0, 0.0], force, velocity)
    assert len(samples) > 5
    for s in samples:
        np.testing.assert_allclose(s.inputs[:3], [ALPHA, 0.0, AIRSPEED], atol=1e-12)
        np.testing.assert_allclose(s.inputs[7:], [-0.03, 0.6])
        # CL = 98.0665 / 480, CD = 9.6 / 480; no rates, so no moments and no side force.
        np.testing.assert_allclose(s.coefficients, [0.2043052083, 0.02, 0, 0, 0, 0], atol=1e-9)


def test_at_rest_level_accelerometer_reads_up_and_gives_positive_cl():
    # Level, alpha 0: the accelerometer reads +g on FLU z; lift = weight.
    samples = feed(CoefficientSampler(V, SamplerConfig(differentiator='centred')), 12,
                   [0.0, 0.0, 0.0], [0.0, 0.0, G], [AIRSPEED, 0.0, 0.0])
    assert samples
    np.testing.assert_allclose(samples[0].coefficients, [V.mass * G / 480.0, 0.0, 0.0],
                               atol=1e-12)


def test_sideslip_and_rate_signs_from_flu():
    # Moving left in FLU (+y) is moving left in FRD (v < 0): negative sideslip. FLU yaw rate +z
    # (nose left) is FRD r < 0; FLU pitch rate +y (nose down) is FRD q < 0.
    velocity = [20.0, 2.0, 0.0]
    config = SamplerConfig(inputs=INPUTS, coefficients=ALL, differentiator='centred')
    samples = feed(CoefficientSampler(V, config), 12, [0.1, 0.2, 0.4], [0.0, 0.0, G], velocity)
    vt = math.hypot(20.0, 2.0)
    alpha, beta, airspeed, q_hat, p_hat, r_hat = samples[0].inputs[:6]
    assert beta == pytest.approx(-math.asin(2.0 / vt))
    assert airspeed == pytest.approx(vt)
    assert q_hat == pytest.approx(-0.2 * 0.5 / (2 * vt))
    assert p_hat == pytest.approx(0.1 * 4.0 / (2 * vt))
    assert r_hat == pytest.approx(-0.4 * 4.0 / (2 * vt))


@pytest.mark.parametrize('mode', ['causal', 'centred'])
def test_pure_pitch_acceleration_gives_cm(mode):
    # FRD q = 2 t (nose-up acceleration 2 rad/s²) is FLU angular_velocity.y = -2 t. A ramp is
    # differentiated exactly; M = Iyy q̇ = 6 N·m, Cm = 6 / (q̄ S c̄) = 6 / 240 = 0.025.
    velocity, force = level_flight_flu()
    samples = feed(CoefficientSampler(V, SamplerConfig(differentiator=mode)), 15,
                   lambda t: [0.0, -2.0 * t, 0.0], force, velocity)
    assert samples
    for s in samples:
        assert s.coefficients[2] == pytest.approx(0.025, abs=1e-9)


def test_inertia_coupling_terms_by_hand():
    # Steady p = 1, q = 0, r = 0.5 rad/s: M = -(Izz - Ixx) p r - Ixz (r² - p²)
    # = -(2)(0.5) - 0.5 (0.25 - 1) = -1 + 0.375 = -0.625 N·m.
    # L = -Ixz p q + (Izz - Iyy) q r = 0; N = Ixz q r + (Iyy - Ixx) p q = 0.
    moment = kinematics.rigid_body_moment(V, np.array([[1.0, 0.0, 0.5]]), np.zeros((1, 3)))
    np.testing.assert_allclose(moment, [[0.0, -0.625, 0.0]], atol=1e-15)
    # Roll acceleration alone: L = Ixx ṗ, N = -Ixz ṗ (the product of inertia couples it to yaw).
    moment = kinematics.rigid_body_moment(V, np.zeros((1, 3)), np.array([[3.0, 0.0, 0.0]]))
    np.testing.assert_allclose(moment, [[6.0, 0.0, -1.5]], atol=1e-15)
    # p = 1, q = 2: L = -Ixz p q = -1, M = -Ixz (0 - p²) = 0.5, N = (Iyy - Ixx) p q = 2.
    moment = kinematics.rigid_body_moment(V, np.array([[1.0, 2.0, 0.0]]), np.zeros((1, 3)))
    np.testing.assert_allclose(moment, [[-1.0, 0.5, 2.0]], atol=1e-15)


def test_moment_matches_euler_equations_in_matrix_form():
    # Independent form: I ω̇ + ω × (I ω) with the inertia matrix written out.
    rng = np.random.default_rng(3)
    rates, rates_dot = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    inertia = np.array([[V.ixx, 0, -V.ixz], [0, V.iyy, 0], [-V.ixz, 0, V.izz]])
    expected = rates_dot @ inertia.T + np.cross(rates, rates @ inertia.T)
    np.testing.assert_allclose(kinematics.rigid_body_moment(V, rates, rates_dot), expected,
                               atol=1e-12)


def test_roll_and_yaw_coefficients_by_hand():
    moment = np.array([[6.0, 0.0, -1.5]])
    c = kinematics.coefficients(('Cl', 'Cn', 'Cm'), V, force=np.zeros((1, 3)), moment=moment,
                                alpha=np.zeros(1), dynamic_pressure=np.array([QBAR]))
    # Cl = 6 / (240 · 2 · 4) = 0.003125, Cn = -1.5 / 1920.
    np.testing.assert_allclose(c, [[0.003125, -1.5 / 1920.0, 0.0]], atol=1e-15)


@pytest.mark.parametrize('mode', ['causal', 'centred'])
def test_thrust_is_subtracted(mode):
    # A 20 N forward thrust and a 1.2 N·m nose-up propulsive moment (FLU torque y = -1.2) are in
    # the accelerometer reading and the (zero) net moment; subtracting them leaves drag
    # 9.6 N and an aerodynamic moment of -1.2 N·m: CD = 0.02, Cm = -1.2 / 240 = -0.005.
    velocity, force = level_flight_flu()
    force = [force[0] + 20.0 / V.mass, force[1], force[2]]
    wrench = ([20.0, 0.0, 0.0], [0.0, -1.2, 0.0])
    config = SamplerConfig(differentiator=mode, use_thrust=True)
    samples = feed(CoefficientSampler(V, config), 15, [0.0, 0.0, 0.0], force, velocity, wrench)
    assert samples
    for s in samples:
        np.testing.assert_allclose(s.coefficients, [0.2043052083, 0.02, -0.005], atol=1e-9)
    # Without the thrust topic the same data gives the net coefficients (thrust cancels drag).
    net = feed(CoefficientSampler(V, SamplerConfig(differentiator=mode, use_thrust=False)), 15,
               [0.0, 0.0, 0.0], force, velocity)
    assert net[0].coefficients[1] == pytest.approx(0.02 - 20.0 * math.cos(ALPHA) / 480.0)


def test_air_data_in_frd():
    airspeed, alpha, beta = kinematics.air_data(np.array([[3.0, 0.0, 4.0], [0.0, 5.0, 0.0],
                                                          [0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(airspeed, [5.0, 5.0, 0.0])
    np.testing.assert_allclose(alpha, [math.atan2(4.0, 3.0), 0.0, 0.0])
    np.testing.assert_allclose(beta, [0.0, math.pi / 2, 0.0])


def test_density_from_isa_when_vehicle_has_none():
    # 0.0 air density: ISA at the odometry altitude (1.225 kg/m³ at sea level).
    isa = Vehicle(**{**V.to_parameters(), 'air_density': 0.0})
    sampler = CoefficientSampler(isa, SamplerConfig(differentiator='centred'))
    out = []
    for k in range(12):
        t_ns = NS + k * 10_000_000
        out += sampler.add('imu', imu(t_ns, [0, 0, 0], [0.0, 0.0, G]))
        out += sampler.add('odom', odom(t_ns, [20.0, 0.0, 0.0], altitude=0.0))
        out += sampler.add('controls', controls(t_ns, ['elevator', 'throttle'], [0.0, 0.5]))
    assert out[0].coefficients[0] == pytest.approx(V.mass * G / (0.5 * 1.225 * 400 * 2.0))


def test_model_inputs_need_alpha_dot_only_when_asked():
    args = dict(airspeed=np.array([20.0]), alpha=np.array([0.1]), beta=np.zeros(1),
                rates=np.zeros((1, 3)))
    assert kinematics.model_inputs(('alpha',), V, **args).shape == (1, 1)
    with pytest.raises(KeyError, match='alpha_dot'):
        kinematics.model_inputs(('alpha_dot_hat',), V, **args)
    with pytest.raises(KeyError, match='elevator'):
        kinematics.model_inputs(('elevator',), V, **args)


def test_rclpy_messages_give_the_same_samples_as_rosbags_messages():
    # Duck typing: rclpy message classes (no rclpy.init needed) carry the same attribute names.
    from geometry_msgs.msg import WrenchStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu, JointState

    def to_rclpy(kind, msg):
        classes = {'imu': Imu, 'odom': Odometry, 'controls': JointState, 'thrust': WrenchStamped}
        out = classes[kind]()
        out.header.stamp.sec = int(msg.header.stamp.sec)
        out.header.stamp.nanosec = int(msg.header.stamp.nanosec)
        if kind == 'imu':
            for field in ('angular_velocity', 'linear_acceleration'):
                for axis in 'xyz':
                    setattr(getattr(out, field), axis, getattr(getattr(msg, field), axis))
        elif kind == 'odom':
            for axis in 'xyzw':
                setattr(out.pose.pose.orientation, axis, getattr(msg.pose.pose.orientation, axis))
            out.pose.pose.position.z = msg.pose.pose.position.z
            for axis in 'xyz':
                setattr(out.twist.twist.linear, axis, getattr(msg.twist.twist.linear, axis))
        elif kind == 'controls':
            out.name = list(msg.name)
            out.position = [float(p) for p in msg.position]
        else:
            for field in ('force', 'torque'):
                for axis in 'xyz':
                    setattr(getattr(out.wrench, field), axis,
                            getattr(getattr(msg.wrench, field), axis))
        return out

    messages = AnalyticFlight().messages({'imu': 0.01, 'odom': 0.02, 'controls': 0.05,
                                          'thrust': 0.02}, 0.5)
    results = []
    for convert in (lambda kind, msg: msg, to_rclpy):
        sampler = CoefficientSampler(V, SamplerConfig(use_thrust=True))
        results.append([s for kind, _, msg in messages
                        for s in sampler.add(kind, convert(kind, msg))])
    assert len(results[0]) > 30 and len(results[0]) == len(results[1])
    for a, b in zip(*results):
        assert a.stamp == b.stamp and np.array_equal(a.coefficients, b.coefficients)
