"""Rigid-body 6-DOF equations of motion over a flat, non-rotating earth, and the RK4 step.

Aerospace axes: body FRD, world NED. The attitude is the unit quaternion ``(x, y, z, w)`` of the
rotation body → NED (``v_ned = R v_body``), so ``q̇ = ½ q ⊗ (ω, 0)``. The equations are written on
plain floats: the integrator calls them tens of thousands of times per flight, one state at a
time, where numpy's per-call overhead would dominate. Batched quaternion maths for recorded
data is in :mod:`aero_sysid.messages.frames`.
"""

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from aero_sysid.sampling.atmosphere import GRAVITY
from aero_sysid.sampling.vehicle import Vehicle

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class MassProperties:
    """Mass (kg) and inertia (kg·m², body FRD, ``ixz`` = +∫xz dm) with the inverse precomputed."""

    mass: float
    ixx: float
    iyy: float
    izz: float
    ixz: float

    @classmethod
    def of(cls, vehicle: Vehicle) -> 'MassProperties':
        """The mass properties of a :class:`~aero_sysid.sampling.vehicle.Vehicle`."""
        return cls(vehicle.mass, vehicle.ixx, vehicle.iyy, vehicle.izz, vehicle.ixz)

    @property
    def gamma(self) -> float:
        """Determinant of the x–z inertia block, Ixx·Izz - Ixz² (kg²·m⁴)."""
        return self.ixx * self.izz - self.ixz ** 2


def rotation(q: Sequence[float]) -> tuple[Vec3, Vec3, Vec3]:
    """Rows of the body → NED matrix of a unit quaternion ``(x, y, z, w)``."""
    x, y, z, w = q
    return ((1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)),
            (2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)),
            (2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)))


def to_body(r: tuple[Vec3, Vec3, Vec3], v: Sequence[float]) -> Vec3:
    """NED vector ``v`` expressed in body axes, ``Rᵀ v``."""
    return (r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
            r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
            r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2])


def to_ned(r: tuple[Vec3, Vec3, Vec3], v: Sequence[float]) -> Vec3:
    """Body vector ``v`` expressed in NED, ``R v``."""
    return (r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
            r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
            r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2])


def cross(a: Sequence[float], b: Sequence[float]) -> Vec3:
    """Cross product of two 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def rigid_body_rates(mp: MassProperties, r: tuple[Vec3, Vec3, Vec3], velocity: Sequence[float],
                     quaternion: Sequence[float], omega: Sequence[float], force: Sequence[float],
                     moment: Sequence[float]) -> list[float]:
    """Time derivatives of (position NED, velocity body, quaternion, angular velocity body).

    ``r`` is :func:`rotation` of ``quaternion``; ``velocity`` (m/s) is over ground in body axes;
    ``omega`` (rad/s) body rates; ``force`` (N) and ``moment`` (N·m, about the CG) are the
    non-gravitational loads in body axes. Returns 13 floats.
    """
    u, v, w = velocity
    p, q, rr = omega
    gx, gy, gz = to_body(r, (0.0, 0.0, GRAVITY))
    m = mp.mass
    du = force[0] / m + gx - (q * w - rr * v)
    dv = force[1] / m + gy - (rr * u - p * w)
    dw = force[2] / m + gz - (p * v - q * u)
    hx, hy, hz = mp.ixx * p - mp.ixz * rr, mp.iyy * q, mp.izz * rr - mp.ixz * p
    cx, cy, cz = cross(omega, (hx, hy, hz))
    lx, ly, lz = moment[0] - cx, moment[1] - cy, moment[2] - cz
    dp = (mp.izz * lx + mp.ixz * lz) / mp.gamma
    dq = ly / mp.iyy
    dr = (mp.ixz * lx + mp.ixx * lz) / mp.gamma
    qx, qy, qz, qw = quaternion
    dqx = 0.5 * (qw * p + qy * rr - qz * q)
    dqy = 0.5 * (qw * q + qz * p - qx * rr)
    dqz = 0.5 * (qw * rr + qx * q - qy * p)
    dqw = -0.5 * (qx * p + qy * q + qz * rr)
    return [*to_ned(r, velocity), du, dv, dw, dqx, dqy, dqz, dqw, dp, dq, dr]


def rk4_step(derivative: Callable[[int, np.ndarray], np.ndarray], x: np.ndarray,
             dt: float) -> np.ndarray:
    """One classical Runge–Kutta step of length ``dt`` (s) from state ``x``.

    ``derivative(stage, x)`` evaluates ẋ at the step start (stage 0), midpoint (1) or end (2),
    so time-varying inputs can be tabulated at half steps.
    """
    k1 = derivative(0, x)
    k2 = derivative(1, x + 0.5 * dt * k1)
    k3 = derivative(1, x + 0.5 * dt * k2)
    k4 = derivative(2, x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
