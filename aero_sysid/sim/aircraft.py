"""The assembled aircraft: state vector, aerodynamic and propulsive loads, equations of motion.

State vector (21,), aerospace axes:

=========  =====================================================================
0:3        position NED (m); altitude above mean sea level is ``-x[2]``
3:6        velocity over ground, body FRD (m/s)
6:10       attitude quaternion ``(x, y, z, w)``, body FRD → NED
10:13      angular velocity (p, q, r), body FRD (rad/s)
13:17      control positions (elevator, aileron, rudder, throttle) (rad, rad, rad, 0..1)
17:21      control rates (per s)
=========  =====================================================================

The air-relative velocity is the ground velocity minus the wind (NED, m/s, uniform in space); the
wind's time derivative enters α̇. The aerodynamic model is affine in α̇̂ = α̇ c̄/(2V) while α̇
depends on the lift through ẇ, an algebraic loop that :meth:`Aircraft.evaluate` solves exactly,
so the recorded ``alpha_dot_hat`` is the one the loads were computed with.
"""

from dataclasses import dataclass, field
from functools import cached_property
import math
from typing import NamedTuple, Sequence

import numpy as np

from aero_sysid.sampling.atmosphere import GRAVITY
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.actuators import Actuators
from aero_sysid.sim.aerodynamics import ALPHA_DOT_HAT, RpvAerodynamics
from aero_sysid.sim.propulsion import Propulsion
from aero_sysid.sim.rigid_body import cross, MassProperties, rigid_body_rates, rotation, to_body

POSITION = slice(0, 3)
VELOCITY = slice(3, 6)
QUATERNION = slice(6, 10)
ANGULAR_VELOCITY = slice(10, 13)
CONTROL_POSITION = slice(13, 17)
CONTROL_RATE = slice(17, 21)
STATE_SIZE = 21
CALM = (0.0, 0.0, 0.0)


class Loads(NamedTuple):
    """What :meth:`Aircraft.evaluate` computed on the way to ẋ (body FRD, SI)."""

    inputs: list[float]             # the 11 model inputs (aerodynamics.INPUT_NAMES)
    coefficients: np.ndarray        # (6,) CL, CD, Cm, CY, Cl, Cn
    specific_force: tuple[float, float, float]  # non-gravitational force / mass (m/s²)
    thrust: float                   # N along body x
    air_velocity: tuple[float, float, float]    # velocity relative to the air (m/s)


@dataclass(frozen=True)
class Aircraft:
    """Vehicle constants plus the aerodynamic, propulsion and actuator models."""

    vehicle: Vehicle
    aero: RpvAerodynamics = field(default_factory=RpvAerodynamics)
    propulsion: Propulsion = field(default_factory=Propulsion)
    actuators: Actuators = field(default_factory=Actuators)

    @cached_property
    def mass_properties(self) -> MassProperties:
        """Mass and inertia of the vehicle."""
        return MassProperties.of(self.vehicle)

    def evaluate(self, x: np.ndarray, command: 'Sequence[float] | np.ndarray',
                 wind: Sequence[float] = CALM,
                 wind_rate: Sequence[float] = CALM) -> tuple[list[float], Loads]:
        """State derivative ẋ (21 floats) and the loads behind it.

        ``command``: the four clipped control commands; ``wind`` and ``wind_rate``: wind velocity
        (m/s) and its time derivative (m/s²) in NED at this instant.
        """
        s = x.tolist()
        vel, quat, omega = s[3:6], s[6:10], s[10:13]
        controls, control_rates = s[13:17], s[17:21]
        veh, mp = self.vehicle, self.mass_properties
        r = rotation(quat)
        wb = to_body(r, wind)
        ua, va, wa = vel[0] - wb[0], vel[1] - wb[1], vel[2] - wb[2]
        speed = math.sqrt(ua * ua + va * va + wa * wa)
        alpha, beta = math.atan2(wa, ua), math.asin(va / speed)
        density = float(veh.density(-s[2]))
        qbar_s = 0.5 * density * speed * speed * veh.wing_area
        half_chord, half_span = veh.chord / (2.0 * speed), veh.span / (2.0 * speed)
        inputs = [alpha, beta, omega[1] * half_chord, omega[0] * half_span, omega[2] * half_span,
                  0.0, speed, *controls]
        c0 = self.aero.coefficients(np.array(inputs))
        force0, moment0 = self._loads(c0.tolist(), alpha, qbar_s)
        force_ad, moment_ad = self._loads(self.aero.alpha_dot_column.tolist(), alpha, qbar_s)
        thrust = self.propulsion.thrust(controls[3], speed, density)
        # Air-relative acceleration with α̇̂ = 0; it is affine in α̇̂ through force_ad.
        gx, _, gz = to_body(r, (0.0, 0.0, GRAVITY))
        wdb = to_body(r, wind_rate)
        oxv = cross(omega, (ua, va, wa))
        dua = (force0[0] + thrust) / mp.mass + gx - oxv[0] - wdb[0]
        dwa = force0[2] / mp.mass + gz - oxv[2] - wdb[2]
        uw2 = ua * ua + wa * wa
        alpha_dot0 = (ua * dwa - wa * dua) / uw2
        gain = (ua * force_ad[2] - wa * force_ad[0]) / (mp.mass * uw2)   # ∂α̇/∂α̇̂, rad/s
        alpha_dot = alpha_dot0 / (1.0 - gain * half_chord)
        ad_hat = alpha_dot * half_chord
        inputs[ALPHA_DOT_HAT] = ad_hat
        force = [f0 + ad_hat * fa for f0, fa in zip(force0, force_ad)]
        force[0] += thrust
        moment = [m0 + ad_hat * ma for m0, ma in zip(moment0, moment_ad)]
        moment[1] += self.propulsion.pitching_moment(thrust)
        xdot = rigid_body_rates(mp, r, vel, quat, omega, force, moment)
        xdot += control_rates
        xdot += self.actuators.accelerations(controls, control_rates, list(command))
        coefficients = c0 + ad_hat * self.aero.alpha_dot_column
        loads = Loads(inputs, coefficients, (force[0] / mp.mass, force[1] / mp.mass,
                                             force[2] / mp.mass),
                      thrust, (ua, va, wa))
        return xdot, loads

    def derivative(self, x: np.ndarray, command: 'Sequence[float] | np.ndarray',
                   wind: Sequence[float] = CALM,
                   wind_rate: Sequence[float] = CALM) -> np.ndarray:
        """State derivative ẋ (21,) of state ``x`` (see :meth:`evaluate`)."""
        return np.array(self.evaluate(x, command, wind, wind_rate)[0])

    def _loads(self, c: 'list[float]', alpha: float,
               qbar_s: float) -> tuple[list[float], list[float]]:
        """Body force (N) and moment (N·m) of coefficients ``c`` at angle of attack ``alpha``."""
        cl, cd, cm, cy, croll, cn = c
        ca, sa = math.cos(alpha), math.sin(alpha)
        force = [qbar_s * (cl * sa - cd * ca), qbar_s * cy, -qbar_s * (cd * sa + cl * ca)]
        veh = self.vehicle
        moment = [qbar_s * veh.span * croll, qbar_s * veh.chord * cm, qbar_s * veh.span * cn]
        return force, moment
