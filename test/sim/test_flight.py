"""Simulator dynamics: trim equilibrium, modes vs linearisation, excitations, turbulence, hooks."""

import math

import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.sampling.atmosphere import GRAVITY
from aero_sysid.sim import excitation
from aero_sysid.sim.aircraft import Aircraft
from aero_sysid.sim.flight import simulate, STEP
from aero_sysid.sim.sensors import noise_levels
from aero_sysid.sim.trim import linearise, trim
from aero_sysid.sim.turbulence import DrydenTurbulence


@pytest.fixture(scope='module')
def aircraft(vehicle):
    return Aircraft(vehicle)


@pytest.mark.parametrize('airspeed,gamma,wind', [
    (17.0, 0.0, (0.0, 0.0, 0.0)), (23.0, 0.0, (0.0, 0.0, 0.0)), (32.0, 0.0, (0.0, 0.0, 0.0)),
    (23.0, math.radians(3.0), (-2.0, 3.0, 0.0)),
])
def test_trim_is_a_true_equilibrium(aircraft, airspeed, gamma, wind):
    point = trim(aircraft, airspeed, 150.0, flight_path_angle=gamma, wind=wind)
    xdot = aircraft.derivative(point.state, point.controls, wind)
    # Every state derivative but the position rates vanishes (units: m/s², rad/s², 1/s, ...).
    assert np.max(np.abs(xdot[3:])) < 1e-6
    # The position moves with the air plus the wind: climb rate V sin(gamma).
    np.testing.assert_allclose(xdot[0:3], [airspeed * math.cos(gamma) + wind[0], wind[1],
                                           -airspeed * math.sin(gamma)], atol=1e-9)
    # An accelerometer at the CG in steady flight reads 1 g straight "up" the lift.
    _, loads = aircraft.evaluate(point.state, point.controls, wind)
    assert np.linalg.norm(loads.specific_force) == pytest.approx(GRAVITY, rel=1e-9)


def test_no_trim_below_the_stall(aircraft):
    with pytest.raises(ConfigError, match='trim: 11.0 m/s'):
        trim(aircraft, 11.0, 150.0)


def _modes(eigenvalues):
    """(natural frequency rad/s, damping) of the short period and the phugoid."""
    pairs = sorted((e for e in eigenvalues if e.imag > 1e-6), key=abs)
    return [(abs(e), -e.real / abs(e)) for e in (pairs[-1], pairs[0])]


def test_doublet_response_has_the_linearised_short_period_and_phugoid(vehicle):
    record = simulate(vehicle, ['trim:duration=1',
                                'doublet:amplitude=0.01,pulse=0.3,delay=0,settle=60'], seed=0)
    lin = linearise(record.aircraft, record.trim)
    longitudinal = ['u', 'w', 'q', 'theta', 'down']
    predicted = _modes(np.linalg.eigvals(lin.block(longitudinal)))
    # Measured: a linear map x[k+1] = Φ x[k] fitted by least squares to the free response
    # (from 0.6 s after the doublet, once the servo has settled), then λ = ln(eig Φ) / dt.
    _, theta, _ = frames.euler_from_attitude(frames.quaternion_to_matrix(record.states[:, 6:10]))
    x = np.stack([record.states[:, 3], record.states[:, 5], record.states[:, 11], theta,
                  record.states[:, 2]], -1)
    x = x - np.array([*record.trim.state[[3, 5, 11]], record.trim.theta, record.trim.state[2]])
    free = x[int(round(2.3 / STEP)):]
    phi = np.linalg.lstsq(free[:-1], free[1:], rcond=None)[0].T
    measured = _modes(np.log(np.linalg.eigvals(phi).astype(complex)) / STEP)
    for (w_pred, z_pred), (w_meas, z_meas) in zip(predicted, measured):
        assert w_meas == pytest.approx(w_pred, rel=0.01)
        assert z_meas == pytest.approx(z_pred, abs=0.005)
    (w_sp, z_sp), (w_ph, z_ph) = predicted
    assert 6.0 < w_sp < 14.0 and 0.4 < z_sp < 0.9      # a small UAV's short period
    assert 0.3 < w_ph < 0.8 and 0.0 < z_ph < 0.2       # and its lightly damped phugoid


