"""The envelope pilot: loops that keep a lateral card's flight near its trim envelope.

Lateral excitation (aileron and rudder cards, sideslips, bank-to-bank rolls) leaves the pitch
axis and the speed to themselves: in a bank the nose drops and the speed builds. The
:class:`EnvelopePilot` is a :data:`~aero_sysid.sim.flight.Controller` that holds the trim pitch
attitude (elevator) and airspeed (throttle), and acts on the aileron only beyond ``max_bank``, so
inside the envelope the lateral inputs stay the card's own (uncorrelated with any feedback).
Its references are the measured state at its first call (the trim point).
"""

import math
from typing import Optional

from aero_sysid.sim.flight import MeasuredState


class EnvelopePilot:
    """Pitch-attitude and airspeed hold, bank protection beyond ``max_bank`` (rad).

    Gains: ``k_theta`` rad of elevator per rad of pitch error, ``k_q`` rad per rad/s of pitch
    rate, ``k_speed`` throttle fraction per m/s of airspeed error, ``k_bank`` rad of aileron per
    rad of bank beyond ``max_bank`` (signs aerospace: +elevator pitches nose down, +aileron rolls
    left).
    """

    def __init__(self, k_theta: float = 0.2, k_q: float = 0.05, k_speed: float = 0.05,
                 max_bank: float = math.radians(35.0), k_bank: float = 0.3) -> None:
        self.k_theta, self.k_q, self.k_speed = k_theta, k_q, k_speed
        self.max_bank, self.k_bank = max_bank, k_bank
        self._reference: Optional[tuple[float, float]] = None   # (theta rad, airspeed m/s)

    def __call__(self, t: float, m: MeasuredState) -> dict[str, float]:
        """Control increments (rad, throttle fraction) at flight time ``t`` (s)."""
        phi, theta, _ = m.euler
        if self._reference is None:
            self._reference = (theta, m.airspeed)
        theta_ref, speed_ref = self._reference
        excess = math.copysign(max(abs(phi) - self.max_bank, 0.0), phi)
        return {'elevator': self.k_theta * (theta - theta_ref) + self.k_q * m.angular_velocity[1],
                'throttle': -self.k_speed * (m.airspeed - speed_ref),
                'aileron': self.k_bank * excess}
