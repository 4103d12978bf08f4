"""Vehicle parameter file parsing and the FLU/ENU ↔ FRD/NED conversions, hand-computed cases."""

import math

import numpy as np
import pytest

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.vehicle import Vehicle


def test_shipped_vehicle_file_loads(vehicle_file):
    v = load_vehicle(vehicle_file)
    assert v.mass == 28.0 and v.chord == 0.48 and v.air_density == 0.0
    # ISA sea-level density when air_density is 0.
    assert v.density(0.0) == pytest.approx(1.225, abs=1e-6)
    assert v.density(1000.0) == pytest.approx(1.1117, abs=1e-3)


@pytest.mark.parametrize('field,value,match', [
    ('mass', -1.0, 'vehicle.mass must be positive'),
    ('wing_area', 0.0, 'vehicle.wing_area must be positive'),
    ('iyy', float('nan'), 'vehicle.iyy must be finite'),
    ('air_density', -0.1, 'vehicle.air_density'),
    ('chord', 'big', 'vehicle.chord must be a number'),
])
def test_bad_vehicle_values_are_refused_by_name(field, value, match):
    good = dict(mass=25.0, ixx=2.1, iyy=3.4, izz=5.2, ixz=0.1, wing_area=1.6, chord=0.45, span=3.6)
    good[field] = value
    with pytest.raises(ConfigError, match=match):
        Vehicle.from_mapping(good)


def test_missing_vehicle_key_is_named():
    with pytest.raises(ConfigError, match='vehicle.span'):
        Vehicle.from_mapping(dict(mass=25.0, ixx=2.1, iyy=3.4, izz=5.2, ixz=0.1,
                                  wing_area=1.6, chord=0.45))


def test_flu_frd_and_enu_ned_hand_cases():
    np.testing.assert_array_equal(frames.flu_to_frd([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    # ENU east/north/up → NED north/east/down.
    np.testing.assert_array_equal(frames.enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])


def test_level_flight_heading_north_is_identity_attitude():
    # Facing north in ENU: body x (forward) along world y (north): a +90° yaw about ENU z.
    q = [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)]
    r = frames.attitude_ned_frd(q)
    np.testing.assert_allclose(r, np.eye(3), atol=1e-12)


def test_nose_up_pitch_in_both_frames():
    # Facing east (ENU identity) and pitched 10° nose up: in ENU that is a rotation of -10° about
    # the body y (left) axis; aerospace pitch θ is +10°, heading ψ = 90° (east).
    th = math.radians(10.0)
    q = [0.0, math.sin(-th / 2), 0.0, math.cos(-th / 2)]
    phi, theta, psi = frames.euler_from_attitude(frames.attitude_ned_frd(q))
    assert float(theta) == pytest.approx(th)
    assert float(phi) == pytest.approx(0.0, abs=1e-12)
    assert float(psi) == pytest.approx(math.pi / 2)


def test_quaternion_normalised_and_zero_rejected():
    r = frames.quaternion_to_matrix([0.0, 0.0, 0.0, 2.0])
    np.testing.assert_allclose(r, np.eye(3))
    with pytest.raises(ValueError, match='quaternion norm'):
        frames.quaternion_to_matrix([0.0, 0.0, 0.0, 0.0])


def test_euler_quaternion_round_trip():
    rng = np.random.default_rng(3)
    e = rng.uniform([-1.0, -1.2, -3.0], [1.0, 1.2, 3.0], (200, 3))
    r = frames.attitude_from_euler(e[:, 0], e[:, 1], e[:, 2])
    back = frames.attitude_ned_frd(frames.quaternion_from_attitude_ned_frd(r))
    np.testing.assert_allclose(back, r, atol=1e-12)
    np.testing.assert_allclose(np.stack(frames.euler_from_attitude(back), -1), e, atol=1e-12)