@pytest.mark.parametrize('turbulence,tolerance', [('none', 1e-3), ('moderate', 1e-2)])
def test_recorded_alpha_dot_is_the_rate_of_the_recorded_alpha(vehicle, turbulence, tolerance):
    """The α̇ loop is solved exactly: α̇̂ matches differentiating α along the trajectory."""
    record = simulate(vehicle, ['3211:amplitude=0.05', 'multisine:duration=4'], seed=2,
                      turbulence=turbulence)
    alpha, speed = record.inputs[:, 0], record.inputs[:, 6]
    alpha_dot = record.inputs[:, 5] * 2.0 * speed / vehicle.chord
    error = np.gradient(alpha, STEP)[1:-1] - alpha_dot[1:-1]
    assert np.max(np.abs(error)) < tolerance * np.max(np.abs(alpha_dot))


def test_doublet_and_3211_have_their_shape():
    t = np.array([0.2, 0.7, 1.1, 1.6, 4.0])
    d = excitation.doublet(amplitude=0.05, pulse=0.5, delay=0.5, transition=0.1).increments(t)
    np.testing.assert_allclose(d[:, 0], [0.0, 0.05, -0.05, 0.0, 0.0], atol=1e-15)
    assert np.all(d[:, 1:] == 0.0)
    m = excitation.three_two_one_one(axis='throttle', amplitude=0.2, unit=1.0, delay=0.0,
                                     transition=0.0)
    np.testing.assert_allclose(m.increments(np.array([1.5, 4.0, 5.5, 6.5, 7.5]))[:, 3],
                               [0.2, -0.2, 0.2, -0.2, 0.0])
    assert m.duration == pytest.approx(7.0 + 4.0)


def test_multisines_are_orthogonal_peak_limited_and_seeded():
    def build(seed):
        return excitation.multisine(axes=('elevator', 'throttle'), amplitude=(0.05, 0.2),
                                    duration=10.0, fade=0.0, rng=np.random.default_rng(seed))
    t = np.arange(2000) * (10.0 / 2000)
    u = build(1).increments(t)
    e, th = u[:, 0], u[:, 3]
    assert abs(e @ th) < 1e-9 * np.linalg.norm(e) * np.linalg.norm(th)
    assert np.max(np.abs(e)) == pytest.approx(0.05, rel=0.01)
    assert np.max(np.abs(th)) == pytest.approx(0.2, rel=0.01)
    # Optimised phases beat a single sinusoid's relative peak factor of 1 only slightly for
    # few harmonics; they must at least beat the ~1.7 of random phases.
    assert excitation.relative_peak_factor(e) < 1.5
    np.testing.assert_array_equal(build(1).increments(t), u)


def test_manoeuvre_specs_parse_and_refuse_bad_parameters():
    rng = np.random.default_rng(0)
    m = excitation.parse_manoeuvre('throttle_steps:amplitude=0.2,levels=1+-1+0,dwell=2', rng)
    assert m.duration == 6.0
    with pytest.raises(ConfigError, match="doublet: bad parameter 'width=3'"):
        excitation.parse_manoeuvre('doublet:width=3', rng)
    with pytest.raises(ConfigError, match="manoeuvre 'loop' unknown"):
        excitation.parse_manoeuvre('loop', rng)
    with pytest.raises(ConfigError, match="axis 'flaps' unknown"):
        excitation.parse_manoeuvre('doublet:axis=flaps', rng)


def test_flights_reproduce_from_their_seed_and_noise_scales_one_realisation(vehicle):
    specs = ['multisine:duration=3']

    def fly(seed, noise):
        return simulate(vehicle, specs, seed=seed, noise=noise, turbulence='light')
    a, b, c = fly(5, 'realistic'), fly(5, 'realistic'), fly(6, 'realistic')
    for name in a.streams:
        for key in a.streams[name].data:
            np.testing.assert_array_equal(a.streams[name].data[key], b.streams[name].data[key])
    assert not np.array_equal(a.streams['imu'].data['angular_velocity'],
                              c.streams['imu'].data['angular_velocity'])
    clean, double = fly(5, 'none'), fly(5, 2.0)
    np.testing.assert_array_equal(clean.states, double.states)
    err1 = a.streams['controls'].data['position'] - clean.streams['controls'].data['position']
    err2 = double.streams['controls'].data['position'] - clean.streams['controls'].data['position']
    np.testing.assert_allclose(err2, 2.0 * err1, rtol=1e-9, atol=1e-15)
    assert noise_levels('realistic').gyro == pytest.approx(0.002)
    with pytest.raises(ConfigError, match='--noise'):
        noise_levels('loud')


