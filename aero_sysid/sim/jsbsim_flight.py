"""Fly an excitation card on JSBSim and record it in the package's bag contract, with truth.

:func:`fly` trims a development aircraft (:data:`jsbsim_model.DEVELOPMENT_AIRCRAFT`), flies a
schedule of manoeuvres (:func:`default_card`: doublets and 3-2-1-1s on each surface, a steady
sideslip, throttle steps, multisines on all four controls) with a simple pilot (pitch
attitude and altitude hold, wings level, yaw damper, airspeed hold on the throttle) adding its
corrections to the excitation at every JSBSim step, and samples every stream at ``rate`` Hz on
one clock. (A pilot held over each sample interval steps the surfaces at ``rate`` Hz, and the
instantaneous truth at a sample then misses the actuator's lag within the interval that the
gyro's motion averages: at 50 Hz the c310's measured Cm read 7 % low against the truth even
at frequencies below 1 Hz.) Optional
MIL-F-8785C (Dryden) turbulence is JSBSim's own, with its frame turned with the airframe
(:func:`_face_turbulence`). :func:`write_flight_bag` writes the result:
``imu``, ``odom``, ``air_velocity``, ``controls``, ``thrust`` in the interface frames (base_link
FLU, world ENU) and the answer key ``truth/coefficients``, ``truth/inputs`` and, when computed,
``truth/derivatives`` (see :mod:`aero_sysid.sim.jsbsim_model` for how they are exact).

Sensor errors reuse the levels of :class:`~aero_sysid.sim.sensors.NoiseLevels` (white noise on
every sample, constant gyro and accelerometer biases). The IMU is at the centre of gravity:
gyro = JSBSim's inertial body rates, accelerometer = total non-gravitational force / mass.
"""

from dataclasses import dataclass
import math
from pathlib import Path
import time
from typing import Any, Optional, Sequence, Union

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.messages import frames
from aero_sysid.messages.arrays import encode, LabelledArray, rosbags_types
from aero_sysid.messages.bagio import BagWriter, TYPESTORE
from aero_sysid.sampling.samples import ALL_COEFFICIENTS
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim import jsbsim_model as jm
from aero_sysid.sim.actuators import CONTROL_NAMES
from aero_sysid.sim.aerodynamics import INPUT_NAMES
from aero_sysid.sim.bag_export import START_TIME_NS
from aero_sysid.sim.excitation import (
    doublet,
    hold,
    Manoeuvre,
    multisine,
    Schedule,
    smooth_step,
    three_two_one_one,
    throttle_steps,
)
from aero_sysid.sim.sensors import noise_levels, NoiseLevels

# JSBSim MIL-F-8785C turbulence: level → (wind at 20 ft AGL in kt, exceedance-probability index).
TURBULENCE = {'none': (0.0, 0), 'light': (15.0, 3), 'moderate': (30.0, 4), 'severe': (45.0, 6)}
KT = 1852.0 / 3600.0   # m/s per knot
# JSBSim keeps a wind azimuth only while some mean wind blows (setting it in still air resets it
# to 0), so turbulent flights carry this trace of one (ft/s; 3e-10 m/s: nothing any load feels).
TRACE_WIND_FPS = 1e-9
_WGS84_A, _WGS84_E2 = 6378137.0, 6.69437999014e-3


@dataclass(frozen=True)
class PilotGains:
    """Pilot loops adding to the excitation (package signs; rad, s, m, m/s)."""

    pitch: float = 1.0          # rad elevator per rad pitch-attitude error
    pitch_rate: float = 0.3     # rad elevator per rad/s pitch rate
    altitude: float = 0.002     # rad pitch-attitude reference per m altitude error (±3°)
    roll: float = 0.5           # rad aileron per rad bank
    roll_rate: float = 0.1      # rad aileron per rad/s roll rate
    yaw_rate: float = 0.3       # rad rudder per rad/s yaw rate
    airspeed: float = 0.02      # throttle per m/s airspeed error (±0.2)


