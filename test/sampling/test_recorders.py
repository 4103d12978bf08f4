"""Real flight-test recorders, emulated (aero_sysid/sim/recorder.py), through the sampler.

10 Hz and 400 Hz rates with stamp jitter, an IMU off the CG, a boom vane, fuel burn (the mass
topic) and measured static air data; plus the unit pieces the sampler uses for them.
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from aero_sysid.errors import BagError, ConfigError, InvalidMessage
from aero_sysid.messages import records
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling import kinematics
from aero_sysid.sampling.atmosphere import isa_density
from aero_sysid.sampling.sampler import (
    offline_config,
    OFFLINE_DEFAULTS,
    sample_bag,
    SamplerConfig,
)
from aero_sysid.sampling.samples import FLAG_AIR_DATA, FLAG_MASS, FLAG_THRUST
from aero_sysid.sampling.vehicle import SensorGeometry
from aero_sysid.shipped import shipped_path
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.flight import simulate
from aero_sysid.sim.recorder import record, Recorder, RECORDERS

MANOEUVRES = ('trim:duration=1', '3211:amplitude=0.05,unit=0.3,settle=2',
              'multisine:axes=elevator+throttle,amplitude=0.05+0.15,duration=9,f_min=0.2,'
              'f_max=2')
OFFLINE = offline_config(SamplerConfig(), set())
CONFIG_FILE = shipped_path('config/rpv.yaml')
UNPLACED = dict(imu_position=(0.0, 0.0, 0.0), air_data_position=(0.0, 0.0, 0.0))


@pytest.fixture(scope='module')
def vehicle():
    return load_vehicle(CONFIG_FILE)


@pytest.fixture(scope='module')
def flight(vehicle):
    """A noise-free 14 s flight: the recorders' differences are then theirs alone."""
    return simulate(vehicle, MANOEUVRES, seed=1)


def _bag(flight, recorder, path, seed=2):
    write_bag(record(flight, recorder, seed=seed), path)
    return path


def _geometry(recorder):
    return SensorGeometry(recorder.imu_position, recorder.air_data_position, recorder.upwash)


def _ols(samples, coefficient):
    """Least-squares slopes of one coefficient on every input (with a constant)."""
    design = np.column_stack([np.ones(len(samples)), samples.inputs])
    slopes = np.linalg.lstsq(design, samples.coefficient(coefficient), rcond=None)[0][1:]
    return dict(zip(samples.input_names, slopes))


# --- the 10 Hz recorder ---------------------------------------------------------------------

def test_10hz_recorder_keeps_its_valid_samples(flight, vehicle, tmp_path):
    rec = RECORDERS['10hz']
    bag = _bag(flight, rec, tmp_path / 'rec10')
    counters = {}
    samples = sample_bag(bag, vehicle, OFFLINE, counters=counters, geometry=_geometry(rec))
    # Every IMU message is a valid sample here (airspeed, alpha within limits all flight):
    # the brief's target is 99 % kept; window 0.08 s -> 5 samples, gap 2.5 periods = 0.25 s.
    assert len(samples) >= 0.99 * counters['accepted_imu']
    # The 100 Hz settings in samples and seconds (window 11, max_gap 0.1 s) cannot bridge one
    # jittered 0.1 s step: nothing survives (measured: warmup 169, stale 66 of 235).
    with pytest.raises(BagError, match='no valid samples'):
        sample_bag(bag, vehicle, SamplerConfig())


def test_window_in_seconds_resolves_from_the_measured_rate():
    config = SamplerConfig(order=3, window_s=0.1, gap_periods=2.5)
    # 100 Hz: 0.1 s is 11 samples (the live default); 1 kHz: 101; 10 Hz: the order's minimum 5.
    assert config.resolved({'imu': 0.01, 'odom': 0.02}).window == 11
    assert config.resolved({'imu': 0.001}).window == 101
    assert config.resolved({'imu': 0.1}).window == 5
    # The gap follows the slowest aligned stream, never a held one (1 Hz air data).
    resolved = config.resolved({'imu': 0.0025, 'odom': 0.02, 'static_pressure': 1.0})
    assert resolved.max_gap == pytest.approx(0.05, rel=1e-12)   # 2.5 x 20 ms, exact arithmetic
    assert not resolved.needs_rates
    with pytest.raises(ConfigError, match='IMU rate is unknown'):
        config.resolved({'odom': 0.02})
    with pytest.raises(ConfigError, match='resolve them'):
        from aero_sysid.sampling.sampler import CoefficientSampler
        CoefficientSampler(load_vehicle(CONFIG_FILE), config)


