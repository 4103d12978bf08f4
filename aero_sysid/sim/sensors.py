"""Sensor models: sample plan (rates and phases), error levels, and the measured streams.

Every stream is sampled on the integration grid (step 5 ms) with its own rate and phase, so the
topics' stamps interleave the way unsynchronised sensors' do:

=============  =======  ======================================================
stream         rate     stamps (ms after the flight's start, modulo 20 ms)
=============  =======  ======================================================
imu            100 Hz   0, 10
odom           50 Hz    5
air_velocity   50 Hz    5
controls       50 Hz    10
thrust         50 Hz    15
=============  =======  ======================================================

Errors (1 σ at the ``realistic`` level, :class:`NoiseLevels`): white noise on every sample plus
a constant per-flight bias on the gyros and accelerometers. Each error is drawn as a standard
normal and then scaled, so one seed gives the same realisation at every noise level (a noise
sweep changes only the scale). Streams are in the interface frames: base_link FLU, world ENU.
The IMU ``orientation`` is left unset (attitude comes from odometry).
"""

from dataclasses import dataclass, fields, replace
import math
from typing import Any, Union

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.sim.propulsion import Propulsion

STEP_NS = 5_000_000
# Stream → (period in integration steps, phase in steps).
SAMPLE_PLAN = {'imu': (2, 0), 'odom': (4, 1), 'air_velocity': (4, 1), 'controls': (4, 2),
               'thrust': (4, 3)}


@dataclass(frozen=True)
class NoiseLevels:
    """One-σ sensor errors per sample (SI): gyro/accel white noise and constant biases, etc."""

    gyro: float = 0.002            # rad/s
    gyro_bias: float = 0.002       # rad/s
    accel: float = 0.05            # m/s²
    accel_bias: float = 0.03       # m/s²
    position: float = 0.2          # m, each axis
    velocity: float = 0.05         # m/s, each body axis
    attitude: float = 0.003        # rad, small rotation about each body axis
    air_velocity: float = 0.1      # m/s, each body axis
    control: float = 0.002         # rad for surfaces, fraction for throttle
    thrust: float = 0.3            # N

    def scaled(self, factor: float) -> 'NoiseLevels':
        """Every level multiplied by ``factor``."""
        return replace(self, **{f.name: getattr(self, f.name) * factor for f in fields(self)})


REALISTIC = NoiseLevels()


def noise_levels(spec: Union[str, float]) -> NoiseLevels:
    """``'none'`` (0), ``'realistic'`` (1) or a multiplier of the realistic level (e.g. 2)."""
    if isinstance(spec, str):
        factor = {'none': 0.0, 'realistic': 1.0}.get(spec.strip().lower())
        if factor is None:
            try:
                factor = float(spec)
            except ValueError:
                raise ConfigError(f'--noise {spec!r}: expected none, realistic or a multiplier '
                                  'of the realistic level') from None
    else:
        factor = float(spec)
    if not math.isfinite(factor) or factor < 0.0:
        raise ConfigError(f'--noise {spec!r}: the multiplier must be finite and >= 0')
    return REALISTIC.scaled(factor)


def sample_indices(stream: str, n_steps: int) -> np.ndarray:
    """Integration-step indices at which ``stream`` is sampled in a flight of ``n_steps``."""
    period, phase = SAMPLE_PLAN[stream]
    return np.arange(phase, n_steps, period)


@dataclass(frozen=True)
class Stream:
    """One topic's samples: integer stamps (N,) in ns since the flight start and named arrays."""

    stamps_ns: np.ndarray
    data: dict[str, np.ndarray]