@dataclass(frozen=True)
class JSBSimFlight:
    """A recorded JSBSim flight: interface streams and truth at the ``time`` stamps (s).

    ``streams``: 'gyro', 'accel' (N, 3) base_link FLU; 'position' (N, 3) ENU m from the start
    (z: altitude MSL); 'orientation' (N, 4) base_link → ENU quaternion (x, y, z, w);
    'ground_velocity', 'air_velocity' (N, 3) FLU m/s; 'controls' (N, 4) in
    :data:`CONTROL_NAMES` order; 'thrust_force' (N, 3) N and 'thrust_torque' (N, 3) N·m about
    the CG, FLU. ``truth_inputs`` (N, 11), ``truth_coefficients`` (N, 6) and
    ``truth_derivatives`` (N, 6, 11) or None; ``manoeuvres``: (name, start s, duration s).
    """

    aircraft: str
    vehicle: Vehicle
    trim: jm.TrimPoint
    rate: float
    noise: NoiseLevels
    turbulence: str
    seed: int
    manoeuvres: tuple[tuple[str, float, float], ...]
    time: np.ndarray
    streams: dict[str, np.ndarray]
    truth_inputs: np.ndarray
    truth_coefficients: np.ndarray
    truth_derivatives: Optional[np.ndarray]
    wall_time: float   # s spent flying (with derivatives)


def sideslip(amplitude: float = math.radians(4.0), dwell: float = 5.0, ramp: float = 1.0,
             settle: float = 4.0) -> Manoeuvre:
    """Steady sideslip: rudder eased to ``amplitude`` rad, held ``dwell`` s, eased back.

    The pilot's wings-level loop supplies the opposite aileron.
    """
    column = CONTROL_NAMES.index('rudder')

    def increments(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, len(CONTROL_NAMES)))
        out[:, column] = amplitude * (smooth_step(t - 0.5, ramp)
                                      - smooth_step(t - 0.5 - ramp - dwell, ramp))
        return out
    return Manoeuvre('sideslip', 0.5 + 2.0 * ramp + dwell + settle, increments)


def default_card(aircraft: str, rng: np.random.Generator, scale: float = 1.0) -> list[Manoeuvre]:
    """The standard excitation card (about 95 s) of ``aircraft``, amplitudes × ``scale``.

    Pulse widths follow the aircraft's :attr:`~jm.FlightCondition.pulse`; amplitudes are the
    package's defaults (2° elevator, 3° aileron and rudder, 0.1 throttle).
    """
    jm.check_aircraft(aircraft)
    pulse = jm.DEVELOPMENT_AIRCRAFT[aircraft].pulse
    amp = {'elevator': math.radians(2.0) * scale, 'aileron': math.radians(3.0) * scale,
           'rudder': math.radians(3.0) * scale, 'throttle': 0.1 * scale}
    card = [hold(2.0)]
    for axis in ('elevator', 'aileron', 'rudder'):
        card += [doublet(axis, amp[axis], pulse=pulse),
                 three_two_one_one(axis, amp[axis], unit=pulse / 2.0)]
    card += [sideslip(amp['rudder'] * 4.0 / 3.0),
             throttle_steps(amp['throttle'], dwell=5.0),
             multisine(CONTROL_NAMES, [amp[a] for a in CONTROL_NAMES], duration=20.0,
                       f_min=0.1, f_max=1.5, rng=rng),
             hold(2.0)]
    return card


def _turbulence(fdm: Any, level: str, seed: int) -> None:
    if level not in TURBULENCE:
        raise ConfigError(f'turbulence {level!r} unknown (choose from {", ".join(TURBULENCE)})')
    wind_kt, severity = TURBULENCE[level]
    if level == 'none':
        fdm['atmosphere/turb-type'] = 0
        return
    fdm['atmosphere/randomseed'] = seed
    fdm['atmosphere/turb-type'] = 3   # ttMilspec: MIL-F-8785C Dryden
    fdm['atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps'] = wind_kt * KT / jm.FT
    fdm['atmosphere/turbulence/milspec/severity'] = severity
    for axis, speed in zip(jm.WIND_NED, (TRACE_WIND_FPS, 0.0, 0.0)):   # not the trim's residue
        fdm[axis] = speed


