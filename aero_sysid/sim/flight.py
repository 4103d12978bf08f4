"""Fly a schedule of manoeuvres from trim and record the truth and the sensor streams.

:func:`simulate` integrates the aircraft with fixed-step RK4 (:data:`STEP` = 5 ms) from a trim
point, with the scheduled control increments fed through the servos, optional steady wind plus
Dryden turbulence, and an optional closed-loop controller. The returned :class:`FlightRecord`
holds the true histories on the integration grid, the interface streams as the sensors report
them (:func:`aero_sysid.sim.sensors.measure`) and the truth stream at the IMU stamps: the model
inputs the loads were computed with, the six coefficients (aerodynamic only; thrust is separate)
and their exact Jacobian.
"""

from dataclasses import dataclass
import math
from typing import Callable, Mapping, Optional, Sequence, Union

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim import sensors
from aero_sysid.sim.actuators import CONTROL_NAMES
from aero_sysid.sim.aerodynamics import AIRSPEED, ALPHA, BETA, COEFFICIENT_NAMES, INPUT_NAMES
from aero_sysid.sim.aircraft import (
    Aircraft,
    ANGULAR_VELOCITY,
    CONTROL_POSITION,
    Loads,
    POSITION,
    QUATERNION,
    VELOCITY,
)
from aero_sysid.sim.excitation import Manoeuvre, parse_manoeuvre, Schedule
from aero_sysid.sim.rigid_body import rk4_step
from aero_sysid.sim.sensors import NoiseLevels, SensorErrors, Stream
from aero_sysid.sim.trim import trim, TrimPoint
from aero_sysid.sim.turbulence import DrydenTurbulence, TURBULENCE_LEVELS

STEP = sensors.STEP_NS * 1e-9   # s, integration step; every stream is sampled on this grid


@dataclass(frozen=True)
class MeasuredState:
    """What a flight computer knows at a controller tick (body FRD, SI).

    The IMU quantities carry the flight's sensor errors (the same sample the bag's ``imu``
    message holds); attitude, air data and altitude are the true values (an ideal navigation
    and air-data solution).
    """

    angular_velocity: np.ndarray   # (3,) rad/s, gyro
    specific_force: np.ndarray     # (3,) m/s², accelerometer
    euler: tuple[float, float, float]  # roll, pitch, yaw (rad)
    airspeed: float                # m/s
    alpha: float                   # rad
    beta: float                    # rad
    altitude: float                # m above mean sea level
    controls: np.ndarray           # (4,) control positions (elevator, aileron, rudder, throttle)


Controller = Callable[[float, MeasuredState], Mapping[str, float]]


@dataclass(frozen=True)
class FlightRecord:
    """A simulated flight: truth on the integration grid, sensor streams, truth stream.

    Grid arrays have one row per integration step k at ``time[k] = k·STEP`` s: ``states``
    (N, 21) (layout in :mod:`aero_sysid.sim.aircraft`), ``commands`` (N, 4) servo commands,
    ``inputs`` (N, 11) true model inputs, ``coefficients`` (N, 6), ``specific_force`` (N, 3)
    body FRD m/s², ``thrust`` (N,) N, ``wind`` (N, 3) NED m/s. ``streams`` are the interface
    topics (FLU/ENU); ``truth`` (at the IMU stamps) has ``inputs``, ``coefficients`` and
    ``derivatives`` (M, 6, 11). Stamps are ns since the flight start.
    """

    aircraft: Aircraft
    trim: TrimPoint
    seed: int
    noise: NoiseLevels
    turbulence: str
    manoeuvres: tuple[tuple[str, float, float], ...]   # (name, start s, duration s)
    time: np.ndarray
    states: np.ndarray
    commands: np.ndarray
    inputs: np.ndarray
    coefficients: np.ndarray
    specific_force: np.ndarray
    thrust: np.ndarray
    wind: np.ndarray
    streams: dict[str, Stream]
    truth: Stream

    @property
    def duration(self) -> float:
        """Flight duration (s)."""
        return float(self.time.size * STEP)


def _increment_vector(values: Mapping[str, float]) -> np.ndarray:
    out = np.zeros(len(CONTROL_NAMES))
    for name, value in values.items():
        if name not in CONTROL_NAMES:
            raise ConfigError(f'controller returned unknown control {name!r} (controls: '
                              f'{", ".join(CONTROL_NAMES)})')
        out[CONTROL_NAMES.index(name)] = float(value)
    return out


