"""Real flight-test recorders emulated: their rates, stamp jitter, sensor placement and extras.

:func:`record` turns a simulated :class:`~aero_sysid.sim.flight.FlightRecord` into the streams a
given :class:`Recorder` would have logged in the same flight, as a new FlightRecord that
:func:`~aero_sysid.sim.bag_export.write_bag` writes like any other. Each stream is sampled at
its own rate (any rate: the true histories are interpolated, 4-point Lagrange on the 5 ms
integration grid), each stamp moved by up to ``jitter`` (the value is the truth at the jittered
stamp: the stamp is the measurement time). Placement: the accelerometer at ``imu_position``
reads f_cg + ω̇ × r + ω × (ω × r) (ω̇ by central differences on the grid); the air-data sensor at
``air_data_position`` sees v_cg + ω × r and its vane reads ``upwash`` × the local angle of
attack. Extras: a ``mass`` topic at ``mass_rate`` falling linearly by ``fuel_fraction`` of the
vehicle's mass over the flight, and ``static_temperature``/``static_pressure`` at
``air_data_rate`` (the ISA pressure at the altitude and the temperature giving the density the
flight was flown in, p/(R T): an atmosphere off ISA when the vehicle's fixed density is); no
thrust topic unless ``thrust``.

Fuel burn keeps the flown trajectory: a vehicle whose mass (and, with constant radii of
gyration, inertia) is m(t) flies it under loads m(t)/m0 times the simulated ones, so the
specific force and rates are unchanged and the truth coefficients and derivatives written are
the simulated ones times m(t)/m0. White sensor noise at the flight's levels (no bias) is added.
"""

from dataclasses import dataclass, replace
import math
from typing import Optional

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.messages.records import CELSIUS_TO_KELVIN
from aero_sysid.sampling.atmosphere import GAS_CONSTANT, isa_pressure
from aero_sysid.sim.aerodynamics import AIRSPEED, ALPHA, BETA
from aero_sysid.sim.aircraft import ANGULAR_VELOCITY, CONTROL_POSITION, POSITION, QUATERNION
from aero_sysid.sim.flight import FlightRecord, STEP
from aero_sysid.sim.sensors import Stream

NS = 1_000_000_000


@dataclass(frozen=True)
class Recorder:
    """What a flight-test recorder logs (rates in Hz, positions base_link m from the CG)."""

    imu_rate: float = 100.0
    state_rate: float = 50.0        # odom, air_velocity and controls
    jitter: float = 0.0             # s, the largest stamp error (uniform)
    imu_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    air_data_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    upwash: float = 1.0
    fuel_fraction: float = 0.0      # mass lost over the flight, share of the vehicle's
    mass_rate: float = 1.0          # Hz of the mass topic (with fuel_fraction > 0)
    air_data_rate: float = 0.0      # Hz of static_temperature/static_pressure (0: none)
    thrust: bool = False

    def __post_init__(self) -> None:
        for name in ('imu_rate', 'state_rate', 'mass_rate'):
            if not 0.0 < getattr(self, name) <= 2000.0:
                raise ConfigError(f'recorder {name} must be in (0, 2000] Hz')
        if not 0.0 <= self.jitter < 0.25 / max(self.imu_rate, self.state_rate):
            raise ConfigError('recorder jitter must be >= 0 and under a quarter period')
        if not 0.0 <= self.fuel_fraction < 0.5 or self.air_data_rate < 0.0:
            raise ConfigError('recorder fuel_fraction must be in [0, 0.5), air_data_rate >= 0')


# The recorders the tests and docs use: a 10 Hz logger of everything with 5 µs of stamp jitter,
# and a 400 Hz IMU with 50 Hz state; both with a boom vane and an IMU off the CG.
_IMU_AT, _VANE_AT = (0.30, 0.05, -0.08), (1.20, 0.0, 0.10)
RECORDERS = {
    '10hz': Recorder(imu_rate=10.0, state_rate=10.0, jitter=5e-6, imu_position=_IMU_AT,
                     air_data_position=_VANE_AT),
    '400hz': Recorder(imu_rate=400.0, state_rate=50.0, jitter=5e-6, imu_position=_IMU_AT,
                      air_data_position=_VANE_AT),
}


def _at(grid: np.ndarray, times: np.ndarray) -> np.ndarray:
    """``grid`` (N, ...) sampled every STEP s, at ``times`` (M,) s: 4-point Lagrange."""
    n = grid.shape[0]
    x = np.asarray(times, dtype=float) / STEP
    k = np.clip(np.floor(x).astype(int), 1, n - 3)
    u = x - k
    weights = (-u * (u - 1) * (u - 2) / 6, (u + 1) * (u - 1) * (u - 2) / 2,
               -(u + 1) * u * (u - 2) / 2, (u + 1) * u * (u - 1) / 6)
    out = np.zeros((x.size,) + grid.shape[1:])
    for j, w in enumerate(weights):
        out += w.reshape((-1,) + (1,) * (grid.ndim - 1)) * grid[k - 1 + j]
    return out


def _stamps(rate: float, duration: float, jitter: float, rng: np.random.Generator,
            phase: float = 0.0) -> np.ndarray:
    """Stamps (ns since the start) at ``rate`` Hz within the flight, each jittered."""
    period = 1.0 / rate
    nominal = np.arange(phase + period, duration - 3 * STEP, period)
    moved = nominal + rng.uniform(-jitter, jitter, nominal.size)
    return np.round(moved * NS).astype(np.int64)


