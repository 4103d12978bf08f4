"""Lateral-directional cards: sideslip and bank-to-bank shapes, the envelope pilot, the flights."""

import math

import numpy as np
import pytest

from aero_sysid.messages import frames
from aero_sysid.parameters import load_vehicle
from aero_sysid.sim import excitation
from aero_sysid.sim.actuators import CONTROL_NAMES
from aero_sysid.sim.aerodynamics import BETA, RpvAerodynamics
from aero_sysid.sim.aircraft import CONTROL_POSITION, QUATERNION
from aero_sysid.sim.flight import STEP
from aero_sysid.sim.scenarios import SCENARIOS

AILERON, RUDDER = CONTROL_NAMES.index('aileron'), CONTROL_NAMES.index('rudder')


@pytest.fixture(scope='module')
def lateral_clean(vehicle_file):
    return SCENARIOS['lateral_clean'].fly(load_vehicle(vehicle_file))


def test_sideslip_and_bank_to_bank_have_their_shape():
    m = excitation.sideslip(amplitude=0.07, aileron_ratio=-0.45, ramp=1.0, hold=3.0)
    d = m.increments(np.array([2.0, 6.5, 11.0, 13.5]))   # +hold, -hold, back at 0, settle
    np.testing.assert_allclose(d[:, RUDDER], [0.07, -0.07, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(d[:, AILERON], -0.45 * d[:, RUDDER], atol=1e-15)
    assert m.duration == pytest.approx(4.0 + 6.0 + 2.0)
    b = excitation.bank_to_bank(amplitude=0.06, roll=2.0, hold=1.0, transition=0.0)
    t = np.arange(0.0, b.duration, 1e-3)
    aileron = b.increments(t)[:, AILERON]
    np.testing.assert_allclose(aileron[[500, 2500, 4000, 7500, 9000]], [-0.06, 0, 0.06, 0, -0.06])
    # Right, through to the left and back: the roll commands cancel (a rectangle sum on a 1 ms
    # grid, exact to the grid's edge placement: 1 sample × 0.06 rad × 1 ms).
    assert abs(aileron.sum() * 1e-3) <= 0.06 * 1e-3 + 1e-12
    assert set(excitation.MANOEUVRES) >= {'sideslip', 'bank_to_bank'}


def test_the_lateral_flight_excites_every_lateral_input_inside_the_envelope(lateral_clean):
    r = lateral_clean
    attitude = frames.quaternion_to_matrix(r.states[:, QUATERNION])
    phi, theta, _ = frames.euler_from_attitude(attitude)
    inputs = dict(zip(('alpha', 'beta', 'q_hat', 'p_hat', 'r_hat', 'alpha_dot_hat',
                       'airspeed'), r.inputs[:, :7].T))
    # Excited: sideslip of 3-5 deg, rates of 1/3 of the roll and yaw rates the model spans.
    assert np.ptp(inputs['beta']) > math.radians(6.0)
    assert np.ptp(inputs['p_hat']) > 0.03 and np.ptp(inputs['r_hat']) > 0.03
    assert np.ptp(phi) > math.radians(25.0)                    # the bank-to-bank roll
    # Held by the pilot: speed within 1 m/s of trim, pitch attitude within 2 deg, bank limit.
    assert np.abs(inputs['airspeed'] - 23.0).max() < 1.0
    assert np.abs(theta - theta[0]).max() < math.radians(2.0)
    assert np.abs(phi).max() < math.radians(35.0)
    # The truth stream carries the lateral coefficients and their exact Jacobian.
    truth = r.truth.data
    assert truth['coefficients'].shape[1] == 6 and truth['derivatives'].shape[1:] == (6, 11)


def test_the_steady_sideslip_is_the_one_the_lateral_model_predicts(lateral_clean):
    # Truth computed differently: Cl = Cn = 0 at p̂ = r̂ = 0, solved for (β, δa) per unit δr
    # from the model constants (a 2 x 2 linear system); the card's -0.45 is that δa/δr.
    a = RpvAerodynamics()
    matrix = np.array([[a.cl_beta, a.cl_aileron], [a.cn_beta, a.cn_aileron]])
    beta_per_rudder, aileron_per_rudder = np.linalg.solve(
        matrix, -np.array([a.cl_rudder, a.cn_rudder]))
    assert aileron_per_rudder == pytest.approx(-0.45, abs=0.005)   # the default, to 2 digits
    r = lateral_clean
    start = dict((name, s) for name, s, _ in r.manoeuvres)['sideslip']
    # The two holds (ramp 0.8 s, hold 1.5 s: +rudder, then -rudder), from the card's timing.
    holds = [slice(int(round((start + a) / STEP)), int(round((start + a + 1.5) / STEP)))
             for a in (0.8, 3.9)]
    beta = np.concatenate([r.inputs[k, BETA] for k in holds])
    rudder = np.concatenate([r.states[k, CONTROL_POSITION][:, RUDDER] for k in holds])
    rudder = rudder - r.states[0, CONTROL_POSITION][RUDDER]
    # Each 1.5 s hold is shorter than the Dutch roll's decay, so its own mean β/δr is off by
    # ±5 % (measured 0.87 and 0.95); pooled over the +/- holds these cancel (measured 0.5 %):
    # 5 %.
    assert np.sum(beta * rudder) / np.sum(rudder ** 2) == pytest.approx(beta_per_rudder,
                                                                       rel=0.05)