def _face_turbulence(fdm: Any) -> None:
    """Turn JSBSim's turbulence frame so its x axis runs along the relative wind, nose to tail.

    JSBSim generates its Dryden gusts in a frame turned by −``atmosphere/psiw-rad`` about the
    vertical and puts the rotational ones into body axes by the attitude, so the body pitch gust
    is cos(ψ + ψ_w) times its MIL-STD-1797A form plus a share of its roll gust. Left at the
    azimuth of the trim's round-off wind (0 or π by the sign of a 1e-13 ft/s residue), the pitch
    gust's sign was a coin toss per aircraft and the gusts leaked into each other as the heading
    wandered (DHC6, 0 to 70° over a flight: least squares' Cm_q̂ 49 % off). ψ_w = π − ψ, set at
    every step, gives the frozen field's q_g = −ẇ_g / V on every heading, the form
    :mod:`~aero_sysid.sampling.gusts` reconstructs. JSBSim's yaw gust, formed with the same sign
    from v_g, then comes out as −v̇_g / V, the opposite of the frozen field's ∂v_g/∂x: no frame
    gives both (the fit learns each gust input's coefficient, so only their sign differs).
    """
    fdm['atmosphere/psiw-rad'] = math.pi - fdm['attitude/psi-rad']


def _local_position(lat: float, lon: float, alt: float, lat0: float, lon0: float) -> np.ndarray:
    """East, north (m from the start, WGS84 radii of curvature) and altitude MSL (m)."""
    s2 = math.sin(lat0) ** 2
    meridian = _WGS84_A * (1.0 - _WGS84_E2) / (1.0 - _WGS84_E2 * s2) ** 1.5
    normal = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * s2)
    return np.array([(lon - lon0) * (normal + alt) * math.cos(lat0),
                     (lat - lat0) * (meridian + alt), alt])


def _pilot(fdm: Any, point: jm.TrimPoint, gains: PilotGains) -> np.ndarray:
    """Pilot corrections (elevator, aileron, rudder rad; throttle) from the true state."""
    phi, theta, _ = jm.vector(fdm, jm.EULER)
    p, q, r = jm.vector(fdm, jm.BODY_RATES)
    altitude_error = point.altitude - fdm['position/h-sl-meters']
    theta_ref = point.theta + float(np.clip(gains.altitude * altitude_error,
                                            -math.radians(3.0), math.radians(3.0)))
    speed_error = point.airspeed - fdm['velocities/vt-fps'] * jm.FT
    return np.array([gains.pitch * (theta - theta_ref) + gains.pitch_rate * q,
                     gains.roll * phi + gains.roll_rate * p, gains.yaw_rate * r,
                     float(np.clip(gains.airspeed * speed_error, -0.2, 0.2))])


def _apply(fdm: Any, point: jm.TrimPoint, gains: dict[str, float], delta: np.ndarray) -> None:
    """Command trim + ``delta`` (package units) through JSBSim's normalised commands."""
    for k, surface in enumerate(('elevator', 'aileron', 'rudder')):
        command = jm.SURFACE_COMMANDS[surface]
        fdm[command] = float(np.clip(point.commands[command] + delta[k] / gains[surface],
                                     -1.0, 1.0))
    jm.set_throttle(fdm, point.throttle + float(delta[3]))


def _record(fdm: Any, vehicle: Vehicle, origin: tuple[float, float]) -> dict[str, np.ndarray]:
    """True interface quantities now (aerospace FRD / NED, SI) plus truth inputs/coefficients."""
    mass = fdm['inertia/mass-slugs'] * jm.SLUG
    euler = jm.vector(fdm, jm.EULER)
    return {
        'gyro': jm.vector(fdm, jm.INERTIAL_RATES),
        'accel': jm.vector(fdm, jm.TOTAL_FORCES) * jm.LBF / mass,
        'position': _local_position(fdm['position/lat-geod-rad'], fdm['position/long-gc-rad'],
                                    fdm['position/h-sl-meters'], *origin),
        'attitude': frames.attitude_from_euler(*euler),
        'ground_velocity': jm.vector(fdm, jm.GROUND_VELOCITY) * jm.FT,
        'air_velocity': jm.vector(fdm, jm.AERO_VELOCITY) * jm.FT,
        'controls': np.append(jm.surfaces(fdm), jm.throttle_position(fdm)),
        'thrust_force': jm.vector(fdm, jm.PROP_FORCES) * jm.LBF,
        'thrust_torque': jm.vector(fdm, jm.PROP_MOMENTS) * jm.LBF * jm.FT,
        'inputs': jm.truth_inputs(fdm, vehicle),
        'coefficients': jm.truth_coefficients(fdm, vehicle),
    }