def _air_velocity(inputs: np.ndarray) -> np.ndarray:
    """Air-relative velocity (M, 3) body FRD of the true model inputs (V, α, β)."""
    v, a, b = inputs[:, AIRSPEED], inputs[:, ALPHA], inputs[:, BETA]
    return np.stack([v * np.cos(a) * np.cos(b), v * np.sin(b), v * np.sin(a) * np.cos(b)], -1)


def record(flight: FlightRecord, recorder: Recorder, *, seed: int = 0,
           noise: Optional[bool] = None) -> FlightRecord:
    """``flight`` as ``recorder`` logs it (module docstring).

    ``noise``: add the flight's white sensor noise (default: when its levels are not zero).
    """
    rng = np.random.default_rng(seed)
    lv = flight.noise
    noisy = (lv.gyro > 0.0) if noise is None else noise
    scale = 1.0 if noisy else 0.0
    duration = flight.duration
    states = flight.states
    rates_grid = states[:, ANGULAR_VELOCITY]
    m0 = flight.aircraft.vehicle.mass

    def mass_at(t_ns: np.ndarray) -> np.ndarray:
        return m0 * (1.0 - recorder.fuel_fraction * (t_ns / NS) / duration)

    def white(shape: tuple[int, ...], level: float) -> np.ndarray:
        return scale * level * rng.standard_normal(shape)

    streams: dict[str, Stream] = {}
    t = _stamps(recorder.imu_rate, duration, recorder.jitter, rng)
    ts = t / NS
    w = _at(rates_grid, ts)
    w_dot = _at(np.gradient(rates_grid, STEP, axis=0), ts)
    r_imu = frames.flu_to_frd(np.asarray(recorder.imu_position, dtype=float))
    f = _at(flight.specific_force, ts) + np.cross(w_dot, r_imu) \
        + np.cross(w, np.cross(w, r_imu))
    streams['imu'] = Stream(t, {
        'angular_velocity': frames.frd_to_flu(w + white(w.shape, lv.gyro)),
        'linear_acceleration': frames.frd_to_flu(f + white(f.shape, lv.accel))})
    inputs = _at(flight.inputs, ts)
    factor = mass_at(t) / m0
    truth = Stream(t, {'inputs': inputs,
                       'coefficients': _at(flight.coefficients, ts) * factor[:, None],
                       'derivatives': flight.aircraft.aero.jacobian(inputs)
                       * factor[:, None, None]})

    t = _stamps(recorder.state_rate, duration, recorder.jitter, rng)
    ts = t / NS
    attitude = frames.quaternion_to_matrix(frames.normalise_quaternion(
        _at(states[:, QUATERNION], ts)))
    position = _at(states[:, POSITION], ts)
    streams['odom'] = Stream(t, {
        'position': frames.ned_to_enu(position + white(position.shape, lv.position)),
        'orientation': frames.quaternion_from_attitude_ned_frd(attitude),
        'linear_velocity': frames.frd_to_flu(_at(states[:, 3:6], ts)
                                             + white((t.size, 3), lv.velocity)),
        'angular_velocity': frames.frd_to_flu(_at(rates_grid, ts))})
    w = _at(rates_grid, ts)
    sensor = _air_velocity(_at(flight.inputs, ts)) + np.cross(
        w, frames.flu_to_frd(np.asarray(recorder.air_data_position, dtype=float)))
    speed = np.linalg.norm(sensor, axis=-1)
    vane = recorder.upwash * np.arctan2(sensor[:, 2], sensor[:, 0])
    side = np.arcsin(np.clip(sensor[:, 1] / speed, -1.0, 1.0))
    measured = np.stack([speed * np.cos(side) * np.cos(vane), speed * np.sin(side),
                         speed * np.cos(side) * np.sin(vane)], -1)
    streams['air_velocity'] = Stream(t, {'velocity': frames.frd_to_flu(
        measured + white(measured.shape, lv.air_velocity))})
    streams['controls'] = Stream(t, {'position': _at(states[:, CONTROL_POSITION], ts)
                                     + white((t.size, 4), lv.control)})
    if recorder.thrust:
        streams['thrust'] = flight.streams['thrust']
    if recorder.fuel_fraction > 0.0:
        t = _stamps(recorder.mass_rate, duration, 0.0, rng, phase=-0.5 / recorder.mass_rate)
        streams['mass'] = Stream(t, {'data': mass_at(t)})
    if recorder.air_data_rate > 0.0:
        t = _stamps(recorder.air_data_rate, duration, recorder.jitter, rng)
        altitude = -_at(states[:, POSITION], t / NS)[:, 2]
        pressure = np.asarray(isa_pressure(altitude))
        temperature = pressure / (GAS_CONSTANT * np.asarray(
            flight.aircraft.vehicle.density(altitude)))
        streams['static_temperature'] = Stream(t, {'temperature': temperature - CELSIUS_TO_KELVIN})
        streams['static_pressure'] = Stream(t, {'pressure': pressure})
    if not math.isfinite(float(truth.data['coefficients'].sum())):
        raise ConfigError('recorder: the flight is too short to interpolate')
    return replace(flight, streams=streams, truth=truth)
