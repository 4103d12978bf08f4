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
C_{q_gust} = −C_q; for one fed the inertial rate, 0).

The roll gust p_g (the spanwise gradient of w_g) is not observable from one air-data point and
has no input. Its size is predictable from the measured vertical gust: the Dryden forms of
MIL-HDBK-1797 (Yeager, NASA CR-206937; the ones JSBSim flies) give p_g as a first-order process
of standard deviation σ_p = 1.9 σ_w / √(L_w b) and break 2.6 V / √(L_w b), with the
MIL-F-8785C scale length L_w of the altitude. The airframe's roll follows a share
k = a / (a + c) of it (first-order roll mode a = |L_p|, gust break c), so the gyro's p̂ carries
cov(p̂, p̂_g) = k var(p̂_g), and least squares on p̂ = p̂_a + p̂_g attenuates Cl_p̂ by
f = cov(p̂⊥, p̂_g) / var(p̂⊥). :func:`roll_gust_exposure` holds the per-sample factors,
:func:`roll_gust_covariance` the covariance they give; :mod:`~aero_sysid.identification.roll_gust`
turns it into the slopes' bias.
"""

import math
from typing import Optional

import numpy as np

from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.vehicle import Vehicle

# MIL-F-8785C rotational-gust time constants, × b / V (s per (m / (m/s))).
PITCH_LAG = 4.0 / math.pi
YAW_LAG = 3.0 / math.pi
# Lags (of the slower, pitch) a run's gust rates wait before they are given: the unknown
# state the lags start from has decayed to e^-3 = 5 %.
SETTLE_LAGS = 3.0
# MIL-HDBK-1797 Dryden roll gust: σ_p = ROLL_STD σ_w / √(L_w b) (rad/s per m/s × m),
# first-order break ROLL_BREAK V / √(L_w b) (rad/s).
ROLL_STD = 1.9
ROLL_BREAK = 2.6
FT = 0.3048
# Columns of a roll-gust exposure (see roll_gust_exposure).
EXPOSURE_COLUMNS = ('vertical_wind', 'roll_gust_scale', 'roll_damping_gain', 'roll_gust_break')


def vertical_scale_length(altitude: np.ndarray) -> np.ndarray:
    """MIL-F-8785C vertical turbulence scale L_w (m) at ``altitude`` (m above the ground).

    L_w = h below 1000 ft (at least 10 ft), 1750 ft above 2000 ft, linear between.
    """
    h = np.asarray(altitude, dtype=float) / FT
    low = np.maximum(h, 10.0)
    mid = 1000.0 + (h - 1000.0) * 0.75
    return np.where(h < 1000.0, low, np.where(h < 2000.0, mid, 1750.0)) * FT


def roll_gust_exposure(vertical_wind: np.ndarray, airspeed: np.ndarray,
                       dynamic_pressure: np.ndarray, altitude: np.ndarray,
                       vehicle: Vehicle) -> np.ndarray:
    """(M, 4) per-sample roll-gust factors, columns :data:`EXPOSURE_COLUMNS`.

    ``vertical_wind`` w_g (m/s, body FRD z; NaN where not measured), ``airspeed`` V (m/s),
    ``dynamic_pressure`` q̄ (Pa), ``altitude`` (m; the contract's altitude MSL stands for the
    height above the ground, which it does not carry: above 610 m L_w is the same anyway).
    Columns: w_g; var(p̂_g) / σ_w² = (ROLL_STD b / (2V))² / (L_w b) (s²/m²); the roll damping
    per unit Cl_p̂, q̄ S b² / (2V I'_xx) (1/s, I'_xx = (I_xx I_zz − I_xz²) / I_zz, the roll
    inertia with the product of inertia's coupling); the gust's break ROLL_BREAK V / √(L_w b)
    (1/s).
    """
    v = np.asarray(airspeed, dtype=float)
    b = vehicle.span
    scale = vertical_scale_length(altitude)
    inertia = (vehicle.ixx * vehicle.izz - vehicle.ixz ** 2) / vehicle.izz
    return np.column_stack([
        np.asarray(vertical_wind, dtype=float),
        (ROLL_STD * b / (2.0 * v)) ** 2 / (scale * b),
        np.asarray(dynamic_pressure, dtype=float) * vehicle.wing_area * b ** 2
        / (2.0 * v * inertia),
        ROLL_BREAK * v / np.sqrt(scale * b)])


def vertical_gust_variance(exposure: np.ndarray, runs: np.ndarray) -> float:
    """σ_w² (m²/s²) of samples with roll-gust ``exposure`` (N, 4): the vertical wind's variance.

    About its mean in each run (``runs`` (N,) labels: joined flights have their own means),
    over the samples where it was measured; 0 with fewer than two.
    """
    have = np.isfinite(exposure).all(axis=1)
    if have.sum() < 2:
        return 0.0
    wind, labels = exposure[have, 0], runs[have]
    centred = wind.copy()
    for label in np.unique(labels):
        at = labels == label
        centred[at] -= wind[at].mean()
    return float(np.mean(centred ** 2))


def roll_gust_variance(measured: np.ndarray, variance: float) -> float:
    """Mean var(p̂_g) of samples in a gust of σ_w² ``variance`` (m²/s²).

    ``measured`` (M, 4): the exposure rows with every factor measured (finite); 0 with none.
    """
    return variance * float(np.mean(measured[:, 1])) if len(measured) else 0.0


def roll_gust_covariance(measured: np.ndarray, cl_p_hat: float, variance: float) -> float:
    """cov(p̂, p̂_g) of samples with the exposure rows ``measured`` (M, 4, every factor finite).

    ``cl_p_hat``: the roll damping; ``variance``: σ_w² (m²/s²). σ_w² × the mean over the rows
    of k var(p̂_g) / σ_w², with k = a / (a + c), a = |Cl_p̂| × the damping gain, c the gust's
    break; 0 with no rows or no gust.
    """
    if not len(measured) or variance <= 0.0:
        return 0.0
    _, scale, gain, brk = measured.T
    damping = abs(cl_p_hat) * gain
    return variance * float(np.mean(damping / (damping + brk) * scale))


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
    """Streaming (q_g, r_g) (rad/s) from the measured wind, one sample at a time.

    The lags act on the wind's rate of change, which they never need as a derivative: over
    each step between samples the wind is taken as a straight line (first-order hold), so its
    rate is the step's difference quotient and the lag of that held rate is exact. A fitted
    differentiator instead (the sampler's centred window) loses the gust's fast part: its
    response falls below iω within the lags' band (on JSBSim's turbulence, T37, no sensor
    noise, the reconstructed air-relative pitch rate was off by 2.7 % of the gust's variance
    with it, 1.2 % without; docs/results.md).

    ``span`` b (m); ``max_gap`` (s): a longer step between samples restarts the lags (the
    gradient of a stretch the sampler did not see is unknown); :meth:`filter` says when a
    restarted run's rates are given.
    """

    def __init__(self, span: float, max_gap: float) -> None:
        self.span = float(span)
        self.max_gap_ns = int(round(max_gap * NS_PER_S))
        self._lag_lengths = np.array([PITCH_LAG, YAW_LAG]) * self.span   # τ × V (m)
        self._last: Optional[tuple[int, np.ndarray, np.ndarray]] = None  # stamp, wind, ω
        self._state: Optional[np.ndarray] = None
        self._settled = 0.0                  # pitch lags since the run's first step

    def reset(self) -> None:
        """Forget the lags' state (the next sample starts them again)."""
        self._last = None
        self._state = None

    def filter(self, stamps_ns: np.ndarray, airspeed: np.ndarray, wind: np.ndarray,
               rates: np.ndarray) -> np.ndarray:
        """(M, 2) gust rates q_g, r_g (rad/s) of consecutive samples.

        ``stamps_ns`` (M,) increasing; ``airspeed`` (M,) m/s; ``wind`` (M, 3) u_g, v_g, w_g
        (m/s, body FRD); ``rates`` (M, 3) p, q, r (rad/s). The rate held over a step is
        :func:`wind_rates` of the step's difference quotient and the mean of its ends' ω × W.
        A run (the first sample, or after a gap longer than ``max_gap`` or a sample without a
        finite wind) starts the lags from zero, the mean gust, at its first step, and its
        samples get NaN (the sampler drops them) until :data:`SETTLE_LAGS` pitch lags have
        passed: the state they started from is unknown (started at the first held rate
        instead, c310's turbulent training flight had its largest input errors in that first
        second, and least squares' Cm_q̂ came out −37 against −66 settled; docs/results.md).
        """
        out = np.full((len(stamps_ns), 2), np.nan)
        for i, (stamp, speed) in enumerate(zip(stamps_ns, airspeed)):
            here, omega = np.asarray(wind[i], dtype=float), np.asarray(rates[i], dtype=float)
            if not (np.all(np.isfinite(here)) and np.isfinite(speed)):
                self.reset()                       # no wind measured: no gust, lags restart
                continue
            last = self._last
            self._last = (int(stamp), here, omega)
            if last is None or stamp - last[0] > self.max_gap_ns or stamp <= last[0]:
                self._state = None
                continue
            step = (stamp - last[0]) / NS_PER_S
            change = np.tile((here[1:] - last[1][1:]) / step, (2, 1))
            rate = wind_rates(np.stack([last[1], here]), change,        # v̇_g, ẇ_g
                              np.stack([last[2], omega])).mean(axis=0)
            target = np.array([-rate[1] / speed, rate[0] / speed])
            lags = self._lag_lengths / speed
            if self._state is None:                # the run's first step: the lags start
                self._state, self._settled = np.zeros(2), 0.0     # from the mean, no gust
            decay = np.exp(-step / lags)
            self._state = decay * self._state + (1.0 - decay) * target
            self._settled += step / lags[0]
            if self._settled >= SETTLE_LAGS:
                out[i] = self._state
        return out
