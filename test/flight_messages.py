"""Test helpers for the sampler tests: rosbags messages from numbers, and an analytic flight.

Messages are built with the rosbags Jazzy typestore (the same classes a bag yields). Vectors are
given in REP-103 base_link (FLU) as a publisher would send them. :class:`AnalyticFlight` defines
body-axis (FRD) signals as closed-form functions of time, with closed-form derivatives, so a test
knows the true inputs and coefficients without differentiating anything numerically.
"""

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from aero_sysid.messages.bagio import TYPESTORE
from aero_sysid.messages.frames import frd_to_flu
from aero_sysid.sampling import kinematics
from aero_sysid.sampling.vehicle import Vehicle

T = TYPESTORE.types
NS = 1_000_000_000
CONTROLS = ('elevator', 'aileron', 'rudder', 'throttle')


def header(t_ns: int) -> object:
    """Header stamped ``t_ns`` (integer ns)."""
    stamp = T['builtin_interfaces/msg/Time'](sec=int(t_ns // NS), nanosec=int(t_ns % NS))
    return T['std_msgs/msg/Header'](stamp=stamp, frame_id='base_link')


def vector3(v: Sequence[float]) -> object:
    """geometry_msgs/Vector3."""
    return T['geometry_msgs/msg/Vector3'](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def imu(t_ns: int, rates_flu: Sequence[float], specific_force_flu: Sequence[float]) -> object:
    """sensor_msgs/Imu with orientation unset (covariance[0] = -1)."""
    cov = np.zeros(9)
    unset = np.zeros(9)
    unset[0] = -1.0
    return T['sensor_msgs/msg/Imu'](
        header=header(t_ns), orientation=T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0,
                                                                             w=1.0),
        orientation_covariance=unset, angular_velocity=vector3(rates_flu),
        angular_velocity_covariance=cov.copy(), linear_acceleration=vector3(specific_force_flu),
        linear_acceleration_covariance=cov.copy())


def odom(t_ns: int, velocity_flu: Sequence[float], altitude: float = 100.0,
         orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> object:
    """nav_msgs/Odometry: orientation (x, y, z, w), altitude, ground velocity in base_link."""
    x, y, z, w = (float(c) for c in orientation)
    pose = T['geometry_msgs/msg/Pose'](
        position=T['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=float(altitude)),
        orientation=T['geometry_msgs/msg/Quaternion'](x=x, y=y, z=z, w=w))
    twist = T['geometry_msgs/msg/Twist'](linear=vector3(velocity_flu), angular=vector3((0, 0, 0)))
    return T['nav_msgs/msg/Odometry'](
        header=header(t_ns), child_frame_id='base_link',
        pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=pose, covariance=np.zeros(36)),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=twist, covariance=np.zeros(36)))


def controls(t_ns: int, names: Sequence[str], positions: Sequence[float]) -> object:
    """sensor_msgs/JointState with names and positions only."""
    return T['sensor_msgs/msg/JointState'](
        header=header(t_ns), name=list(names), position=np.asarray(positions, dtype=float),
        velocity=np.zeros(0), effort=np.zeros(0))


def air_velocity(t_ns: int, velocity_flu: Sequence[float]) -> object:
    """geometry_msgs/Vector3Stamped."""
    return T['geometry_msgs/msg/Vector3Stamped'](header=header(t_ns), vector=vector3(velocity_flu))


def thrust(t_ns: int, force_flu: Sequence[float], torque_flu: Sequence[float]) -> object:
    """geometry_msgs/WrenchStamped."""
    wrench = T['geometry_msgs/msg/Wrench'](force=vector3(force_flu), torque=vector3(torque_flu))
    return T['geometry_msgs/msg/WrenchStamped'](header=header(t_ns), wrench=wrench)


TEST_VEHICLE = Vehicle(mass=20.0, ixx=2.0, iyy=3.0, izz=4.5, ixz=0.2, wing_area=1.5, chord=0.4,
                       span=3.5, air_density=1.2)


@dataclass(frozen=True)
class AnalyticFlight:
    """Smooth body-axis (FRD) signals of time t (s) and their exact time derivatives.

    Air-relative velocity u, v, w; rates p, q, r; specific force; controls; thrust; a constant
    body-axis wind so the odometry (ground) velocity differs from the air velocity.
    """

    wind_frd: tuple[float, float, float] = (1.5, -0.8, 0.4)

    def air_velocity(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) m/s."""
        return np.stack([24.0 + 2.0 * np.sin(0.5 * t), 1.2 * np.sin(0.7 * t),
                         2.0 + 1.5 * np.sin(1.1 * t)], -1)

    def air_velocity_dot(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) m/s²."""
        return np.stack([1.0 * np.cos(0.5 * t), 0.84 * np.cos(0.7 * t),
                         1.65 * np.cos(1.1 * t)], -1)

    def rates(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) rad/s."""
        return np.stack([0.3 * np.sin(0.9 * t), 0.2 * np.sin(1.7 * t) + 0.05,
                         0.1 * np.cos(0.6 * t)], -1)

    def rates_dot(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) rad/s²."""
        return np.stack([0.27 * np.cos(0.9 * t), 0.34 * np.cos(1.7 * t),
                         -0.06 * np.sin(0.6 * t)], -1)

    def specific_force(self, t: np.ndarray) -> np.ndarray:
        """(N, 3) m/s²."""
        return np.stack([0.5 * np.sin(t), 0.3 * np.cos(0.8 * t),
                         -9.8 + 0.6 * np.sin(1.5 * t)], -1)

    def controls(self, t: np.ndarray) -> np.ndarray:
        """(N, 4) in CONTROLS order: rad, rad, rad, throttle."""
        return np.stack([0.05 * np.sin(2.0 * t), 0.03 * np.cos(1.3 * t),
                         0.02 * np.sin(0.4 * t), 0.5 + 0.1 * np.sin(0.3 * t)], -1)

    def thrust(self, t: np.ndarray) -> np.ndarray:
        """(N, 6) propulsive force (N) and moment (N·m), FRD."""
        z = np.zeros_like(t)
        return np.stack([30.0 + 2.0 * np.sin(t), z, 0.5 + z, 0.1 * np.cos(t),
                         0.8 * np.sin(0.5 * t), z], -1)

    def altitude(self, t: np.ndarray) -> np.ndarray:
        """(N,) m above mean sea level."""
        return 150.0 + 2.0 * t

    def truth(self, t: np.ndarray, vehicle: Vehicle, inputs: Sequence[str],
              coefficients: Sequence[str], with_thrust: bool) -> tuple[np.ndarray, np.ndarray]:
        """Exact model inputs (N, n_in) and coefficients (N, n_out) at times t."""
        vel, vel_dot = self.air_velocity(t), self.air_velocity_dot(t)
        airspeed, alpha, beta = kinematics.air_data(vel)
        u, w = vel[:, 0], vel[:, 2]
        alpha_dot = (u * vel_dot[:, 2] - w * vel_dot[:, 0]) / (u * u + w * w)
        ctrl = self.controls(t)
        x = kinematics.model_inputs(inputs, vehicle, airspeed=airspeed, alpha=alpha, beta=beta,
                                    rates=self.rates(t), alpha_dot=alpha_dot,
                                    controls={n: ctrl[:, i] for i, n in enumerate(CONTROLS)})
        force, moment = kinematics.aerodynamic_force_moment(
            vehicle, specific_force=self.specific_force(t), rates=self.rates(t),
            rates_dot=self.rates_dot(t), thrust=self.thrust(t) if with_thrust else None)
        qbar = kinematics.dynamic_pressure(vehicle.density(self.altitude(t)), airspeed)
        y = kinematics.coefficients(coefficients, vehicle, force=force, moment=moment,
                                    alpha=alpha, dynamic_pressure=qbar)
        return x, y

    def messages(self, periods: dict[str, float], duration: float,
                 offsets: 'dict[str, float] | None' = None) -> list[tuple[str, int, object]]:
        """``(kind, stamp_ns, msg)`` per kind at its period (s), merged in stamp order.

        ``offsets`` shift a kind's first stamp (s). The first stamp is at 1 s (never zero).
        """
        out = []
        for kind, period in periods.items():
            t0 = 1.0 + (offsets or {}).get(kind, 0.0)
            stamps = np.round((t0 + np.arange(0.0, duration, period)) * NS).astype(np.int64)
            for t_ns in stamps:
                out.append((kind, int(t_ns), self.message(kind, int(t_ns))))
        out.sort(key=lambda item: item[1])
        return out

    def message(self, kind: str, t_ns: int) -> object:
        """The message of ``kind`` at ``t_ns``."""
        t = np.array([t_ns / NS])
        if kind == 'imu':
            return imu(t_ns, frd_to_flu(self.rates(t)[0]), frd_to_flu(self.specific_force(t)[0]))
        if kind == 'odom':
            ground = self.air_velocity(t)[0] + np.array(self.wind_frd)
            return odom(t_ns, frd_to_flu(ground), self.altitude(t)[0],
                        orientation=(0.02, -0.05, 0.3, 0.95))
        if kind == 'controls':
            return controls(t_ns, CONTROLS, self.controls(t)[0])
        if kind == 'air_velocity':
            return air_velocity(t_ns, frd_to_flu(self.air_velocity(t)[0]))
        if kind == 'thrust':
            wrench = self.thrust(t)[0]
            return thrust(t_ns, frd_to_flu(wrench[:3]), frd_to_flu(wrench[3:]))
        raise KeyError(kind)
