"""Frame conventions: REP-103 (base_link FLU, world ENU) at the interface, aerospace inside.

Aerospace body axes are FRD (x forward, y right, z down) and the world frame is NED. Arrays carry
vectors in their last axis (shape ``(..., 3)``); quaternions are ROS order ``(x, y, z, w)``.
"""

import numpy as np

# Change of basis between FLU and FRD (its own inverse): y and z flip sign.
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
# Change of basis between ENU and NED (its own inverse): swap x/y, flip z.
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

MIN_QUATERNION_NORM = 1e-6


def flu_to_frd(v: np.ndarray) -> np.ndarray:
    """Vector(s) in base_link FLU → aerospace body FRD (the inverse is the same map)."""
    v = np.asarray(v, dtype=float)
    return v * np.array([1.0, -1.0, -1.0])


frd_to_flu = flu_to_frd


def enu_to_ned(v: np.ndarray) -> np.ndarray:
    """Vector(s) in world ENU → NED (the inverse is the same map)."""
    v = np.asarray(v, dtype=float)
    return v[..., [1, 0, 2]] * np.array([1.0, 1.0, -1.0])


ned_to_enu = enu_to_ned


def normalise_quaternion(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``(x, y, z, w)``; raises ``ValueError`` for a (near-)zero norm."""
    q = np.asarray(q, dtype=float)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < MIN_QUATERNION_NORM) or not np.all(np.isfinite(norm)):
        raise ValueError('quaternion norm is zero or not finite')
    return q / norm


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of quaternion(s) ``(x, y, z, w)``, normalised first.

    For an odometry orientation this maps base_link (FLU) vectors into the world (ENU) frame.
    """
    x, y, z, w = np.moveaxis(normalise_quaternion(q), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Quaternion(s) ``(x, y, z, w)`` with w >= 0 of rotation matrix (matrices) (..., 3, 3)."""
    r = np.asarray(r, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    s01, s02, s12 = (r[..., 0, 1] + r[..., 1, 0], r[..., 0, 2] + r[..., 2, 0],
                     r[..., 1, 2] + r[..., 2, 1])
    d21, d02, d10 = (r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0],
                     r[..., 1, 0] - r[..., 0, 1])
    # Row k is 4·q_k·q for k = w, x, y, z; use the row with the largest |q_k| (Shepperd).
    rows = np.stack([
        np.stack([d21, d02, d10, 1.0 + m00 + m11 + m22], -1),
        np.stack([1.0 + m00 - m11 - m22, s01, s02, d21], -1),
        np.stack([s01, 1.0 - m00 + m11 - m22, s12, d02], -1),
        np.stack([s02, s12, 1.0 - m00 - m11 + m22, d10], -1),
    ], -2)
    lead = np.stack([1.0 + m00 + m11 + m22, 1.0 + m00 - m11 - m22,
                     1.0 - m00 + m11 - m22, 1.0 - m00 - m11 + m22], -1)
    k = np.argmax(lead, axis=-1)
    q = np.take_along_axis(rows, k[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., 3:4] < 0.0, -1.0, 1.0)


def attitude_ned_frd(q_enu_flu: np.ndarray) -> np.ndarray:
    """Aerospace attitude matrix (..., 3, 3) mapping body FRD vectors into NED.

    ``q_enu_flu`` is the REP-103 odometry orientation (base_link FLU → world ENU).
    """
    return ENU_TO_NED @ quaternion_to_matrix(q_enu_flu) @ FLU_TO_FRD


def quaternion_from_attitude_ned_frd(r_ned_frd: np.ndarray) -> np.ndarray:
    """REP-103 orientation quaternion (base_link FLU → ENU) of an aerospace attitude matrix."""
    return matrix_to_quaternion(ENU_TO_NED @ np.asarray(r_ned_frd, dtype=float) @ FLU_TO_FRD)


def euler_from_attitude(r_ned_frd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Aerospace 3-2-1 Euler angles (roll φ, pitch θ, yaw ψ; rad) of body FRD → NED matrices."""
    r = np.asarray(r_ned_frd, dtype=float)
    phi = np.arctan2(r[..., 2, 1], r[..., 2, 2])
    theta = -np.arcsin(np.clip(r[..., 2, 0], -1.0, 1.0))
    psi = np.arctan2(r[..., 1, 0], r[..., 0, 0])
    return phi, theta, psi


def attitude_from_euler(phi: 'float | np.ndarray', theta: 'float | np.ndarray',
                        psi: 'float | np.ndarray') -> np.ndarray:
    """Body FRD → NED matrix (..., 3, 3) of 3-2-1 Euler angles (rad)."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    one = np.ones_like(cp)
    return np.stack([
        np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], -1),
        np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], -1),
        np.stack([-st * one, sf * ct * one, cf * ct * one], -1),
    ], -2)