@pytest.mark.parametrize('level', ['light', 'moderate'])
def test_dryden_gust_statistics_over_a_long_run(level):
    model = DrydenTurbulence.at(level, 23.0, 150.0, span=3.8)
    gusts = model.sample(200_000, 0.01, np.random.default_rng(42))      # 2000 s
    std = gusts.velocity[::2].std(axis=0)
    np.testing.assert_allclose(std, model.sigma, rtol=0.25)
    # MIL-F-8785C at 150 m (492 ft): sigma_w = 0.1·W20, sigma_u = sigma_w / 0.582^0.4.
    w20 = {'light': 15.0, 'moderate': 30.0}[level] * 0.514444
    assert model.sigma[2] == pytest.approx(0.1 * w20)
    assert model.sigma[0] == pytest.approx(0.1 * w20 / (0.177 + 0.000823 * 150 / 0.3048) ** 0.4)
    assert model.length[2] == pytest.approx(150.0)


def test_wind_shows_as_the_difference_of_ground_and_air_velocity(vehicle):
    record = simulate(vehicle, ['trim:duration=2'], turbulence='moderate', wind=(-2.0, 3.0, 0.0),
                      seed=1)
    air = record.streams['air_velocity']
    odom = record.streams['odom']
    np.testing.assert_array_equal(air.stamps_ns, odom.stamps_ns)
    # Ground − air velocity, rotated into ENU, is the wind at that instant.
    r = frames.quaternion_to_matrix(odom.data['orientation'])
    wind_enu = np.einsum('nij,nj->ni', r, odom.data['linear_velocity'] - air.data['velocity'])
    k = odom.stamps_ns // round(STEP * 1e9)
    np.testing.assert_allclose(wind_enu, frames.ned_to_enu(record.wind[k]), atol=1e-9)
    assert 'air_velocity' not in simulate(vehicle, ['trim:duration=1']).streams


def test_controller_hook_runs_at_its_rate_and_damps_the_short_period(vehicle):
    calls = []

    def damper(t, measured):
        calls.append(t)
        return {'elevator': 0.3 * measured.angular_velocity[1]}   # +q → nose-down elevator
    specs = ['doublet:amplitude=0.03,pulse=0.3,delay=0.2,settle=1.5']
    open_loop = simulate(vehicle, specs, seed=0)
    closed = simulate(vehicle, specs, seed=0, controller=damper)
    assert len(calls) == round(open_loop.duration * 50)
    np.testing.assert_allclose(np.diff(calls), 0.02)
    after = open_loop.time > 1.0
    assert np.abs(closed.states[after, 11]).max() < 0.8 * np.abs(open_loop.states[after, 11]).max()
    with pytest.raises(ConfigError, match="unknown control 'flap'"):
        simulate(vehicle, specs, controller=lambda t, m: {'flap': 0.1})
    with pytest.raises(ConfigError, match='controller_rate 30'):
        simulate(vehicle, specs, controller=damper, controller_rate=30.0)


def test_stall_flight_goes_beyond_cl_max_and_recovers(vehicle):
    record = simulate(vehicle, ['trim:duration=1', 'stall:approach=11', 'trim:duration=2'],
                      seed=3)
    alpha = record.inputs[:, 0]
    aero = record.aircraft.aero
    assert alpha.max() > aero.alpha_stall + math.radians(2.0)
    assert alpha[-1] < math.radians(8.0)
    # Past the break the lift slope is negative: the truth derivative says so.
    post = alpha > aero.alpha_stall + math.radians(0.5)
    assert np.all(record.truth.data['derivatives'][post[::2], 0, 0] < 0.0)
