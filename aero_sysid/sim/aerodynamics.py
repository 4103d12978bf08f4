"""Closed-form aerodynamic model of the RPV: six coefficients and their exact Jacobian.

The model maps the full input vector ``x = (alpha, beta, q_hat, p_hat, r_hat, alpha_dot_hat,
airspeed, elevator, aileron, rudder, throttle)`` (rad, non-dimensional rates, m/s, rad, throttle
in [0, 1]; see :data:`INPUT_NAMES`) to ``(CL, CD, Cm, CY, Cl, Cn)``. CL and CD are in stability
axes, CY, Cl, Cm, Cn in body axes (Cm about the centre of gravity); q̄ = ½ρV², S, c̄ (Cm), b (Cl,
Cn). Surface signs are aerospace: +elevator = trailing edge down (nose down, Cm_δe < 0),
+aileron = right aileron trailing edge down (rolls left, Cl_δa < 0), +rudder = trailing edge left
(yaws nose left, Cn_δr < 0).

Static lift is piecewise parabolic in α and C1 (continuous slope): linear up to
``alpha_linear_end``, a parabolic rounding to CL_max at ``alpha_stall``, a post-stall drop whose
slope reaches ``-post_stall_slope`` at ``alpha_break_end`` and levels off again at
``alpha_deep_stall``. A C1 piecewise quadratic is a polynomial plus a sum of ``c_i·(α - α_i)₊²``
terms, which is how it is evaluated (one formula for scalars and arrays, exact derivative). The
drag polar, the nose-down pitch break and the lateral CL coupling inherit that continuity, so
every truth derivative is continuous. Valid for roughly -10° < α < 30° and |β| < 15°.

Everything is affine in ``alpha_dot_hat`` with constant coefficients
(:attr:`RpvAerodynamics.alpha_dot_column`), which lets the equations of motion solve the α̇
algebraic loop exactly.
"""

from dataclasses import dataclass
from functools import cached_property
import math

import numpy as np

from aero_sysid.sampling.samples import ALL_COEFFICIENTS, CONTROL_INPUTS, KINEMATIC_INPUTS

INPUT_NAMES = KINEMATIC_INPUTS + CONTROL_INPUTS
COEFFICIENT_NAMES = ALL_COEFFICIENTS
_I = {name: i for i, name in enumerate(INPUT_NAMES)}
ALPHA, BETA, Q_HAT, P_HAT, R_HAT, ALPHA_DOT_HAT, AIRSPEED = (_I[n] for n in KINEMATIC_INPUTS)
ELEVATOR, AILERON, RUDDER, THROTTLE = (_I[n] for n in CONTROL_INPUTS)
CL, CD, CM, CY, CROLL, CN = range(6)


def _deg(value: float) -> float:
    return math.radians(value)