def _measured(loads: Loads, x: np.ndarray, errors: SensorErrors, levels: NoiseLevels,
              imu_index: int) -> MeasuredState:
    phi, theta, psi = frames.euler_from_attitude(frames.quaternion_to_matrix(x[QUATERNION]))
    return MeasuredState(
        x[ANGULAR_VELOCITY] + errors.gyro_error(levels, imu_index),
        np.asarray(loads.specific_force) + errors.accel_error(levels, imu_index),
        (float(phi), float(theta), float(psi)), loads.inputs[AIRSPEED], loads.inputs[ALPHA],
        loads.inputs[BETA], float(-x[2]), x[CONTROL_POSITION].copy())


def _controller_period(controller_rate: float) -> int:
    """Integration steps between controller calls; the calls must land on IMU samples."""
    imu_period = sensors.SAMPLE_PLAN['imu'][0]
    ticks = 1.0 / (controller_rate * STEP * imu_period) if controller_rate > 0 else 0.0
    if round(ticks) < 1 or abs(ticks - round(ticks)) > 1e-9:
        raise ConfigError(f'controller_rate {controller_rate} Hz must divide the IMU rate '
                          f'{1.0 / (imu_period * STEP):g} Hz')
    return int(round(ticks)) * imu_period


@dataclass(frozen=True)
class _Histories:
    """Per-step arrays filled by :func:`_integrate` (see :class:`FlightRecord`)."""

    states: np.ndarray
    commands: np.ndarray
    inputs: np.ndarray
    coefficients: np.ndarray
    specific_force: np.ndarray
    thrust: np.ndarray
    air_velocity: np.ndarray


