"""JSBSim as an outside FDM: vehicle constants, trim, exact truth and the bag contract.

Every number is checked against a truth computed another way: the inertia against JSBSim's
own equations of motion, the evaluator against the flying model, the bag's measured
coefficients (the package's sampler) against JSBSim's aerodynamic loads, the truth derivatives
against a least-squares fit of the flight's truth coefficients.
"""

from dataclasses import replace
import math

import numpy as np
import pytest
import yaml

jsbsim = pytest.importorskip('jsbsim', reason='jsbsim (requirements.txt) is not installed')

from aero_sysid.commands.samples import offline_settings  # noqa: E402
from aero_sysid.errors import ConfigError  # noqa: E402
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig  # noqa: E402
from aero_sysid.sampling.samples import ALL_COEFFICIENTS  # noqa: E402
from aero_sysid.sampling.vehicle import Vehicle  # noqa: E402
from aero_sysid.sim import jsbsim_flight as jf  # noqa: E402
from aero_sysid.sim import jsbsim_model as jm  # noqa: E402
from aero_sysid.sim.aerodynamics import INPUT_NAMES  # noqa: E402
from aero_sysid.sim.excitation import (  # noqa: E402
    doublet,
    hold,
    multisine,
    three_two_one_one,
)
from aero_sysid.studies.truth import read_truth  # noqa: E402

AIRCRAFT = 'pa28'
ALL_INPUTS = INPUT_NAMES   # the 11 model inputs, kinematic then controls
CENTRED = SamplerConfig(inputs=ALL_INPUTS, coefficients=ALL_COEFFICIENTS,
                        differentiator='centred', interpolation='cubic')


@pytest.fixture(scope='module')
def trimmed():
    fdm = jm.load_aircraft(AIRCRAFT)
    condition = jm.DEVELOPMENT_AIRCRAFT[AIRCRAFT]
    point = jm.trim(fdm, condition.airspeed, condition.altitude)
    vehicle = jm.vehicle_constants(fdm)
    return fdm, point, vehicle, jm.AeroEvaluator(AIRCRAFT, vehicle)


@pytest.fixture(scope='module')
def short_flight():
    """12 s of clean flight: doublets on every surface and a short multisine, 100 Hz."""
    rng = np.random.default_rng(3)
    card = [hold(0.5), doublet('elevator', math.radians(2.0), pulse=0.6, settle=1.5),
            doublet('aileron', math.radians(3.0), pulse=0.6, settle=1.5),
            doublet('rudder', math.radians(3.0), pulse=0.6, settle=1.5),
            multisine(('elevator', 'aileron', 'rudder', 'throttle'),
                      [math.radians(1.0), math.radians(1.5), math.radians(1.5), 0.05],
                      duration=4.0, f_min=0.25, f_max=2.0, rng=rng)]
    return jf.fly(AIRCRAFT, card, rate=100.0)


def test_only_development_aircraft_load():
    with pytest.raises(ConfigError, match='held back'):
        jm.check_aircraft('c172p')
    assert set(jm.DEVELOPMENT_AIRCRAFT) == {'pa28', 'c310', 'J3Cub', '737', 'T37', 'A4', 'DHC6'}


def test_ixz_sign_matches_the_equations_of_motion():
    # J3Cub has a product of inertia: the contract's +∫xz dm is -J[0, 2], while JSBSim's
    # property reports +J[0, 2]; Euler's equation with the contract matrix is JSBSim's.
    fdm = jm.load_aircraft('J3Cub')
    fdm.run_ic()
    vehicle = jm.vehicle_constants(fdm)
    j = np.asarray(fdm.get_mass_balance().get_J()) * jm.SLUG_FT2
    assert abs(vehicle.ixz) > 1.0
    assert vehicle.ixz == pytest.approx(-fdm['inertia/ixz-slugs_ft2'] * jm.SLUG_FT2, rel=1e-12)
    contract = np.array([[vehicle.ixx, 0.0, -vehicle.ixz], [0.0, vehicle.iyy, 0.0],
                         [-vehicle.ixz, 0.0, vehicle.izz]])
    np.testing.assert_allclose(contract, j, rtol=1e-12)


def test_vehicle_yaml_round_trips(trimmed, tmp_path):
    _, _, vehicle, _ = trimmed
    path = jm.write_vehicle_yaml(vehicle, tmp_path / 'pa28.yaml', AIRCRAFT)
    block = yaml.safe_load(path.read_text())['/**']['ros__parameters']['vehicle']
    assert Vehicle.from_mapping(block) == vehicle
    assert vehicle.wing_area == pytest.approx(160.0 * 0.3048 ** 2)   # pa28.xml: 160 ft²


