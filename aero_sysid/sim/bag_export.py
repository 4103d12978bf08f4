"""Write a simulated flight as rosbag2, exactly as a vehicle would publish it, plus its truth.

Topics (docs/interface.md): ``imu``, ``odom``, ``controls``, ``thrust`` and, with wind or
turbulence, ``air_velocity``; the answer key ``truth/coefficients`` (CL, CD, Cm, CY, Cl, Cn),
``truth/inputs`` (the 11 model inputs) and ``truth/derivatives`` (6 × 11), labelled
``Float64MultiArray`` messages at the IMU stamps. Every message's log time is its
``header.stamp`` (truth arrays have no header: their log time is the IMU stamp). Messages are
written in stamp order, ties in a fixed topic order, so a flight always gives the same bytes.
Frames: ``imu``/``air_velocity``/``thrust`` in ``base_link``; ``odom`` in ``odom`` (ENU) with
child ``base_link``. The IMU orientation is unset (``orientation_covariance[0] = -1``).
"""

from pathlib import Path
from typing import Any, Callable

import numpy as np

from aero_sysid.messages.arrays import encode, LabelledArray, rosbags_types
from aero_sysid.messages.bagio import BagWriter, TYPESTORE
from aero_sysid.sim.actuators import CONTROL_NAMES
from aero_sysid.sim.aerodynamics import COEFFICIENT_NAMES, INPUT_NAMES
from aero_sysid.sim.flight import FlightRecord

START_TIME_NS = 1_700_000_000 * 10 ** 9    # stamp of the flight start (2023-11-14 22:13:20 UTC)
TOPIC_ORDER = ('imu', 'truth/coefficients', 'truth/derivatives', 'truth/inputs', 'odom',
               'air_velocity', 'controls', 'thrust', 'mass', 'static_temperature',
               'static_pressure')

_T = TYPESTORE.types
_ARRAYS = rosbags_types(TYPESTORE)


def _header(stamp_ns: int, frame_id: str) -> Any:
    sec, nanosec = divmod(int(stamp_ns), 10 ** 9)
    return _T['std_msgs/msg/Header'](stamp=_T['builtin_interfaces/msg/Time'](sec=sec,
                                                                              nanosec=nanosec),
                                     frame_id=frame_id)


def _vector(v: 'list[float]') -> Any:
    return _T['geometry_msgs/msg/Vector3'](x=v[0], y=v[1], z=v[2])


def _diagonal(values: 'list[float]') -> np.ndarray:
    return np.diag(np.asarray(values, dtype=float)).reshape(-1)