def test_offline_defaults_keep_what_the_file_sets():
    base = SamplerConfig(differentiator='causal', window=9, max_gap=0.2)
    assert offline_config(base, set()) == replace(base, **OFFLINE_DEFAULTS)
    kept = offline_config(base, {'window', 'max_gap', 'differentiator'})
    # rpv.yaml-style files keep samples and seconds; the smoothing and roll-gust exposure
    # they do not set are on.
    assert kept == replace(base, smoothing_s=OFFLINE_DEFAULTS['smoothing_s'], roll_gust=True)
    assert offline_config(base, {'window', 'max_gap', 'differentiator', 'smoothing_s',
                                 'roll_gust'}) == base
    assert offline_config(base, {'window'}).window_s == 0.0
    assert offline_config(base, {'window'}).differentiator == 'centred'


# --- sensor placement -------------------------------------------------------------------------

@pytest.mark.parametrize('name', ['10hz', '400hz'])
def test_offset_imu_and_boom_vane_are_corrected(flight, vehicle, tmp_path, name):
    placed = RECORDERS[name]
    at_cg = replace(placed, **UNPLACED)
    # Same seed: the same stamps and jitter, so the flights differ by the placement alone.
    reference = sample_bag(_bag(flight, at_cg, tmp_path / 'cg'), vehicle, OFFLINE)
    bag = _bag(flight, placed, tmp_path / 'placed')
    corrected = sample_bag(bag, vehicle, OFFLINE, geometry=_geometry(placed))
    raw = sample_bag(bag, vehicle, OFFLINE)
    assert np.array_equal(corrected.stamps, reference.stamps)
    scale = reference.coefficients.std(axis=0)
    nrms = np.sqrt(np.mean((corrected.coefficients - reference.coefficients) ** 2, 0)) / scale
    nrms_raw = np.sqrt(np.mean((raw.coefficients - reference.coefficients) ** 2, 0)) / scale
    # The brief's target: within 10 % of the flight without offsets. What remains is the
    # differentiator's error in ω̇ × r (0.4 s windows at 10 Hz) and the vane's ω × r.
    assert np.all(nrms <= 0.10), nrms
    alpha = corrected.input_names.index('alpha')
    error = np.max(np.abs(corrected.inputs[:, alpha] - reference.inputs[:, alpha]))
    error_raw = np.max(np.abs(raw.inputs[:, alpha] - reference.inputs[:, alpha]))
    # The vane's ω × r is removed at the IMU stamps after the 50 Hz air data are interpolated
    # onto them (linear: Δ²/8 |d²(ω × r)/dt²| / V); at 10 Hz every stream shares the stamps.
    assert error < 3e-4
    assert error_raw > 10 * error
    # Uncorrected, the vane's ω × r tilts the lift and drag (measured NRMS 0.17 CL, 0.8 CD).
    assert np.all(nrms_raw[:2] > 5 * nrms[:2])
    for coefficient, inputs in (('CL', ('alpha',)), ('Cm', ('alpha', 'q_hat', 'elevator'))):
        want = _ols(reference, coefficient)
        got = _ols(corrected, coefficient)
        for i in inputs:
            # derivative within 10 % of the one the flight without offsets gives (the target)
            assert got[i] == pytest.approx(want[i], rel=0.10), (coefficient, i)
    # Uncorrected, the vane's ω × r (q times its 1.2 m arm) biases the lift slope and the pitch
    # damping (measured -14 % and +30 %): the test would see a missing correction.
    for coefficient, i in (('CL', 'alpha'), ('Cm', 'q_hat')):
        assert abs(_ols(raw, coefficient)[i] / _ols(reference, coefficient)[i] - 1) > 0.10


def test_specific_force_at_cg_matches_a_rotating_body():
    # Steady yaw at r rad/s about the CG: a point at x ahead feels -r^2 x (centripetal), and a
    # yaw acceleration rd adds rd x sideways; computed here from the circular motion itself.
    r, rd, x = 0.8, 0.5, 1.5
    rates, rates_dot = np.array([[0.0, 0.0, r]]), np.array([[0.0, 0.0, rd]])
    at_imu = np.array([[-r * r * x, rd * x, 9.0]])
    cg = kinematics.specific_force_at_cg(at_imu, rates, rates_dot, np.array([x, 0.0, 0.0]))
    np.testing.assert_allclose(cg, [[0.0, 0.0, 9.0]], atol=1e-12)   # rounding only


def test_air_velocity_at_cg_removes_rotation_and_upwash():
    v_cg = np.array([[25.0, 1.0, 2.0]])
    rates, r = np.array([[0.1, 0.4, -0.2]]), np.array([1.2, 0.0, 0.1])
    sensor = v_cg + np.cross(rates, r)
    airspeed, alpha, beta = kinematics.air_data(sensor)
    vane = np.stack([airspeed * np.cos(beta) * np.cos(1.3 * alpha), airspeed * np.sin(beta),
                     airspeed * np.cos(beta) * np.sin(1.3 * alpha)], -1)
    np.testing.assert_allclose(kinematics.air_velocity_at_cg(vane, rates, r, 1.3), v_cg,
                               atol=1e-12)   # rounding only: the inverse of the model