def test_trim_holds(trimmed):
    fdm, point, _, _ = trimmed
    condition = jm.DEVELOPMENT_AIRCRAFT[AIRCRAFT]
    assert point.airspeed == pytest.approx(condition.airspeed, abs=1e-6)
    start = fdm['position/h-sl-meters'], fdm['velocities/vt-fps'] * jm.FT
    for _ in range(400):   # 2 s more
        fdm.run()
    assert fdm['position/h-sl-meters'] == pytest.approx(start[0], abs=2.0)
    assert fdm['velocities/vt-fps'] * jm.FT == pytest.approx(start[1], abs=0.2)
    assert abs(math.degrees(fdm['attitude/phi-rad'])) < 2.0


def test_aero_moments_are_about_the_cg_in_body_axes(trimmed):
    # Moment about the CG = moment about the reference point + r × F (structural → body axes).
    fdm = trimmed[0]
    force = np.asarray(fdm.get_aerodynamics().get_forces()).ravel()
    mrc = np.asarray(fdm.get_aerodynamics().get_moments_MRC()).ravel()
    cg = np.asarray(fdm.get_mass_balance().get_xyz_cg()).ravel()
    rp = np.asarray(fdm.get_aircraft().get_xyz_rp()).ravel()
    arm = np.array([-(rp[0] - cg[0]), rp[1] - cg[1], -(rp[2] - cg[2])]) / 12.0   # in → ft
    np.testing.assert_allclose(jm.vector(fdm, jm.AERO_FORCES), force, rtol=1e-12)
    np.testing.assert_allclose(jm.vector(fdm, jm.AERO_MOMENTS), mrc + np.cross(arm, force),
                               rtol=1e-9, atol=1e-9)


def test_evaluator_reproduces_the_flying_model(trimmed):
    fdm, _, vehicle, evaluator = trimmed
    residual = jm.evaluator_residual(evaluator, fdm)
    assert np.abs(residual).max() < 1e-8
    inputs = jm.truth_inputs(fdm, vehicle)
    np.testing.assert_allclose(evaluator.air_state()[:3], inputs[[0, 1, 6]], atol=1e-9)


def test_derivative_signs_are_the_package_conventions(trimmed):
    fdm, _, vehicle, evaluator = trimmed
    jac = evaluator.jacobian(jm.truth_inputs(fdm, vehicle), jm.flight_snapshot(evaluator, fdm),
                             fdm['position/h-sl-meters'])
    d = {(c, i): jac[ALL_COEFFICIENTS.index(c), INPUT_NAMES.index(i)]
         for c in ALL_COEFFICIENTS for i in INPUT_NAMES}
    assert d['Cm', 'elevator'] < 0.0       # +elevator: trailing edge down, nose down
    assert d['Cl', 'aileron'] < 0.0        # +aileron: rolls left (JSBSim's cmd: roll right)
    assert d['Cn', 'rudder'] < 0.0         # +rudder: yaws nose left
    assert d['CL', 'alpha'] > 3.0 and d['Cm', 'alpha'] < 0.0 and d['Cm', 'q_hat'] < 0.0
    assert d['Cl', 'p_hat'] < 0.0 and d['Cn', 'r_hat'] < 0.0 and d['Cn', 'beta'] > 0.0
    assert d['CL', 'throttle'] == 0.0      # aerodynamics reads no throttle (slipstream held)