def _rotation(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) of small rotation vectors (N, 3) rad (Rodrigues)."""
    angle = np.linalg.norm(v, axis=-1)[:, None, None]
    k = np.zeros(v.shape[:-1] + (3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    k = k - np.swapaxes(k, -1, -2)
    safe = np.where(angle > 0.0, angle, 1.0)
    return np.eye(3) + np.sin(angle) / safe * k + (1.0 - np.cos(angle)) / safe ** 2 * k @ k


def _measure(truth: dict[str, np.ndarray], levels: NoiseLevels,
             rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Interface streams (FLU/ENU) of the true histories with sensor errors of ``levels``."""
    n = truth['gyro'].shape[0]

    def white(level: float, width: int = 3) -> np.ndarray:
        return level * rng.standard_normal((n, width))
    gyro_bias = levels.gyro_bias * rng.standard_normal(3)
    accel_bias = levels.accel_bias * rng.standard_normal(3)
    attitude = truth['attitude'] @ _rotation(white(levels.attitude))
    return {
        'gyro': frames.frd_to_flu(truth['gyro'] + gyro_bias + white(levels.gyro)),
        'accel': frames.frd_to_flu(truth['accel'] + accel_bias + white(levels.accel)),
        'position': truth['position'] + white(levels.position),
        'orientation': frames.quaternion_from_attitude_ned_frd(attitude),
        'ground_velocity': frames.frd_to_flu(truth['ground_velocity'] + white(levels.velocity)),
        'air_velocity': frames.frd_to_flu(truth['air_velocity'] + white(levels.air_velocity)),
        'controls': truth['controls'] + white(levels.control, 4),
        'thrust_force': frames.frd_to_flu(truth['thrust_force'] + white(levels.thrust)),
        'thrust_torque': frames.frd_to_flu(truth['thrust_torque']),
    }


