"""A synthetic stream of vehicle-state samples for the DDS benchmarks, as the state topics send it.

Every sample is one ``imu``, one ``odom`` and one ``controls`` message with identical stamps, so
the estimator completes it the moment the last of the three arrives. The flight is a gentle
wings-level pitch and speed oscillation whose inputs never repeat, so each sample's derivatives
are distinct and a received ``derivatives`` message can be matched to its sample by value.

The sequence (and, for the estimator, the derivatives expected for each sample) is written to an
``.npz`` file that the benchmark driver process reads; the driver builds rclpy messages from it,
the parent process builds duck-typed ones (:func:`sample_messages`) for the core sampler.
"""

from dataclasses import dataclass, fields
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from aero_sysid import frames
from aero_sysid.atmosphere import GRAVITY
from aero_sysid.records import NS_PER_S

CONTROL_NAMES = ('elevator', 'aileron', 'rudder', 'throttle')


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


def _xyz(v: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def sample_messages(seq: StateSequence, i: int) -> dict[str, Any]:
    """Duck-typed ``imu``, ``odom`` and ``controls`` messages of sample ``i`` (kind → message)."""
    sec, nanosec = divmod(int(seq.stamps_ns[i]), NS_PER_S)
    header = SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id='base_link')
    qx, qy, qz, qw = (float(v) for v in seq.orientation[i])
    return {
        'odom': SimpleNamespace(
            header=header, child_frame_id='base_link',
            pose=SimpleNamespace(pose=SimpleNamespace(
                position=SimpleNamespace(x=0.0, y=0.0, z=float(seq.altitude[i])),
                orientation=SimpleNamespace(x=qx, y=qy, z=qz, w=qw))),
            twist=SimpleNamespace(twist=SimpleNamespace(linear=_xyz(seq.velocity[i]),
                                                        angular=_xyz(seq.angular_velocity[i])))),
        'controls': SimpleNamespace(header=header, name=list(CONTROL_NAMES),
                                    position=[float(v) for v in seq.controls[i]],
                                    velocity=[], effort=[]),
        'imu': SimpleNamespace(header=header, angular_velocity=_xyz(seq.angular_velocity[i]),
                               linear_acceleration=_xyz(seq.specific_force[i])),
    }