def test_bag_coefficients_recover_jsbsim_truth(short_flight, tmp_path):
    # Clean bag through the package's own sampler (centred differentiator). Forces need no
    # differentiation: CL/CD/CY agree to 1e-4 (α̇ lags one JSBSim frame). Moments carry the
    # Savitzky-Golay error of q̇, ṗ, ṙ, hence 100 Hz (at 50 Hz Cm is off by ~9 % of its spread
    # on this flight): within 8 % of each coefficient's spread.
    bag = jf.write_flight_bag(short_flight, tmp_path / 'clean')
    samples = sample_bag(bag, short_flight.vehicle, CENTRED)
    truth = read_truth(bag)
    idx = truth['truth/coefficients'].index_at(samples.stamps)
    assert (idx >= 0).all() and len(samples) > 0.95 * short_flight.time.size
    expected = truth['truth/coefficients'].values[idx]
    error = np.sqrt(np.mean((samples.coefficients - expected) ** 2, axis=0))
    spread = expected.std(axis=0)
    for name in ('CL', 'CD', 'CY'):
        assert error[ALL_COEFFICIENTS.index(name)] < 1e-4, name
    for name in ('Cm', 'Cl', 'Cn'):
        k = ALL_COEFFICIENTS.index(name)
        assert error[k] < 0.08 * spread[k], (name, error[k], spread[k])
    inputs = truth['truth/inputs'].values[idx]
    for name in ('alpha', 'beta', 'airspeed', 'elevator', 'aileron', 'rudder', 'throttle'):
        k = ALL_INPUTS.index(name)
        np.testing.assert_allclose(samples.inputs[:, k], inputs[:, k], atol=1e-9, err_msg=name)


def _low_pass(x, width=13):
    """Zero-phase low-pass: a centred moving average of ``width`` samples applied twice."""
    kernel = np.ones(width) / width
    y = np.convolve(np.convolve(x - x.mean(), kernel, 'same'), kernel, 'same')
    return y[2 * width:-2 * width]


def _pilot_card():
    """Elevator doublet and 3-2-1-1, rudder and aileron doublets (about 17 s, pilot active)."""
    return [hold(0.5), doublet('elevator', math.radians(2.0), pulse=0.6, settle=1.5),
            three_two_one_one('elevator', math.radians(2.0), unit=0.3),
            doublet('rudder', math.radians(3.0), pulse=0.6, settle=1.5),
            doublet('aileron', math.radians(3.0), pulse=0.6, settle=1.5)]


def _labels_and_truth(rate, tmp_path):
    """The sampler's coefficients of a clean ``rate`` Hz flight and the truth at their stamps."""
    flight = jf.fly(AIRCRAFT, _pilot_card(), rate=rate, derivatives=False)
    bag = jf.write_flight_bag(flight, tmp_path / f'rate_{rate:g}')
    samples = sample_bag(bag, flight.vehicle, CENTRED)
    truth = read_truth(bag, ('truth/coefficients',))['truth/coefficients']
    return samples, truth.values[truth.index_at(samples.stamps)]


def test_moment_labels_are_in_time_with_the_truth(tmp_path):
    # Every JSBSim step recorded (200 Hz): the sampler's moment coefficients fitted as
    # a·truth + b·d(truth)/dt; b/a is how far the labels lead the truth. JSBSim's default
    # rectangular Euler on the body rates gave -2.50 ms (half a step); Adams-Bashforth 2 gives
    # 0.03 ms. 0.5 ms (a fifth of the half step) leaves room for the differentiator's error.
    samples, expected = _labels_and_truth(200.0, tmp_path)
    for name in ('Cm', 'Cl', 'Cn'):
        k = ALL_COEFFICIENTS.index(name)
        true = expected[:, k]
        design = np.column_stack([np.ones_like(true), true, np.gradient(true, samples.stamps)])
        _, gain, rate = np.linalg.lstsq(design, samples.coefficients[:, k], rcond=None)[0]
        assert abs(rate / gain) < 0.5e-3, (name, rate / gain)


def test_slow_moment_labels_match_the_truth_at_fifty_hertz(tmp_path):
    # At 50 Hz the sampler's moment coefficients (gyro differentiated) and JSBSim's recorded
    # loads differ at high frequency (the differentiator's band); below 1 Hz (the same 0.5 s
    # low-pass on both) they must agree, since d/dt commutes with the filter. A pilot held over
    # each sample stepped the surfaces at 50 Hz, and the truth sampled at the end of a step
    # missed the actuator lag the motion integrates: Cm read 2.7 % low here (c310: 7 %). Left:
    # the 5-point differentiator's gain error below 1 Hz, under 0.2 % on this card; 1 % allows
    # for the math kernels and the card.
    samples, expected = _labels_and_truth(50.0, tmp_path)
    for name in ('Cm', 'Cl', 'Cn'):
        k = ALL_COEFFICIENTS.index(name)
        measured, true = _low_pass(samples.coefficients[:, k]), _low_pass(expected[:, k])
        assert np.dot(measured, true) / np.dot(true, true) == pytest.approx(1.0, abs=0.01), name