def fly(aircraft: str, manoeuvres: Optional[Sequence[Manoeuvre]] = None, *,
        duration: Optional[float] = None, rate: float = 50.0, dt: float = 1.0 / 200.0,
        airspeed: Optional[float] = None, altitude: Optional[float] = None,
        noise: Union[str, float, NoiseLevels] = 'none', turbulence: str = 'none',
        seed: int = 0, derivatives: bool = True, heading: float = 0.0,
        pilot: PilotGains = PilotGains()) -> JSBSimFlight:
    """Trim development aircraft ``aircraft``, fly ``manoeuvres`` (default :func:`default_card`).

    ``duration`` s (default the schedule's length; longer holds trim), sampled at ``rate`` Hz
    (which must divide 1/``dt``; JSBSim steps ``dt`` s). ``airspeed`` m/s TAS and ``altitude`` m
    MSL default to the aircraft's :data:`~jm.DEVELOPMENT_AIRCRAFT` condition. ``noise`` as
    :func:`~aero_sysid.sim.sensors.noise_levels`; ``turbulence`` one of :data:`TURBULENCE`;
    ``seed`` fixes the multisine phases, the turbulence and the sensor errors. ``derivatives``:
    compute ``truth/derivatives`` (about 4 ms per sample). ``heading``: the trim's true heading
    (deg). Raises ConfigError for an unknown
    aircraft or level, a rate that does not divide the step, a failed trim, or a flight that
    leaves the envelope (|α| > 25°, |β| > 20°, bank > 60°).
    """
    condition = jm.DEVELOPMENT_AIRCRAFT.get(aircraft)
    jm.check_aircraft(aircraft)
    assert condition is not None
    levels = noise if isinstance(noise, NoiseLevels) else noise_levels(noise)
    steps = 1.0 / (rate * dt)
    if rate <= 0 or abs(steps - round(steps)) > 1e-9 or round(steps) < 1:
        raise ConfigError(f'rate {rate} Hz must divide the JSBSim step rate {1.0 / dt:g} Hz')
    per_sample = int(round(steps))
    rng_card, rng_sensors = (np.random.default_rng(s)
                             for s in np.random.SeedSequence(seed).spawn(2))
    schedule = Schedule(tuple(manoeuvres if manoeuvres is not None
                              else default_card(aircraft, rng_card)))
    total = schedule.duration if duration is None else float(duration)
    n = int(round(total * rate))
    if n < 2:
        raise ConfigError(f'flight duration {total} s is too short')

    started = time.perf_counter()
    fdm = jm.load_aircraft(aircraft, dt)
    point = jm.trim(fdm, airspeed if airspeed is not None else condition.airspeed,
                    altitude if altitude is not None else condition.altitude, heading=heading)
    vehicle = jm.vehicle_constants(fdm)
    evaluator = jm.AeroEvaluator(aircraft, vehicle)
    gains = evaluator.command_gains(point.commands)
    _turbulence(fdm, turbulence, seed)
    turbulent = turbulence != 'none'     # its frame is turned before every step
    origin = (fdm['position/lat-geod-rad'], fdm['position/long-gc-rad'])
    excitation = schedule.increments(np.arange(n * per_sample) * dt)

    rows: list[dict[str, np.ndarray]] = []
    jacobians = []
    for i in range(n):
        row = _record(fdm, vehicle, origin)
        _check_envelope(fdm, aircraft, i / rate)
        rows.append(row)
        if derivatives:
            held = jm.flight_snapshot(evaluator, fdm)
            jacobians.append(evaluator.jacobian(row['inputs'], held,
                                                fdm['position/h-sl-meters']))
        for k in range(per_sample):   # the pilot acts every step: see the module docstring
            _apply(fdm, point, gains,
                   _pilot(fdm, point, pilot) + excitation[i * per_sample + k])
            if turbulent:
                _face_turbulence(fdm)
            fdm.run()
    truth = {key: np.stack([r[key] for r in rows]) for key in rows[0]}
    flown = tuple((m.name, float(s), m.duration)
                  for m, s in zip(schedule.manoeuvres, schedule.starts) if s < total)
    return JSBSimFlight(aircraft, vehicle, point, rate, levels, turbulence, seed, flown,
                        np.arange(n) / rate, _measure(truth, levels, rng_sensors),
                        truth['inputs'], truth['coefficients'],
                        np.stack(jacobians) if derivatives else None,
                        time.perf_counter() - started)


def _check_envelope(fdm: Any, aircraft: str, t: float) -> None:
    alpha, beta = math.degrees(fdm['aero/alpha-rad']), math.degrees(fdm['aero/beta-rad'])
    bank = math.degrees(fdm['attitude/phi-rad'])
    if abs(alpha) > 25.0 or abs(beta) > 20.0 or abs(bank) > 60.0:
        raise ConfigError(f'{aircraft} left the envelope at t = {t:.2f} s (alpha {alpha:.1f}°, '
                          f'beta {beta:.1f}°, bank {bank:.1f}°)')


_T = TYPESTORE.types
_ARRAYS = rosbags_types(TYPESTORE)
TOPIC_ORDER = ('imu', 'truth/coefficients', 'truth/derivatives', 'truth/inputs', 'odom',
               'air_velocity', 'controls', 'thrust')


def _header(stamp_ns: int, frame_id: str) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 10 ** 9)
    return _T['std_msgs/msg/Header'](stamp=_T['builtin_interfaces/msg/Time'](sec=sec,
                                                                              nanosec=nanosec),
                                     frame_id=frame_id)


