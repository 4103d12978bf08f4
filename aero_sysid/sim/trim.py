"""Trim (steady wings-level flight) and linearisation of the equations of motion about it.

:func:`trim` solves for angle of attack, elevator and throttle that null u̇, ẇ and q̇ at a given
airspeed, altitude and flight-path angle, by Newton's method on the equations of motion; the
result is a true equilibrium of :meth:`~aero_sysid.sim.aircraft.Aircraft.derivative` to round-off.
:func:`linearise` gives the state matrix by central differences of that same derivative, in
coordinates with Euler angles instead of the quaternion (so no constraint direction appears).
"""

from dataclasses import dataclass
import math

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.sim.aircraft import Aircraft, CALM, STATE_SIZE

LINEAR_STATE_NAMES = ('north', 'east', 'down', 'u', 'v', 'w', 'phi', 'theta', 'psi', 'p', 'q',
                      'r', 'elevator', 'aileron', 'rudder', 'throttle', 'elevator_rate',
                      'aileron_rate', 'rudder_rate', 'throttle_rate')
_TOLERANCE = 1e-11
_MAX_ITERATIONS = 40


@dataclass(frozen=True)
class TrimPoint:
    """A steady flight condition: the state (21,), its controls (4,) and what defines it."""

    state: np.ndarray
    controls: np.ndarray        # elevator, aileron, rudder (rad), throttle
    airspeed: float             # m/s, relative to the air
    altitude: float             # m above mean sea level
    alpha: float                # rad
    theta: float                # rad, pitch attitude
    flight_path_angle: float    # rad, climb angle relative to the air mass
    wind: tuple[float, float, float]  # steady wind, NED m/s


def _state(alpha: float, airspeed: float, altitude: float, gamma: float, heading: float,
           wind: tuple[float, float, float], controls: np.ndarray) -> np.ndarray:
    r = frames.attitude_from_euler(0.0, alpha + gamma, heading)
    x = np.zeros(STATE_SIZE)
    x[2] = -altitude
    x[3:6] = airspeed * np.array([math.cos(alpha), 0.0, math.sin(alpha)]) + r.T @ np.array(wind)
    x[6:10] = frames.matrix_to_quaternion(r)
    x[13:17] = controls
    return x


def trim(aircraft: Aircraft, airspeed: float, altitude: float, *, flight_path_angle: float = 0.0,
         heading: float = 0.0, wind: tuple[float, float, float] = CALM) -> TrimPoint:
    """Trim wings-level at ``airspeed`` (m/s) and ``altitude`` (m above mean sea level).

    The aircraft climbs at ``flight_path_angle`` (rad) through the air, on ``heading`` (rad), in
    a steady ``wind`` (NED, m/s). Raises ConfigError when no trim below the stall exists (too
    slow, or beyond the elevator or throttle range).
    """
    unknowns = np.array([0.05, 0.0, 0.4])   # alpha, elevator, throttle

    def residual(z: np.ndarray) -> np.ndarray:
        controls = np.array([z[1], 0.0, 0.0, z[2]])
        x = _state(z[0], airspeed, altitude, flight_path_angle, heading, wind, controls)
        xdot = aircraft.derivative(x, controls, wind)
        return xdot[[3, 5, 11]]

    for _ in range(_MAX_ITERATIONS):
        f = residual(unknowns)
        if np.max(np.abs(f)) < _TOLERANCE:
            break
        jac = np.empty((3, 3))
        for j, h in enumerate((1e-6, 1e-6, 1e-6)):
            dz = np.zeros(3)
            dz[j] = h
            jac[:, j] = (residual(unknowns + dz) - residual(unknowns - dz)) / (2.0 * h)
        unknowns = unknowns - np.linalg.solve(jac, f)
    else:
        raise ConfigError(f'trim: no equilibrium found at {airspeed} m/s, {altitude} m')
    alpha, elevator, throttle = unknowns
    limits = aircraft.actuators
    if not (alpha < aircraft.aero.alpha_stall
            and limits.servos[0].lower <= elevator <= limits.servos[0].upper
            and 0.0 <= throttle <= 1.0):
        raise ConfigError(f'trim: {airspeed} m/s at {altitude} m needs alpha '
                          f'{math.degrees(alpha):.1f}°, elevator {math.degrees(elevator):.1f}°, '
                          f'throttle {throttle:.2f}: outside the envelope')
    controls = np.array([elevator, 0.0, 0.0, throttle])
    state = _state(alpha, airspeed, altitude, flight_path_angle, heading, wind, controls)
    return TrimPoint(state, controls, float(airspeed), float(altitude), float(alpha),
                     float(alpha + flight_path_angle), float(flight_path_angle),
                     (float(wind[0]), float(wind[1]), float(wind[2])))


@dataclass(frozen=True)
class Linearisation:
    """State matrix ``a`` (20, 20) about a trim point, in :data:`LINEAR_STATE_NAMES` order."""

    a: np.ndarray
    names: tuple[str, ...] = LINEAR_STATE_NAMES

    def block(self, names: 'tuple[str, ...] | list[str]') -> np.ndarray:
        """The square submatrix of the named states (e.g. the longitudinal ones)."""
        idx = [self.names.index(n) for n in names]
        return self.a[np.ix_(idx, idx)]


def _to_state(z: np.ndarray) -> np.ndarray:
    x = np.empty(STATE_SIZE)
    x[0:6] = z[0:6]
    x[6:10] = frames.matrix_to_quaternion(frames.attitude_from_euler(z[6], z[7], z[8]))
    x[10:21] = z[9:20]
    return x


def _euler_rates(z: np.ndarray) -> np.ndarray:
    phi, theta = z[6], z[7]
    p, q, r = z[9:12]
    lateral = q * math.sin(phi) + r * math.cos(phi)
    return np.array([p + math.tan(theta) * lateral, q * math.cos(phi) - r * math.sin(phi),
                     lateral / math.cos(theta)])


def linearise(aircraft: Aircraft, point: TrimPoint, step: float = 1e-5) -> Linearisation:
    """Jacobian of the equations of motion at ``point`` by central differences (step in SI)."""
    phi, theta, psi = frames.euler_from_attitude(frames.quaternion_to_matrix(point.state[6:10]))
    z0 = np.concatenate([point.state[0:6], [phi, theta, psi], point.state[10:21]])

    def zdot(z: np.ndarray) -> np.ndarray:
        xdot = aircraft.derivative(_to_state(z), point.controls, point.wind)
        return np.concatenate([xdot[0:6], _euler_rates(z), xdot[10:21]])

    a = np.empty((z0.size, z0.size))
    for j in range(z0.size):
        dz = np.zeros(z0.size)
        dz[j] = step
        a[:, j] = (zdot(z0 + dz) - zdot(z0 - dz)) / (2.0 * step)
    return Linearisation(a)
