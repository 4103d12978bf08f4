"""A synthetic stream of vehicle-state samples for the DDS benchmarks, as the state topics send it.

Every sample is one ``imu``, one ``odom`` and one ``controls`` message with identical stamps, so
the estimator completes it the moment the last of the three arrives. The flight is a gentle
wings-level pitch and speed oscillation whose inputs never repeat, so each sample's derivatives
are distinct and a received ``derivatives`` message can be matched to its sample by value.

The sequence (and, for the estimator, the derivatives expected for each sample) is written to an
``.npz`` file that the benchmark driver process reads. Both the driver (which publishes them) and
the parent process (which feeds them to the core sampler for the expected outputs) use the same
CDR bytes of each message (:func:`serialised_messages`).
"""

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from aero_sysid.messages import frames
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.atmosphere import GRAVITY

CONTROL_NAMES = ('elevator', 'aileron', 'rudder', 'throttle')
MESSAGE_KINDS = ('odom', 'controls', 'imu')   # the messages of one sample, in publish order


@dataclass(frozen=True)
class StateSequence:
    """N state samples in the interface's frames (REP-103 base_link FLU, world ENU), SI units.

    ``stamps_ns`` (N,) int64; ``angular_velocity`` (N, 3) rad/s and ``specific_force`` (N, 3)
    m/s², base_link; ``orientation`` (N, 4) xyzw, base_link → ENU; ``altitude`` (N,) m MSL;
    ``velocity`` (N, 3) m/s, ground velocity in base_link; ``controls`` (N, 4) in
    :data:`CONTROL_NAMES` order (rad, throttle 0..1); ``expected`` (N, m): the output each
    sample should produce (empty (N, 0) when unknown).
    """

    stamps_ns: np.ndarray
    angular_velocity: np.ndarray
    specific_force: np.ndarray
    orientation: np.ndarray
    altitude: np.ndarray
    velocity: np.ndarray
    controls: np.ndarray
    expected: np.ndarray

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])

    def with_expected(self, expected: np.ndarray) -> 'StateSequence':
        """The same samples with ``expected`` (N, m) outputs."""
        expected = np.asarray(expected, dtype=float).reshape(len(self), -1)
        return StateSequence(**{**{f.name: getattr(self, f.name) for f in fields(self)},
                                'expected': expected})

    def save(self, path: 'str | Path') -> None:
        """Write the sequence to an ``.npz`` file."""
        np.savez(path, **{f.name: getattr(self, f.name) for f in fields(self)})

    @classmethod
    def load(cls, path: 'str | Path') -> 'StateSequence':
        """Read a sequence written by :meth:`save`."""
        with np.load(path) as data:
            return cls(**{f.name: data[f.name] for f in fields(cls)})


def synthetic_flight(n: int, rate_hz: float, start_s: float = 1000.0) -> StateSequence:
    """``n`` samples ``1/rate_hz`` s apart from ``start_s``: a 25 m/s flight with small motions.

    Angle of attack, pitch rate, airspeed, elevator and throttle oscillate at incommensurate
    frequencies (0.1–0.4 Hz of sample index / 100, whatever the rate), so no two samples share
    their inputs. Flight path level: pitch attitude equals the angle of attack.
    """
    k = np.arange(n, dtype=float) / 100.0
    stamps = np.int64(round(start_s * NS_PER_S)) + np.round(
        np.arange(n) * (NS_PER_S / rate_hz)).astype(np.int64)
    alpha = 0.06 + 0.03 * np.sin(2 * np.pi * 0.137 * k)
    q = 0.08 * np.cos(2 * np.pi * 0.211 * k)                       # rad/s, FRD
    speed = 25.0 + 2.0 * np.sin(2 * np.pi * 0.0731 * k)
    elevator = -0.04 + 0.02 * np.sin(2 * np.pi * 0.293 * k)
    throttle = 0.55 + 0.1 * np.sin(2 * np.pi * 0.389 * k)
    zeros = np.zeros(n)
    velocity_frd = np.stack([speed * np.cos(alpha), zeros, speed * np.sin(alpha)], axis=1)
    rates_frd = np.stack([zeros, q, zeros], axis=1)
    force_frd = np.stack([GRAVITY * np.sin(alpha), zeros, -GRAVITY * np.cos(alpha)], axis=1)
    attitude = frames.attitude_from_euler(zeros, alpha, zeros)       # (N, 3, 3) FRD → NED
    return StateSequence(
        stamps_ns=stamps,
        angular_velocity=frames.frd_to_flu(rates_frd),
        specific_force=frames.frd_to_flu(force_frd),
        orientation=frames.quaternion_from_attitude_ned_frd(attitude),
        altitude=np.full(n, 120.0),
        velocity=frames.frd_to_flu(velocity_frd),
        controls=np.stack([elevator, zeros, zeros, throttle], axis=1),
        expected=np.zeros((n, 0)))


def serialised_messages(seq: StateSequence) -> list[tuple[bytes, bytes, bytes]]:
    """The CDR bytes of every sample's messages (:data:`MESSAGE_KINDS`), as rclpy would send them.

    Odometry frames ``odom`` → ``base_link``; the IMU has no orientation (covariance[0] = -1).
    """
    from aero_sysid.messages.bagio import TYPESTORE

    def serialise(msg: object) -> bytes:
        return bytes(TYPESTORE.serialize_cdr(msg, msg.__msgtype__))  # type: ignore[attr-defined]

    t = TYPESTORE.types
    vector, quaternion = t['geometry_msgs/msg/Vector3'], t['geometry_msgs/msg/Quaternion']
    zero = vector(0.0, 0.0, 0.0)
    imu_orientation = np.zeros(9)
    imu_orientation[0] = -1.0
    out = []
    for i in range(len(seq)):
        stamp = t['builtin_interfaces/msg/Time'](*divmod(int(seq.stamps_ns[i]), NS_PER_S))
        odom = t['nav_msgs/msg/Odometry'](
            t['std_msgs/msg/Header'](stamp, 'odom'), 'base_link',
            t['geometry_msgs/msg/PoseWithCovariance'](t['geometry_msgs/msg/Pose'](
                t['geometry_msgs/msg/Point'](0.0, 0.0, float(seq.altitude[i])),
                quaternion(*(float(v) for v in seq.orientation[i]))), np.zeros(36)),
            t['geometry_msgs/msg/TwistWithCovariance'](t['geometry_msgs/msg/Twist'](
                vector(*(float(v) for v in seq.velocity[i])), zero), np.zeros(36)))
        controls = t['sensor_msgs/msg/JointState'](
            t['std_msgs/msg/Header'](stamp, ''), list(CONTROL_NAMES),
            np.asarray(seq.controls[i], dtype=np.float64), np.zeros(0), np.zeros(0))
        imu = t['sensor_msgs/msg/Imu'](
            t['std_msgs/msg/Header'](stamp, 'base_link'), quaternion(0.0, 0.0, 0.0, 1.0),
            imu_orientation,
            vector(*(float(v) for v in seq.angular_velocity[i])), np.zeros(9),
            vector(*(float(v) for v in seq.specific_force[i])), np.zeros(9))
        out.append((serialise(odom), serialise(controls), serialise(imu)))
    return out