def _integrate(ac: Aircraft, x0: np.ndarray, commands_h: np.ndarray, wind_h: np.ndarray,
               wind_rate: np.ndarray, controller: Optional[Controller], ctrl_period: int,
               errors: SensorErrors, levels: NoiseLevels) -> _Histories:
    """RK4 over ``len(wind_rate)`` steps; inputs tabulated at half steps (2N+1 rows).

    The loads of each step's first stage (the state at the step start) are recorded.
    """
    n = wind_rate.shape[0]
    h = _Histories(np.empty((n, x0.size)), np.empty((n, len(CONTROL_NAMES))),
                   np.empty((n, len(INPUT_NAMES))), np.empty((n, len(COEFFICIENT_NAMES))),
                   np.empty((n, 3)), np.empty(n), np.empty((n, 3)))
    command_list, wind_list, rate_list = commands_h.tolist(), wind_h.tolist(), wind_rate.tolist()
    imu_period = sensors.SAMPLE_PLAN['imu'][0]
    increment = np.zeros(len(CONTROL_NAMES))
    x = x0.copy()
    for k in range(n):
        if increment.any():
            cmds = ac.actuators.clip(commands_h[2 * k:2 * k + 3] + increment).tolist()
        else:
            cmds = command_list[2 * k:2 * k + 3]
        winds, rates = wind_list[2 * k:2 * k + 3], rate_list[k]
        first: list[Loads] = []

        def derivative(stage: int, xs: np.ndarray) -> np.ndarray:
            xdot, loads = ac.evaluate(xs, cmds[stage], winds[stage], rates[stage])
            if not first:
                first.append(loads)
            return np.array(xdot)

        h.states[k] = x
        x = rk4_step(derivative, x, STEP)
        x[QUATERNION] /= math.sqrt(float(x[QUATERNION] @ x[QUATERNION]))
        if not np.all(np.isfinite(x)):
            raise ConfigError(f'simulation diverged at t = {k * STEP:.3f} s')
        loads = first[0]
        h.commands[k] = cmds[0]
        h.inputs[k] = loads.inputs
        h.coefficients[k] = loads.coefficients
        h.specific_force[k] = loads.specific_force
        h.thrust[k] = loads.thrust
        h.air_velocity[k] = loads.air_velocity
        if controller is not None and k % ctrl_period == 0:
            measured = _measured(loads, h.states[k], errors, levels, k // imu_period)
            increment = _increment_vector(controller(k * STEP, measured))
    return h


def simulate(vehicle: Vehicle, manoeuvres: Sequence[Union[str, Manoeuvre]], *,
             airspeed: float = 23.0, altitude: float = 150.0, ground_elevation: float = 0.0,
             noise: Union[str, float, NoiseLevels] = 'none', turbulence: str = 'none',
             wind: tuple[float, float, float] = (0.0, 0.0, 0.0), seed: int = 0,
             duration: Optional[float] = None, controller: Optional[Controller] = None,
             controller_rate: float = 50.0, aircraft: Optional[Aircraft] = None) -> FlightRecord:
    """Fly ``manoeuvres`` back to back from trim, heading north, and record everything.

    Parameters
    ----------
    vehicle : the vehicle constants (mass, inertia, geometry, density setting); ignored when
        ``aircraft`` is given.
    manoeuvres : :class:`~aero_sysid.sim.excitation.Manoeuvre` objects or specs such as
        ``'doublet:amplitude=0.05'`` (see :func:`~aero_sysid.sim.excitation.parse_manoeuvre`).
    airspeed, altitude : trim airspeed (m/s) and altitude above mean sea level (m); default
        23 m/s at 150 m.
    ground_elevation : terrain height (m above mean sea level, default 0); the Dryden scales
        use the height above it.
    noise : ``'none'`` (default), ``'realistic'``, a multiplier of the realistic level, or
        a :class:`~aero_sysid.sim.sensors.NoiseLevels`.
    turbulence : the Dryden (MIL-F-8785C) level, ``'none'`` (default), ``'light'`` or
        ``'moderate'``.
    wind : steady wind (NED, m/s), default calm. With wind or turbulence the streams include
        ``air_velocity``.
    seed : seeds three independent generators (manoeuvres, turbulence, sensor errors), so the
        same seed gives the same turbulence and error realisation at any noise level.
    duration : total flight time (s); default the schedule's length. Longer holds trim at the
        end; shorter cuts the schedule.
    controller, controller_rate : optional closed loop, called as ``controller(t, measured)``
        every 1/``controller_rate`` s (default 50 Hz, which must divide the 100 Hz IMU rate) at
        IMU sample times, with ``t`` in s since the start and a :class:`MeasuredState`. It returns
        control increments by name (e.g. ``{'elevator': -0.5 * q}``, rad / throttle fraction)
        that are added to the scheduled command and held until its next call; they take effect
        one integration step (5 ms) after the call, the loop's computation delay.
    aircraft : aerodynamic, propulsion and actuator models (default: the RPV models with
        ``vehicle``).

    Raises ConfigError for a bad manoeuvre, level or rate, or a flight condition with no trim.
    """
    if turbulence not in TURBULENCE_LEVELS:
        raise ConfigError(f'--turbulence {turbulence!r} unknown (choose from '
                          f'{", ".join(TURBULENCE_LEVELS)})')
    levels = noise if isinstance(noise, NoiseLevels) else sensors.noise_levels(noise)
    ac = aircraft if aircraft is not None else Aircraft(vehicle)
    rng_excitation, rng_turbulence, rng_sensors = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    schedule = Schedule(tuple(parse_manoeuvre(m, rng_excitation) if isinstance(m, str) else m
                              for m in manoeuvres))
    total = schedule.duration if duration is None else float(duration)
    n = int(round(total / STEP))
    if n < 2:
        raise ConfigError(f'flight duration {total} s is too short')
    ctrl_period = _controller_period(controller_rate) if controller is not None else 0
    point = trim(ac, airspeed, altitude, wind=wind)

    half_times = np.arange(2 * n + 1) * (0.5 * STEP)
    commands_h = ac.actuators.clip(point.controls + schedule.increments(half_times))
    wind_h = np.broadcast_to(np.asarray(wind, dtype=float), (2 * n + 1, 3)).copy()
    wind_rate = np.zeros((n, 3, 3))
    if turbulence != 'none':
        gusts = DrydenTurbulence.at(turbulence, airspeed, altitude - ground_elevation,
                                    ac.vehicle.span).sample(n, STEP, rng_turbulence)
        wind_h += gusts.velocity          # gust axes = NED when heading north
        wind_rate = gusts.rate
    errors = SensorErrors.draw(n, rng_sensors)
    h = _integrate(ac, point.state, commands_h, wind_h, wind_rate, controller, ctrl_period,
                   errors, levels)

    truth_grid = {
        'position': h.states[:, POSITION], 'velocity': h.states[:, VELOCITY],
        'attitude': frames.quaternion_to_matrix(h.states[:, QUATERNION]),
        'angular_velocity': h.states[:, ANGULAR_VELOCITY], 'specific_force': h.specific_force,
        'air_velocity': h.air_velocity, 'controls': h.states[:, CONTROL_POSITION],
        'thrust': h.thrust,
    }
    has_air = turbulence != 'none' or bool(np.any(np.asarray(wind) != 0.0))
    streams = sensors.measure(levels, errors, truth_grid, ac.propulsion, has_air)
    i = sensors.sample_indices('imu', n)
    truth = Stream(i * sensors.STEP_NS, {'inputs': h.inputs[i],
                                         'coefficients': h.coefficients[i],
                                         'derivatives': ac.aero.jacobian(h.inputs[i])})
    flown = tuple((m.name, float(s), m.duration)
                  for m, s in zip(schedule.manoeuvres, schedule.starts) if s < total)
    return FlightRecord(ac, point, seed, levels, turbulence, flown, np.arange(n) * STEP,
                        h.states, h.commands, h.inputs, h.coefficients, h.specific_force,
                        h.thrust, wind_h[0:-1:2], streams, truth)
