"""Rotational gusts from the measured wind: the rates of the air mass the airframe flies through.

In turbulence the air itself rotates across the airframe: a vertical gust that grows along the
flight path reaches the tail later than the wing, which the tail feels as a pitch rate, and a
side gust does the same to the fin in yaw. The damping terms of the aerodynamics act on the
body rates relative to the air, which no gyro measures; fitted on the gyro alone, the damping
derivatives (Cm_q, Cn_r) and everything correlated with them come out biased. On JSBSim's
MIL-F-8785C turbulence, least squares' T37 Cm_α was 84 % off and its Cm_q 100 % off for this
reason (docs/results.md).

The wind is measured: with an ``air_velocity`` topic the sampler has the velocity over ground
and the velocity relative to the air, both in body axes, and their difference is the wind
(u_g, v_g, w_g), body FRD, m/s. What the airframe flies through is its change in a frame that
does not turn with the body (:func:`wind_rates`: a steady wind seen from a pitching body
changes too). Its rotation follows the MIL-F-8785C / MIL-HDBK-1797 forms, with Etkin's signs
(q_g = −∂w_g/∂x, r_g = ∂v_g/∂x; Taylor's frozen field turns ∂/∂x into d/dt / V):

    q_g = −ẇ_g / V, lagged by τ_q = 4b / (πV)
    r_g = +v̇_g / V, lagged by τ_r = 3b / (πV)

(first-order lags: the span b averages the gradient). The rates relative to the air are then
q − q_g and r − r_g. The sampler offers them as separate inputs, ``q_gust_hat`` = q_g c̄/(2V)
and ``r_gust_hat`` = r_g b/(2V), beside q̂ and r̂, so the fit learns their coefficients from the
data instead of assuming a model of the airframe (for a damping term fed the air-relative rate,
C_{q_gust} = −C_q; for one fed the inertial rate, 0). The roll gust p_g (the spanwise gradient
of w_g) is not observable from one air-data point and has no input.
"""

import math
from typing import Optional

import numpy as np

from aero_sysid.messages.records import NS_PER_S

# MIL-F-8785C rotational-gust time constants, × b / V (s per (m / (m/s))).
PITCH_LAG = 4.0 / math.pi
YAW_LAG = 3.0 / math.pi


def wind_rates(wind: np.ndarray, body_change: np.ndarray, rates: np.ndarray) -> np.ndarray:
    """(M, 2) v̇_g, ẇ_g (m/s², body FRD): the wind's change in a frame that does not rotate.

    ``wind`` (M, 3) u_g, v_g, w_g (m/s, body FRD); ``body_change`` (M, 2) the time derivatives
    of its body v and w components, as the turning body sees them; ``rates`` (M, 3) p, q, r
    (rad/s). A body turning at ω sees a steady wind W change by −ω × W; adding ω × W back
    leaves the change the aircraft flies through: v̇ + (r u − p w), ẇ + (p v − q u).
    """
    u, v, w = wind[:, 0], wind[:, 1], wind[:, 2]
    p, q, r = rates[:, 0], rates[:, 1], rates[:, 2]
    return np.column_stack([body_change[:, 0] + r * u - p * w,
                            body_change[:, 1] + p * v - q * u])


class GustRateFilter:
    """Streaming (q_g, r_g) (rad/s) from the wind's rates of change, one sample at a time.

    ``span`` b (m); ``max_gap`` (s): a longer step between samples restarts the lags from the
    new sample's value (the gradient of a stretch the sampler did not see is unknown).
    """

    def __init__(self, span: float, max_gap: float) -> None:
        self.span = float(span)
        self.max_gap_ns = int(round(max_gap * NS_PER_S))
        self._last_ns: Optional[int] = None
        self._state = np.zeros(2)

    def reset(self) -> None:
        """Forget the lags' state (the next sample starts them again)."""
        self._last_ns = None

    def filter(self, stamps_ns: np.ndarray, airspeed: np.ndarray,
               wind_rates: np.ndarray) -> np.ndarray:
        """(M, 2) gust rates q_g, r_g (rad/s) of consecutive samples.

        ``stamps_ns`` (M,) increasing; ``airspeed`` (M,) m/s; ``wind_rates`` (M, 2): v̇_g, ẇ_g
        (m/s², body FRD). The lags are exact for inputs held over each step. A sample without a
        finite wind rate gets NaN (the sampler then drops it) and restarts the lags.
        """
        out = np.empty((len(stamps_ns), 2))
        for i, (stamp, speed, (v_dot, w_dot)) in enumerate(zip(stamps_ns, airspeed, wind_rates)):
            target = np.array([-w_dot / speed, v_dot / speed])
            if not np.all(np.isfinite(target)):      # no wind measured: no gust, lags restart
                self._last_ns = None
                out[i] = np.nan
                continue
            if self._last_ns is None or stamp - self._last_ns > self.max_gap_ns:
                self._state = target
            else:
                step = (stamp - self._last_ns) / NS_PER_S
                lags = np.array([PITCH_LAG, YAW_LAG]) * self.span / speed
                decay = np.exp(-step / lags)
                self._state = decay * self._state + (1.0 - decay) * target
            self._last_ns = int(stamp)
            out[i] = self._state
        return out