def _builders(record: FlightRecord) -> dict[str, tuple[np.ndarray, Callable[[int, int], Any]]]:
    """Topic → (stamps ns since start, ``build(i, stamp_ns)`` of sample i's message)."""
    lv = record.noise
    streams = {name: (s.stamps_ns, {k: v.tolist() for k, v in s.data.items()})
               for name, s in record.streams.items()}
    out: dict[str, tuple[np.ndarray, Callable[[int, int], Any]]] = {}

    stamps, d = streams['imu']
    unset = np.zeros(9)
    unset[0] = -1.0
    gyro_cov, accel_cov = _diagonal([lv.gyro ** 2] * 3), _diagonal([lv.accel ** 2] * 3)
    identity = _T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)

    def imu(i: int, t: int, d: dict[str, Any] = d) -> Any:
        return _T['sensor_msgs/msg/Imu'](
            header=_header(t, 'base_link'), orientation=identity, orientation_covariance=unset,
            angular_velocity=_vector(d['angular_velocity'][i]),
            angular_velocity_covariance=gyro_cov,
            linear_acceleration=_vector(d['linear_acceleration'][i]),
            linear_acceleration_covariance=accel_cov)
    out['imu'] = (stamps, imu)

    stamps, d = streams['odom']
    pose_cov = _diagonal([lv.position ** 2] * 3 + [lv.attitude ** 2] * 3)
    twist_cov = _diagonal([lv.velocity ** 2] * 3 + [lv.gyro ** 2] * 3)

    def odom(i: int, t: int, d: dict[str, Any] = d) -> Any:
        p, q = d['position'][i], d['orientation'][i]
        pose = _T['geometry_msgs/msg/Pose'](
            position=_T['geometry_msgs/msg/Point'](x=p[0], y=p[1], z=p[2]),
            orientation=_T['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))
        twist = _T['geometry_msgs/msg/Twist'](linear=_vector(d['linear_velocity'][i]),
                                              angular=_vector(d['angular_velocity'][i]))
        return _T['nav_msgs/msg/Odometry'](
            header=_header(t, 'odom'), child_frame_id='base_link',
            pose=_T['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=pose_cov),
            twist=_T['geometry_msgs/msg/TwistWithCovariance'](twist=twist, covariance=twist_cov))
    out['odom'] = (stamps, odom)

    if 'air_velocity' in streams:
        stamps, d = streams['air_velocity']

        def air(i: int, t: int, d: dict[str, Any] = d) -> Any:
            return _T['geometry_msgs/msg/Vector3Stamped'](header=_header(t, 'base_link'),
                                                          vector=_vector(d['velocity'][i]))
        out['air_velocity'] = (stamps, air)

    stamps, d = streams['controls']
    empty = np.zeros(0)

    def controls(i: int, t: int, d: dict[str, Any] = d) -> Any:
        return _T['sensor_msgs/msg/JointState'](
            header=_header(t, ''), name=list(CONTROL_NAMES),
            position=np.array(d['position'][i]), velocity=empty, effort=empty)
    out['controls'] = (stamps, controls)

    if 'thrust' in streams:   # an emulated recorder may have none (sim/recorder.py)
        stamps, d = streams['thrust']

        def thrust(i: int, t: int, d: dict[str, Any] = d) -> Any:
            wrench = _T['geometry_msgs/msg/Wrench'](force=_vector(d['force'][i]),
                                                    torque=_vector(d['torque'][i]))
            return _T['geometry_msgs/msg/WrenchStamped'](header=_header(t, 'base_link'),
                                                         wrench=wrench)
        out['thrust'] = (stamps, thrust)
    out.update(_recorder_builders(streams))

    truth = record.truth.data
    labels = {'truth/coefficients': (truth['coefficients'], COEFFICIENT_NAMES, None),
              'truth/inputs': (truth['inputs'], INPUT_NAMES, None),
              'truth/derivatives': (truth['derivatives'], COEFFICIENT_NAMES, INPUT_NAMES)}
    for topic, (values, rows, cols) in labels.items():
        def array(i: int, t: int, values: np.ndarray = values, rows: Any = rows,
                  cols: Any = cols) -> Any:
            return encode(LabelledArray(values[i], rows, cols), _ARRAYS)
        out[topic] = (record.truth.stamps_ns, array)
    return out


def _recorder_builders(streams: dict[str, tuple[np.ndarray, dict[str, Any]]]
                       ) -> dict[str, tuple[np.ndarray, Callable[[int, int], Any]]]:
    """The mass and static air-data topics of an emulated recorder (when it has them)."""
    out: dict[str, tuple[np.ndarray, Callable[[int, int], Any]]] = {}
    if 'mass' in streams:
        stamps, d = streams['mass']

        def mass(i: int, t: int, d: dict[str, Any] = d) -> Any:
            return _T['std_msgs/msg/Float64'](data=d['data'][i])
        out['mass'] = (stamps, mass)
    if 'static_temperature' in streams:
        stamps, d = streams['static_temperature']

        def temperature(i: int, t: int, d: dict[str, Any] = d) -> Any:
            return _T['sensor_msgs/msg/Temperature'](
                header=_header(t, 'base_link'), temperature=d['temperature'][i], variance=0.0)
        out['static_temperature'] = (stamps, temperature)
    if 'static_pressure' in streams:
        stamps, d = streams['static_pressure']

        def pressure(i: int, t: int, d: dict[str, Any] = d) -> Any:
            return _T['sensor_msgs/msg/FluidPressure'](
                header=_header(t, 'base_link'), fluid_pressure=d['pressure'][i], variance=0.0)
        out['static_pressure'] = (stamps, pressure)
    return out


def write_bag(record: FlightRecord, out: 'str | Path', *, storage: str = 'mcap',
              overwrite: bool = False, compression: str = 'none',
              start_ns: int = START_TIME_NS) -> Path:
    """Write ``record`` as a rosbag2 at ``out``, atomically (see ``messages.bagio.BagWriter``).

    ``start_ns`` is the absolute stamp of the flight's t = 0. Returns the bag path. Raises
    BagError if ``out`` exists (without ``overwrite``) or cannot be written.
    """
    builders = _builders(record)
    order = []
    for rank, topic in enumerate(t for t in TOPIC_ORDER if t in builders):
        stamps = builders[topic][0]
        order.append(np.stack([stamps, np.full(stamps.size, rank), np.arange(stamps.size)], -1))
    entries = np.concatenate(order)
    entries = entries[np.lexsort((entries[:, 1], entries[:, 0]))]
    topics = [t for t in TOPIC_ORDER if t in builders]
    with BagWriter(out, storage, overwrite=overwrite, compression=compression) as writer:
        for stamp, rank, i in entries.tolist():
            topic = topics[rank]
            t = start_ns + stamp
            writer.write(topic, t, builders[topic][1](i, t))
    return Path(out)
