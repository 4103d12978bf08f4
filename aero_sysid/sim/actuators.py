"""Control actuators: second-order servos with position limits, one per control.

Each control position δ follows its command through ``δ̈ = ωₙ²(δ_c - δ) - 2ζωₙ δ̇`` with the
command clipped to the control's limits first. Surfaces are in rad (aerospace sign), throttle in
[0, 1] (critically damped, so it never leaves that range). The servo makes every control position
continuous with a continuous rate, as a real surface is.
"""

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from aero_sysid.sampling.samples import CONTROL_INPUTS

CONTROL_NAMES = CONTROL_INPUTS


@dataclass(frozen=True)
class Servo:
    """One second-order actuator: natural frequency (rad/s), damping ratio, position limits."""

    natural_frequency: float
    damping: float
    lower: float
    upper: float


SURFACE_SERVO = Servo(30.0, 0.8, -math.radians(25.0), math.radians(25.0))
THROTTLE_SERVO = Servo(10.0, 1.0, 0.0, 1.0)


@dataclass(frozen=True)
class Actuators:
    """The servos of :data:`CONTROL_NAMES` (elevator, aileron, rudder, throttle), in that order."""

    servos: tuple[Servo, ...] = (SURFACE_SERVO, SURFACE_SERVO, SURFACE_SERVO, THROTTLE_SERVO)

    def __post_init__(self) -> None:
        if len(self.servos) != len(CONTROL_NAMES):
            raise ValueError(f'need one servo per control {CONTROL_NAMES}')

    def clip(self, command: np.ndarray) -> np.ndarray:
        """Commands (..., 4) clipped to each control's limits."""
        lower = np.array([s.lower for s in self.servos])
        upper = np.array([s.upper for s in self.servos])
        return np.clip(command, lower, upper)

    def accelerations(self, position: Sequence[float], rate: Sequence[float],
                      command: Sequence[float]) -> list[float]:
        """Control accelerations δ̈ (4 floats) from positions, rates and clipped commands."""
        return [s.natural_frequency * (s.natural_frequency * (c - p) - 2.0 * s.damping * r)
                for s, p, r, c in zip(self.servos, position, rate, command)]
