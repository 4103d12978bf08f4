"""Inverse kinematics: model inputs and measured coefficients from body-axis measurements.

Pure, vectorised functions over N samples (leading axis). Everything is in aerospace body axes
(FRD: x forward, y right, z down) and SI units; the streaming sampler and any batch caller use
these same functions.

Forces: the accelerometer at the centre of gravity reads the specific force f (non-gravitational
acceleration), so the external non-gravitational force is m·f and no attitude is needed; the
propulsive force, when known, is subtracted to leave the aerodynamic force. A sensor away from
the CG is corrected to it (:func:`specific_force_at_cg`, :func:`air_velocity_at_cg`); the body
rates are the same everywhere on a rigid body and need no correction. Moments: Euler's
equations I·ω̇ + ω × (I·ω) with the inertia matrix [[Ixx, 0, -Ixz], [0, Iyy, 0], [-Ixz, 0, Izz]],
minus the propulsive moment.
"""

from typing import Mapping, Optional, Sequence

import numpy as np

from aero_sysid.sampling.vehicle import Vehicle


def air_data(velocity_air: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Airspeed V (m/s), angle of attack α and sideslip β (rad) of air-relative velocity.

    ``velocity_air`` (N, 3): the vehicle's velocity relative to the air mass, body FRD (m/s).
    α = atan2(w, u), β = asin(v / V) (0 where V = 0).
    """
    velocity_air = np.asarray(velocity_air, dtype=float)
    u, v, w = velocity_air[..., 0], velocity_air[..., 1], velocity_air[..., 2]
    airspeed = np.sqrt(u * u + v * v + w * w)
    alpha = np.arctan2(w, u)
    with np.errstate(invalid='ignore', divide='ignore'):
        sine = np.minimum(np.maximum(v / airspeed, -1.0), 1.0)
        beta = np.where(airspeed > 0.0, np.arcsin(sine), 0.0)
    return airspeed, alpha, beta


def air_velocity_at_cg(velocity_sensor: np.ndarray, rates: np.ndarray, position: np.ndarray,
                       upwash: float = 1.0) -> np.ndarray:
    """Air-relative velocity (N, 3) of the CG from that measured at a sensor, body FRD (m/s).

    ``velocity_sensor`` (N, 3): as the sensor reports it, whose flow angle of attack is
    ``upwash`` × the local one (a vane ahead of the wing); ``rates`` (N, 3) rad/s;
    ``position`` (3,): the sensor relative to the CG, FRD (m). The local angle is
    atan2(w, u) / ``upwash`` (airspeed and sideslip kept), then the rotation-induced flow is
    removed: v_cg = v_sensor − ω × r.
    """
    v = np.array(velocity_sensor, dtype=float)
    if upwash != 1.0:
        airspeed, alpha, beta = air_data(v)
        alpha = alpha / upwash
        v = np.stack([airspeed * np.cos(beta) * np.cos(alpha), airspeed * np.sin(beta),
                      airspeed * np.cos(beta) * np.sin(alpha)], axis=-1)
    return v - np.cross(np.asarray(rates, dtype=float), np.asarray(position, dtype=float))


def specific_force_at_cg(specific_force: np.ndarray, rates: np.ndarray, rates_dot: np.ndarray,
                         position: np.ndarray) -> np.ndarray:
    """Specific force (N, 3) at the CG from an accelerometer at ``position``, body FRD (m/s²).

    f_cg = f_imu − ω̇ × r − ω × (ω × r), with ``rates`` ω (N, 3) rad/s, ``rates_dot`` ω̇ (N, 3)
    rad/s² and ``position`` r (3,) the IMU relative to the CG (m).
    """
    w = np.asarray(rates, dtype=float)
    r = np.broadcast_to(np.asarray(position, dtype=float), w.shape)
    return (np.asarray(specific_force, dtype=float) - np.cross(rates_dot, r)
            - np.cross(w, np.cross(w, r)))


def dynamic_pressure(density: 'float | np.ndarray', airspeed: np.ndarray) -> np.ndarray:
    """q̄ = ½ρV² (Pa) of density (kg/m³) and airspeed (m/s)."""
    return 0.5 * np.asarray(density, dtype=float) * np.asarray(airspeed, dtype=float) ** 2


def model_inputs(names: Sequence[str], vehicle: Vehicle, *, airspeed: np.ndarray,
                 alpha: np.ndarray, beta: np.ndarray, rates: np.ndarray,
                 alpha_dot: Optional[np.ndarray] = None,
                 gust_rates: Optional[np.ndarray] = None,
                 controls: Optional[Mapping[str, np.ndarray]] = None) -> np.ndarray:
    """Model inputs (N, len(names)) in ``names`` order.

    ``airspeed`` (N,) m/s (> 0); ``alpha``, ``beta`` (N,) rad; ``rates`` (N, 3) body rates p, q,
    r (rad/s, FRD); ``alpha_dot`` (N,) rad/s, needed only for 'alpha_dot_hat'; ``gust_rates``
    (N, 2) the air mass's own pitch and yaw rates q_g, r_g (rad/s,
    :mod:`~aero_sysid.sampling.gusts`), needed only for 'q_gust_hat' and 'r_gust_hat';
    ``controls``: name → (N,) positions for every other name. Rates are non-dimensionalised
    with the half chord (q, q_g, α̇) or half span (p, r, r_g) over V.
    """
    airspeed = np.asarray(airspeed, dtype=float)
    rates = np.asarray(rates, dtype=float)
    half_chord = vehicle.chord / (2.0 * airspeed)
    half_span = vehicle.span / (2.0 * airspeed)
    out = np.empty(airspeed.shape + (len(names),))
    for i, name in enumerate(names):
        if name == 'alpha':
            out[..., i] = alpha
        elif name == 'beta':
            out[..., i] = beta
        elif name == 'airspeed':
            out[..., i] = airspeed
        elif name == 'p_hat':
            out[..., i] = rates[..., 0] * half_span
        elif name == 'q_hat':
            out[..., i] = rates[..., 1] * half_chord
        elif name == 'r_hat':
            out[..., i] = rates[..., 2] * half_span
        elif name == 'alpha_dot_hat':
            out[..., i] = _required(alpha_dot, 'alpha_dot') * half_chord
        elif name == 'q_gust_hat':
            out[..., i] = _required(gust_rates, 'gust_rates')[..., 0] * half_chord
        elif name == 'r_gust_hat':
            out[..., i] = _required(gust_rates, 'gust_rates')[..., 1] * half_span
        elif controls is not None and name in controls:
            out[..., i] = controls[name]
        else:
            raise KeyError(f'no value for model input {name!r}')
    return out


def rigid_body_moment(vehicle: Vehicle, rates: np.ndarray,
                      rates_dot: np.ndarray) -> np.ndarray:
    """Total external moment (N, 3) about the CG, N·m, body FRD: I·ω̇ + ω × (I·ω).

    ``rates`` (N, 3) p, q, r (rad/s) and ``rates_dot`` (N, 3) their time derivatives (rad/s²).
    Written out with the inertia coupling terms:
    L = Ixx ṗ - Ixz (ṙ + p q) + (Izz - Iyy) q r,
    M = Iyy q̇ - (Izz - Ixx) p r - Ixz (r² - p²),
    N = Izz ṙ - Ixz (ṗ - q r) + (Iyy - Ixx) p q.
    """
    p, q, r = np.moveaxis(np.asarray(rates, dtype=float), -1, 0)
    pd, qd, rd = np.moveaxis(np.asarray(rates_dot, dtype=float), -1, 0)
    ixx, iyy, izz, ixz = vehicle.ixx, vehicle.iyy, vehicle.izz, vehicle.ixz
    roll = ixx * pd - ixz * (rd + p * q) + (izz - iyy) * q * r
    pitch = iyy * qd - (izz - ixx) * p * r - ixz * (r * r - p * p)
    yaw = izz * rd - ixz * (pd - q * r) + (iyy - ixx) * p * q
    return np.stack([roll, pitch, yaw], axis=-1)


def aerodynamic_force_moment(vehicle: Vehicle, *, specific_force: np.ndarray,
                             rates: np.ndarray, rates_dot: np.ndarray,
                             thrust: Optional[np.ndarray] = None,
                             mass: Optional[np.ndarray] = None
                             ) -> tuple[np.ndarray, np.ndarray]:
    """Aerodynamic force (N, 3) in N and moment (N, 3) in N·m about the CG, body FRD.

    ``specific_force`` (N, 3) m/s² at the CG; ``rates``, ``rates_dot`` as in
    :func:`rigid_body_moment`; ``thrust`` (N, 6): propulsive force X, Y, Z (N) and moment L, M, N
    (N·m) about the CG, FRD, or None (the result is then the net force and moment). ``mass``
    (N,) kg: the current mass (default the vehicle's); the inertia scales with it (constant
    radii of gyration).
    """
    scale = 1.0 if mass is None else np.asarray(mass, dtype=float)[..., None] / vehicle.mass
    force = vehicle.mass * scale * np.asarray(specific_force, dtype=float)
    moment = scale * rigid_body_moment(vehicle, rates, rates_dot)
    if thrust is not None:
        thrust = np.asarray(thrust, dtype=float)
        force = force - thrust[..., :3]
        moment = moment - thrust[..., 3:]
    return force, moment


def coefficients(names: Sequence[str], vehicle: Vehicle, *, force: np.ndarray,
                 moment: np.ndarray, alpha: np.ndarray,
                 dynamic_pressure: np.ndarray) -> np.ndarray:
    """Non-dimensional coefficients (N, len(names)) in ``names`` order.

    ``force`` (N, 3) N and ``moment`` (N, 3) N·m in body FRD; ``alpha`` (N,) rad;
    ``dynamic_pressure`` (N,) Pa (> 0). Body CX, CY, CZ = F / (q̄ S); stability axes
    CL = -CZ cos α + CX sin α, CD = -CX cos α - CZ sin α; Cl, Cn = L, N / (q̄ S b);
    Cm = M / (q̄ S c̄).
    """
    qs = np.asarray(dynamic_pressure, dtype=float) * vehicle.wing_area
    cx, cy, cz = np.moveaxis(np.asarray(force, dtype=float), -1, 0) / qs
    roll, pitch, yaw = np.moveaxis(np.asarray(moment, dtype=float), -1, 0)
    ca, sa = np.cos(alpha), np.sin(alpha)
    columns = {
        'CL': lambda: -cz * ca + cx * sa,
        'CD': lambda: -cx * ca - cz * sa,
        'CY': lambda: cy,
        'Cl': lambda: roll / (qs * vehicle.span),
        'Cm': lambda: pitch / (qs * vehicle.chord),
        'Cn': lambda: yaw / (qs * vehicle.span),
    }
    unknown = [n for n in names if n not in columns]
    if unknown:
        raise KeyError('unknown coefficient name(s): ' + ', '.join(unknown))
    return np.stack([np.asarray(columns[n](), dtype=float) for n in names], axis=-1)


def _required(value: Optional[np.ndarray], name: str) -> np.ndarray:
    if value is None:
        raise KeyError(f'{name} is needed for this input set')
    return value