@dataclass(frozen=True)
class RpvAerodynamics:
    """Aerodynamic coefficients of a 28 kg class fixed-wing RPV (angles in rad, speeds in m/s).

    Formulas (``(z)₊ = max(z, 0)``; ``L(α)`` is the static lift curve described in the module
    docstring; ``P = throttle·(V_ref/V)²`` is a propwash factor)::

        CL = L(α) + CL_q q̂ + CL_α̇ α̇̂ + CL_δe δe + CL_δt P
        CD = CD0 (V/V_ref)^re + K (L(α) - CL_md)² + k_stall (α - α_lin)₊² + CD_δe2 δe²
             + CD_β2 β²
        Cm = Cm0 + Cm_α α - k_break (α - α_break)₊² + Cm_q q̂ + Cm_α̇ α̇̂ + Cm_δe δe + Cm_δt P
        CY = CY_β β + CY_p p̂ + CY_r r̂ + CY_δr δr
        Cl = Cl_β β + Cl_p p̂ + (Cl_r0 + Cl_rL L(α)) r̂ + Cl_δa δa + Cl_δr δr
        Cn = Cn_β β + (Cn_p0 + Cn_pL L(α)) p̂ + Cn_r r̂ + Cn_δa δa + Cn_δr δr
    """

    # Static lift curve.
    cl0: float = 0.20
    cl_alpha: float = 5.0                      # 1/rad
    alpha_linear_end: float = _deg(10.0)
    alpha_stall: float = _deg(14.5)            # CL_max here
    alpha_break_end: float = _deg(17.0)        # steepest post-stall slope here
    alpha_deep_stall: float = _deg(22.0)       # lift levels off here
    post_stall_slope: float = 5.0              # 1/rad, magnitude of the steepest drop
    # Lift: rate, control and propwash terms.
    cl_q: float = 6.0
    cl_alpha_dot: float = 1.5
    cl_elevator: float = 0.40                  # 1/rad
    cl_propwash: float = 0.06
    # Drag polar.
    cd0: float = 0.028                         # at reference_airspeed
    cd0_reynolds_exponent: float = -0.2        # turbulent skin friction, Cf ∝ Re^-0.2
    induced_drag_factor: float = 0.045         # K ≈ 1/(π e AR)
    cl_min_drag: float = 0.15
    stall_drag_rise: float = 6.0               # 1/rad², from alpha_linear_end
    cd_elevator2: float = 0.25                 # 1/rad²
    cd_beta2: float = 0.30                     # 1/rad²
    # Pitching moment.
    cm0: float = 0.02
    cm_alpha: float = -0.80                    # 1/rad
    alpha_pitch_break: float = _deg(12.0)
    pitch_break: float = 6.0                   # 1/rad², nose-down break above alpha_pitch_break
    cm_q: float = -9.0
    cm_alpha_dot: float = -2.5
    cm_elevator: float = -1.0                  # 1/rad
    cm_propwash: float = -0.04
    reference_airspeed: float = 25.0           # m/s, V_ref of the Reynolds and propwash terms
    # Lateral-directional.
    cy_beta: float = -0.30
    cy_p: float = 0.0
    cy_r: float = 0.20
    cy_rudder: float = 0.15
    cl_beta: float = -0.08
    cl_p: float = -0.45
    cl_r0: float = 0.02
    cl_r_lift: float = 0.25                    # Cl_r grows with lift (≈ CL/4)
    cl_aileron: float = -0.15
    cl_rudder: float = 0.005
    cn_beta: float = 0.06
    cn_p0: float = 0.0
    cn_p_lift: float = -0.125                  # Cn_p ≈ -CL/8
    cn_r: float = -0.12
    cn_aileron: float = 0.01                   # adverse yaw
    cn_rudder: float = -0.05

    @cached_property
    def _lift_knots(self) -> tuple[list[float], list[float]]:
        """Knots α_i and weights c_i of ``L(α) = cl0 + cl_alpha α + Σ c_i (α - α_i)₊²``."""
        a1, a2, a3, a4 = (self.alpha_linear_end, self.alpha_stall, self.alpha_break_end,
                          self.alpha_deep_stall)
        if not a1 < a2 < a3 < a4:
            raise ValueError('lift-curve break points must increase')
        # Second derivative of each parabolic piece; c_i is half its jump at knot i.
        curvature = np.array([0.0, -self.cl_alpha / (a2 - a1), -self.post_stall_slope / (a3 - a2),
                              self.post_stall_slope / (a4 - a3), 0.0])
        return [a1, a2, a3, a4], (0.5 * np.diff(curvature)).tolist()

    @property
    def cl_max(self) -> float:
        """Maximum static lift coefficient (at ``alpha_stall``)."""
        return float(self.lift_curve(self.alpha_stall)[0])

    def lift_curve(self, alpha: 'float | np.ndarray') -> tuple[np.ndarray, np.ndarray]:
        """Static lift L(α) and its slope dL/dα (1/rad); alpha in rad, any shape."""
        lift = self.cl0 + self.cl_alpha * np.asarray(alpha, dtype=float)
        slope = np.full_like(lift, self.cl_alpha)
        # Element-wise sums (no BLAS): the same bits for scalars and arrays on any CPU.
        for knot, weight in zip(*self._lift_knots):
            ramp = np.maximum(alpha - knot, 0.0)
            lift = lift + weight * ramp * ramp
            slope = slope + 2.0 * weight * ramp
        return lift, slope

    @cached_property
    def alpha_dot_column(self) -> np.ndarray:
        """∂(CL, CD, Cm, CY, Cl, Cn)/∂alpha_dot_hat (6,): constant, the model is affine in it."""
        column = np.zeros(6)
        column[CL], column[CM] = self.cl_alpha_dot, self.cm_alpha_dot
        return column

    def coefficients(self, x: np.ndarray) -> np.ndarray:
        """Coefficients (..., 6) in :data:`COEFFICIENT_NAMES` order of inputs ``x`` (..., 11)."""
        x = np.asarray(x, dtype=float)
        alpha, beta, q_hat, p_hat, r_hat, ad_hat, speed, de, da, dr, dt = np.moveaxis(x, -1, 0)
        lift, _ = self.lift_curve(alpha)
        propwash = dt * (self.reference_airspeed / speed) ** 2
        cl = (lift + self.cl_q * q_hat + self.cl_alpha_dot * ad_hat + self.cl_elevator * de
              + self.cl_propwash * propwash)
        cd = (self.cd0 * (speed / self.reference_airspeed) ** self.cd0_reynolds_exponent
              + self.induced_drag_factor * (lift - self.cl_min_drag) ** 2
              + self.stall_drag_rise * np.maximum(alpha - self.alpha_linear_end, 0.0) ** 2
              + self.cd_elevator2 * de ** 2 + self.cd_beta2 * beta ** 2)
        cm = (self.cm0 + self.cm_alpha * alpha
              - self.pitch_break * np.maximum(alpha - self.alpha_pitch_break, 0.0) ** 2
              + self.cm_q * q_hat + self.cm_alpha_dot * ad_hat + self.cm_elevator * de
              + self.cm_propwash * propwash)
        cy = self.cy_beta * beta + self.cy_p * p_hat + self.cy_r * r_hat + self.cy_rudder * dr
        croll = (self.cl_beta * beta + self.cl_p * p_hat
                 + (self.cl_r0 + self.cl_r_lift * lift) * r_hat
                 + self.cl_aileron * da + self.cl_rudder * dr)
        cn = (self.cn_beta * beta + (self.cn_p0 + self.cn_p_lift * lift) * p_hat
              + self.cn_r * r_hat + self.cn_aileron * da + self.cn_rudder * dr)
        return np.stack([cl, cd, cm, cy, croll, cn], axis=-1)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Exact ∂coefficient/∂input (..., 6, 11): rows COEFFICIENT_NAMES, cols INPUT_NAMES."""
        x = np.asarray(x, dtype=float)
        alpha, beta, _, p_hat, r_hat, _, speed, de, _, _, dt = np.moveaxis(x, -1, 0)
        lift, slope = self.lift_curve(alpha)
        v_ratio = self.reference_airspeed / speed
        d_propwash_d_speed = -2.0 * dt * v_ratio ** 2 / speed
        jac = np.zeros(x.shape[:-1] + (6, len(INPUT_NAMES)))
        jac[..., CL, ALPHA] = slope
        jac[..., CL, Q_HAT] = self.cl_q
        jac[..., CL, ALPHA_DOT_HAT] = self.cl_alpha_dot
        jac[..., CL, AIRSPEED] = self.cl_propwash * d_propwash_d_speed
        jac[..., CL, ELEVATOR] = self.cl_elevator
        jac[..., CL, THROTTLE] = self.cl_propwash * v_ratio ** 2
        jac[..., CD, ALPHA] = (2.0 * self.induced_drag_factor * (lift - self.cl_min_drag) * slope
                               + 2.0 * self.stall_drag_rise
                               * np.maximum(alpha - self.alpha_linear_end, 0.0))
        jac[..., CD, BETA] = 2.0 * self.cd_beta2 * beta
        jac[..., CD, AIRSPEED] = (self.cd0 * self.cd0_reynolds_exponent
                                  * (speed / self.reference_airspeed) ** self.cd0_reynolds_exponent
                                  / speed)
        jac[..., CD, ELEVATOR] = 2.0 * self.cd_elevator2 * de
        jac[..., CM, ALPHA] = (self.cm_alpha - 2.0 * self.pitch_break
                               * np.maximum(alpha - self.alpha_pitch_break, 0.0))
        jac[..., CM, Q_HAT] = self.cm_q
        jac[..., CM, ALPHA_DOT_HAT] = self.cm_alpha_dot
        jac[..., CM, AIRSPEED] = self.cm_propwash * d_propwash_d_speed
        jac[..., CM, ELEVATOR] = self.cm_elevator
        jac[..., CM, THROTTLE] = self.cm_propwash * v_ratio ** 2
        jac[..., CY, BETA] = self.cy_beta
        jac[..., CY, P_HAT] = self.cy_p
        jac[..., CY, R_HAT] = self.cy_r
        jac[..., CY, RUDDER] = self.cy_rudder
        jac[..., CROLL, ALPHA] = self.cl_r_lift * slope * r_hat
        jac[..., CROLL, BETA] = self.cl_beta
        jac[..., CROLL, P_HAT] = self.cl_p
        jac[..., CROLL, R_HAT] = self.cl_r0 + self.cl_r_lift * lift
        jac[..., CROLL, AILERON] = self.cl_aileron
        jac[..., CROLL, RUDDER] = self.cl_rudder
        jac[..., CN, ALPHA] = self.cn_p_lift * slope * p_hat
        jac[..., CN, BETA] = self.cn_beta
        jac[..., CN, P_HAT] = self.cn_p0 + self.cn_p_lift * lift
        jac[..., CN, R_HAT] = self.cn_r
        jac[..., CN, AILERON] = self.cn_aileron
        jac[..., CN, RUDDER] = self.cn_rudder
        return jac