def test_sensor_geometry_rejects_bad_positions():
    with pytest.raises(ConfigError, match='imu_position must be three finite numbers'):
        SensorGeometry(imu_position=(0.0, 1.0))
    with pytest.raises(ConfigError, match='upwash'):
        SensorGeometry(upwash=0.0)


# --- mass and air data ------------------------------------------------------------------------

def test_fuel_burn_mass_topic_scales_the_coefficients(flight, vehicle, tmp_path):
    plain = Recorder()
    burning = replace(plain, fuel_fraction=0.08)
    reference = sample_bag(_bag(flight, plain, tmp_path / 'plain'), vehicle, OFFLINE)
    counters = {}
    samples = sample_bag(_bag(flight, burning, tmp_path / 'fuel'), vehicle, OFFLINE,
                         counters=counters)
    assert np.array_equal(samples.stamps, reference.stamps)
    # The same trajectory flown by a vehicle of mass m(t) takes m(t)/m0 times the loads.
    t = samples.stamps - samples.stamps[0]
    factor = 1.0 - 0.08 * (t + 0.01) / flight.duration
    has_mass = (samples.flags & FLAG_MASS) > 0
    assert has_mass.mean() > 0.9    # from the first mass message (0.5 s in) on
    ratio = samples.coefficient('CL')[has_mass] / reference.coefficient('CL')[has_mass]
    # The mass is held between 1 Hz messages: 0.08 / 14 s x 1 s = 0.6 % at most.
    np.testing.assert_allclose(ratio, factor[has_mass], atol=0.006)
    assert counters['accepted_mass'] == pytest.approx(flight.duration, abs=2)
    assert not np.any(samples.flags & FLAG_THRUST)    # the recorder has no thrust topic


def test_measured_static_air_data_sets_the_density(vehicle, tmp_path):
    # Flown in air 3 % thinner than ISA at 150 m: the vehicle file's ISA would be 3 % off.
    thin = replace(vehicle, air_density=0.97 * float(isa_density(150.0)))
    flight = simulate(thin, MANOEUVRES[:2], seed=1)
    rec = Recorder(air_data_rate=2.0)
    bag = _bag(flight, rec, tmp_path / 'air')
    # Per-sample ratios, so unsmoothed: smoothing would blend the ISA samples before the first
    # air-data message into the measured ones after it.
    raw = replace(OFFLINE, smoothing_s=0.0)
    reference = sample_bag(bag, thin, raw)                     # the true (fixed) density
    measured = sample_bag(bag, vehicle, raw)                   # ISA file, measured p and T
    isa = sample_bag(_bag(flight, Recorder(), tmp_path / 'isa'), vehicle, raw)
    has = (measured.flags & FLAG_AIR_DATA) > 0
    assert has.mean() > 0.9
    ratio = measured.coefficient('CL')[has] / reference.coefficient('CL')[has]
    # The density varies 1.4e-4 per metre; held 0.5 s at a climb under 2 m/s: < 2e-4.
    np.testing.assert_allclose(ratio, 1.0, atol=2e-4)
    assert np.median(isa.coefficient('CL') / reference.coefficient('CL')) == \
        pytest.approx(0.97, abs=1e-3)


def test_held_records_parse_and_reject():
    temperature = records.parse_serialised(
        'static_temperature', _temperature_cdr(15.0))
    assert temperature.values[0] == pytest.approx(288.15, abs=1e-12)
    with pytest.raises(InvalidMessage, match='not positive') as exc:
        records.parse_serialised('static_temperature', _temperature_cdr(-300.0))
    assert exc.value.reason == 'bad_air_data'
    mass = records.parse_serialised('mass', b'\x00\x01\x00\x00' + np.float64(24.5).tobytes())
    assert (mass.stamp_ns, mass.values[0]) == (0, 24.5)
    with pytest.raises(InvalidMessage, match='mass -1 kg') as exc:
        records.parse_serialised('mass', b'\x00\x01\x00\x00' + np.float64(-1.0).tobytes())
    assert exc.value.reason == 'bad_mass'
    assert math.isclose(records.parse_serialised_many(
        'static_pressure', [_pressure_cdr(95000.0)])[0].values[0], 95000.0)


def _temperature_cdr(celsius):
    from aero_sysid.messages.bagio import TYPESTORE
    t = TYPESTORE.types
    msg = t['sensor_msgs/msg/Temperature'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=5, nanosec=0),
                                        frame_id='base_link'),
        temperature=celsius, variance=0.0)
    return bytes(TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/Temperature'))


def _pressure_cdr(pascal):
    from aero_sysid.messages.bagio import TYPESTORE
    t = TYPESTORE.types
    msg = t['sensor_msgs/msg/FluidPressure'](
        header=t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=5, nanosec=0),
                                        frame_id='base_link'),
        fluid_pressure=pascal, variance=0.0)
    return bytes(TYPESTORE.serialize_cdr(msg, 'sensor_msgs/msg/FluidPressure'))
