"""Propeller thrust from throttle and airspeed, acting along a line offset below the CG.

Thrust is ``T = (ρ/ρ₀)·throttle·(T_static - k_V·V)`` (N): a fixed-pitch propeller whose thrust
falls linearly with airspeed. It acts along body x (FRD) on a line ``offset_z`` m below the CG,
so more thrust pitches the nose up: moment about the CG ``M = r × F = (0, offset_z·T, 0)`` N·m.
"""

from dataclasses import dataclass

from aero_sysid.sampling.atmosphere import SEA_LEVEL_DENSITY


@dataclass(frozen=True)
class Propulsion:
    """Thrust model constants (SI)."""

    static_thrust: float = 100.0      # N at V = 0, full throttle, sea level
    thrust_speed_slope: float = 1.8   # N per m/s of airspeed at full throttle
    offset_z: float = 0.05            # m, thrust line below the CG (body FRD)

    def thrust(self, throttle: float, airspeed: float, density: float) -> float:
        """Thrust (N) along body x for throttle in [0, 1], airspeed (m/s), density (kg/m³)."""
        return (density / SEA_LEVEL_DENSITY) * throttle * (
            self.static_thrust - self.thrust_speed_slope * airspeed)

    def pitching_moment(self, thrust: float) -> float:
        """Propulsive pitching moment about the CG (N·m, body FRD y, + nose up) of ``thrust``."""
        return self.offset_z * thrust