def _vector(v: np.ndarray) -> Any:
    return _T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _covariance(values: Sequence[float]) -> np.ndarray:
    return np.diag(np.asarray(values, dtype=float)).reshape(-1)


def _messages(flight: JSBSimFlight, i: int, stamp: int) -> dict[str, Any]:
    """Every topic's message of sample ``i`` at absolute stamp ``stamp`` ns."""
    s, lv = flight.streams, flight.noise
    unset = np.zeros(9)
    unset[0] = -1.0
    identity = _T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
    out = {'imu': _T['sensor_msgs/msg/Imu'](
        header=_header(stamp, 'base_link'), orientation=identity, orientation_covariance=unset,
        angular_velocity=_vector(s['gyro'][i]),
        angular_velocity_covariance=_covariance([lv.gyro ** 2] * 3),
        linear_acceleration=_vector(s['accel'][i]),
        linear_acceleration_covariance=_covariance([lv.accel ** 2] * 3))}
    p, q = s['position'][i], s['orientation'][i]
    pose = _T['geometry_msgs/msg/Pose'](
        position=_T['geometry_msgs/msg/Point'](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=_T['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]),
                                                       z=float(q[2]), w=float(q[3])))
    twist = _T['geometry_msgs/msg/Twist'](linear=_vector(s['ground_velocity'][i]),
                                          angular=_vector(s['gyro'][i]))
    out['odom'] = _T['nav_msgs/msg/Odometry'](
        header=_header(stamp, 'odom'), child_frame_id='base_link',
        pose=_T['geometry_msgs/msg/PoseWithCovariance'](
            pose=pose, covariance=_covariance([lv.position ** 2] * 3 + [lv.attitude ** 2] * 3)),
        twist=_T['geometry_msgs/msg/TwistWithCovariance'](
            twist=twist, covariance=_covariance([lv.velocity ** 2] * 3 + [lv.gyro ** 2] * 3)))
    out['air_velocity'] = _T['geometry_msgs/msg/Vector3Stamped'](
        header=_header(stamp, 'base_link'), vector=_vector(s['air_velocity'][i]))
    empty = np.zeros(0)
    out['controls'] = _T['sensor_msgs/msg/JointState'](
        header=_header(stamp, ''), name=list(CONTROL_NAMES),
        position=np.asarray(s['controls'][i], dtype=float), velocity=empty, effort=empty)
    out['thrust'] = _T['geometry_msgs/msg/WrenchStamped'](
        header=_header(stamp, 'base_link'),
        wrench=_T['geometry_msgs/msg/Wrench'](force=_vector(s['thrust_force'][i]),
                                              torque=_vector(s['thrust_torque'][i])))
    out['truth/coefficients'] = encode(LabelledArray(flight.truth_coefficients[i],
                                                     ALL_COEFFICIENTS, None), _ARRAYS)
    out['truth/inputs'] = encode(LabelledArray(flight.truth_inputs[i], INPUT_NAMES, None),
                                 _ARRAYS)
    if flight.truth_derivatives is not None:
        out['truth/derivatives'] = encode(LabelledArray(flight.truth_derivatives[i],
                                                        ALL_COEFFICIENTS, INPUT_NAMES), _ARRAYS)
    return out


def write_flight_bag(flight: JSBSimFlight, out: 'str | Path', *, storage: str = 'mcap',
                     overwrite: bool = False, start_ns: int = START_TIME_NS) -> Path:
    """Write ``flight`` as a rosbag2 at ``out`` (atomic, :class:`BagWriter`); returns the path.

    Every topic is stamped at the sample times (``start_ns`` + t); the log time is the stamp.
    Raises BagError if ``out`` exists (without ``overwrite``) or cannot be written.
    """
    stamps = start_ns + np.round(flight.time * 1e9).astype(np.int64)
    with BagWriter(out, storage, overwrite=overwrite) as writer:
        for i, stamp in enumerate(stamps.tolist()):
            messages = _messages(flight, i, stamp)
            for topic in TOPIC_ORDER:
                if topic in messages:
                    writer.write(topic, stamp, messages[topic])
    return Path(out)