@dataclass(frozen=True)
class SensorErrors:
    """Standard-normal draws for every sensor error (scaled by :class:`NoiseLevels` on use)."""

    gyro: np.ndarray          # (N_imu, 3)
    gyro_bias: np.ndarray     # (3,)
    accel: np.ndarray         # (N_imu, 3)
    accel_bias: np.ndarray    # (3,)
    position: np.ndarray      # (N_odom, 3)
    attitude: np.ndarray      # (N_odom, 3)
    velocity: np.ndarray      # (N_odom, 3)
    odom_rate: np.ndarray     # (N_odom, 3)
    air_velocity: np.ndarray  # (N_odom, 3)
    control: np.ndarray       # (N_controls, 4)
    thrust: np.ndarray        # (N_thrust,)

    @classmethod
    def draw(cls, n_steps: int, rng: np.random.Generator) -> 'SensorErrors':
        """Draw the errors of a flight of ``n_steps`` integration steps."""
        n = {s: sample_indices(s, n_steps).size for s in SAMPLE_PLAN}
        return cls(rng.standard_normal((n['imu'], 3)), rng.standard_normal(3),
                   rng.standard_normal((n['imu'], 3)), rng.standard_normal(3),
                   rng.standard_normal((n['odom'], 3)), rng.standard_normal((n['odom'], 3)),
                   rng.standard_normal((n['odom'], 3)), rng.standard_normal((n['odom'], 3)),
                   rng.standard_normal((n['air_velocity'], 3)),
                   rng.standard_normal((n['controls'], 4)), rng.standard_normal(n['thrust']))

    def gyro_error(self, levels: NoiseLevels, imu_index: Any) -> np.ndarray:
        """Gyro error (rad/s, body FRD) of IMU sample(s) ``imu_index``: bias + white noise."""
        return levels.gyro_bias * self.gyro_bias + levels.gyro * self.gyro[imu_index]

    def accel_error(self, levels: NoiseLevels, imu_index: Any) -> np.ndarray:
        """Accelerometer error (m/s², body FRD) of IMU sample(s) ``imu_index``."""
        return levels.accel_bias * self.accel_bias + levels.accel * self.accel[imu_index]


def _rotation_vector_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of small rotation vectors (N, 3) (rad), by Rodrigues."""
    angle = np.linalg.norm(v, axis=-1)[:, None, None]
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k = k - np.swapaxes(k, -1, -2)
    safe = np.where(angle > 0.0, angle, 1.0)   # k = 0 where the angle is 0
    return np.eye(3) + np.sin(angle) / safe * k + (1.0 - np.cos(angle)) / safe ** 2 * k @ k


def measure(levels: NoiseLevels, errors: SensorErrors, truth: dict[str, np.ndarray],
            propulsion: Propulsion, with_air_velocity: bool) -> dict[str, Stream]:
    """The interface streams (FLU/ENU) from the true grid histories of a flight.

    ``truth`` holds per-step arrays (N steps): ``position`` NED, ``velocity`` body FRD (ground),
    ``attitude`` (N, 3, 3) body FRD → NED, ``angular_velocity`` FRD, ``specific_force`` FRD,
    ``air_velocity`` FRD, ``controls`` (N, 4), ``thrust`` (N,). The thrust stream's moment is
    ``propulsion``'s moment of the measured thrust, so force and moment stay consistent.
    """
    n_steps = truth['position'].shape[0]
    idx = {s: sample_indices(s, n_steps) for s in SAMPLE_PLAN}
    stamps = {s: i * STEP_NS for s, i in idx.items()}
    i = idx['imu']
    streams = {'imu': Stream(stamps['imu'], {
        'angular_velocity': frames.frd_to_flu(truth['angular_velocity'][i]
                                              + errors.gyro_error(levels, slice(None))),
        'linear_acceleration': frames.frd_to_flu(truth['specific_force'][i]
                                                 + errors.accel_error(levels, slice(None))),
    })}
    i = idx['odom']
    attitude = truth['attitude'][i] @ _rotation_vector_matrix(levels.attitude * errors.attitude)
    streams['odom'] = Stream(stamps['odom'], {
        'position': frames.ned_to_enu(truth['position'][i] + levels.position * errors.position),
        'orientation': frames.quaternion_from_attitude_ned_frd(attitude),
        'linear_velocity': frames.frd_to_flu(truth['velocity'][i]
                                             + levels.velocity * errors.velocity),
        'angular_velocity': frames.frd_to_flu(truth['angular_velocity'][i]
                                              + levels.gyro * errors.odom_rate),
    })
    if with_air_velocity:
        i = idx['air_velocity']
        streams['air_velocity'] = Stream(stamps['air_velocity'], {
            'velocity': frames.frd_to_flu(truth['air_velocity'][i]
                                          + levels.air_velocity * errors.air_velocity)})
    i = idx['controls']
    streams['controls'] = Stream(stamps['controls'], {
        'position': truth['controls'][i] + levels.control * errors.control})
    i = idx['thrust']
    thrust = truth['thrust'][i] + levels.thrust * errors.thrust
    zeros = np.zeros_like(thrust)
    streams['thrust'] = Stream(stamps['thrust'], {
        'force': np.stack([thrust, zeros, zeros], axis=-1),
        'torque': frames.frd_to_flu(np.stack([zeros, propulsion.pitching_moment(thrust), zeros],
                                             axis=-1)),
    })
    return streams