def test_truth_derivatives_agree_with_a_least_squares_fit(short_flight):
    # Small-amplitude flight: the truth coefficients are nearly affine in the inputs, so a
    # least-squares fit over the flight recovers the strong derivatives of truth/derivatives.
    x, c = short_flight.truth_inputs, short_flight.truth_coefficients
    mean_jac = short_flight.truth_derivatives.mean(axis=0)
    for coef, inputs in (('Cm', ('alpha', 'q_hat', 'elevator')),
                         ('Cl', ('beta', 'p_hat', 'r_hat', 'aileron', 'rudder')),
                         ('Cn', ('beta', 'p_hat', 'r_hat', 'aileron', 'rudder')),
                         ('CY', ('beta', 'p_hat', 'r_hat', 'rudder'))):
        cols = [INPUT_NAMES.index(n) for n in inputs]
        design = np.column_stack([x[:, cols] - x[:, cols].mean(0), np.ones(len(x))])
        k = ALL_COEFFICIENTS.index(coef)
        fit = np.linalg.lstsq(design, c[:, k], rcond=None)[0][:-1]
        # Inputs other than `inputs` move a little too: their predicted share is removed.
        others = [j for j in range(len(INPUT_NAMES)) if j not in cols]
        fit_res = np.linalg.lstsq(design, (x[:, others] - x[:, others].mean(0))
                                  @ mean_jac[k, others], rcond=None)[0][:-1]
        expected = mean_jac[k, cols]
        np.testing.assert_allclose(fit - fit_res, expected, rtol=0.1,
                                   atol=0.02 * np.abs(expected).max(), err_msg=coef)


def test_flight_is_deterministic_and_in_the_envelope(short_flight):
    again = jf.fly(AIRCRAFT, [hold(0.2)], duration=1.0, derivatives=False)
    first = jf.fly(AIRCRAFT, [hold(0.2)], duration=1.0, derivatives=False)
    np.testing.assert_array_equal(again.truth_coefficients, first.truth_coefficients)
    assert np.degrees(np.abs(short_flight.truth_inputs[:, 0])).max() < 15.0
    assert np.all(np.abs(short_flight.streams['controls'][:, :3]) < math.radians(15.0))


@pytest.mark.slow
@pytest.mark.parametrize('aircraft', sorted(jm.DEVELOPMENT_AIRCRAFT))
def test_every_development_aircraft_flies_the_card(aircraft, tmp_path):
    flight = jf.fly(aircraft, noise='realistic', turbulence='light', derivatives=False)
    bag = jf.write_flight_bag(flight, tmp_path / aircraft)
    samples = sample_bag(bag, flight.vehicle, CENTRED)
    assert len(samples) > 0.9 * flight.time.size


@pytest.mark.parametrize('heading', [90.0, 225.0])
def test_jsbsims_pitch_gust_is_the_frozen_fields_on_any_heading(heading, tmp_path):
    # JSBSim turns its rotational gusts into body axes from its turbulence frame; the flights
    # turn that frame with the heading (jsbsim_flight._face_turbulence), so the pitch gust the
    # gyro sees and the aerodynamics do not (gyro rate minus JSBSim's air-relative rate) is
    # the one the sampler reconstructs from the measured wind, q_g = -dw_g/dt / V lagged,
    # with its sign. With the frame left at the trim's wind azimuth the body pitch gust is
    # JSBSim's roll gust at 90 deg and a mix of the two at 225 deg: measured -0.11 and 0.44.
    # Measured with the frame turned: 0.96 on both, without sensor noise; 0.9 leaves room
    # for the roll gust's share a wandering heading brings (the card is a hold here).
    flight = jf.fly(AIRCRAFT, [hold(20.0)], turbulence='moderate', heading=heading,
                    derivatives=False)
    bag = jf.write_flight_bag(flight, tmp_path / 'gusty')
    vehicle_file = jm.write_vehicle_yaml(flight.vehicle, tmp_path / 'vehicle.yaml', AIRCRAFT)
    settings = offline_settings(vehicle_file)
    sampler = replace(settings.sampler, inputs=('q_hat', 'q_gust_hat'), coefficients=('Cm',))
    samples = sample_bag(bag, settings.vehicle, sampler, geometry=settings.geometry)
    truth = read_truth(bag, ('truth/inputs',))['truth/inputs']
    air_rate = truth.get('q_hat')[truth.index_at(samples.stamps)]
    missed = samples.inputs[:, 0] - air_rate
    r = np.corrcoef(samples.inputs[:, 1], missed)[0, 1]
    assert r > 0.9, r
