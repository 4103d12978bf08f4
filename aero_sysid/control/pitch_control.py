"""A gain-scheduled pitch stability augmentation from the live stability and control derivatives.

The consumer the ``derivatives`` topic exists for. Each design step turns a labelled Jacobian
(rows CL, Cm; columns alpha, q_hat, elevator and, when present, alpha_dot_hat) into the
dimensional short-period model at the current dynamic pressure q̄ = ½ρV², then places its poles
at a target natural frequency ω (rad/s) and damping ratio ζ with the feedback

    δe = K_α·(α - α_ref) + K_q·q        (added to the pilot's or autopilot's elevator)

Units and signs (aerospace body axes): α in rad, q in rad/s (positive nose up), δe in rad with
positive trailing edge down, which pitches the nose down (Cm_δe < 0). So K_q > 0 damps the pitch
rate and K_α > 0 stiffens the short period. α_ref follows α through a first-order lag of time
constant ``alpha_washout``: the α feedback acts on the short-period α excursion, not on trim
changes.

Short-period model (states α, q; the phugoid's speed and attitude held fixed), with
q̄S/(mV) = Q_z and q̄Sc̄/Iyy = Q_m::

    (1 - Z_α̇) α̇ = Z_α α + (1 + Z_q) q + Z_δe δe
    q̇ = M_α α + M_q q + M_α̇ α̇ + M_δe δe

    Z_α = -Q_z CL_α       Z_q = -Q_z CL_q c̄/(2V)    Z_α̇ = -Q_z CL_α̇ c̄/(2V)  Z_δe = -Q_z CL_δe
    M_α = Q_m Cm_α        M_q = Q_m Cm_q c̄/(2V)     M_α̇ = Q_m Cm_α̇ c̄/(2V)   M_δe = Q_m Cm_δe

(CD is neglected in Z_α, under 1 % of CL_α at cruise). Without an ``alpha_dot_hat`` input the
network's Cm_q and Cm_α are the effective ones, with the α̇ effect absorbed, as the model needs.

Pole placement: the feedback is rank one, so the closed-loop characteristic polynomial is affine
in (K_α, K_q). Matching it to (s² + 2ζωs + ω²)·r(s), r monic with free coefficients, is a square
linear system: for the bare two-state model (r = 1) it is::

    Z'_δe K_α + M'_δe K_q = -2ζω - tr A
    (Z'_δe A₂₂ - A₁₂ M'_δe) K_α + (A₁₁ M'_δe - Z'_δe A₂₁) K_q = ω² - det A

(A, B' = (Z'_δe, M'_δe) the model with the α̇ terms folded in). With the :class:`Actuator`
(second-order servo, loop delay as a first-order Padé term) and the α_ref washout appended as
states, the same linear solve places the short-period pair exactly and r(s) holds the remaining
poles, which must be stable. Leaving the servo out misplaces the pair badly when the target is
within a few times of the servo bandwidth: on the simulated RPV (30 rad/s servos, 50 Hz loop) a
two-state design for 10 rad/s and 0.9 flies at 19 rad/s and 0.61.

:class:`PitchController` schedules these gains on every command, rate-limits and bounds them,
and falls back to fixed conservative gains when derivatives are missing, flagged invalid, stale,
too uncertain (a required derivative whose standard deviation, from ``derivatives_std``, exceeds
``max_relative_std`` times its magnitude) or give no feasible design, blending back smoothly
once they recover.
"""

from dataclasses import dataclass
import math
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.sampling.vehicle import Vehicle

# (coefficient, input) entries the design needs; CL/q_hat, CL/elevator and the alpha_dot_hat
# entries are used when present (else 0).
REQUIRED = (('CL', 'alpha'), ('Cm', 'alpha'), ('Cm', 'q_hat'), ('Cm', 'elevator'))

SCHEDULED, BLENDING, FALLBACK = 'scheduled', 'blending', 'fallback'


class DesignError(AeroSysidError):
    """No feasible gains: the model is not controllable or the target leaves a pole unstable."""


@dataclass(frozen=True)
class Gains:
    """Pitch feedback gains: ``k_alpha`` rad of elevator per rad of α, ``k_q`` per rad/s of q.

    Also used for per-gain limits (same units) and rate limits (units per second).
    """

    k_alpha: float
    k_q: float

    def as_array(self) -> np.ndarray:
        """(2,) array (k_alpha, k_q)."""
        return np.array([self.k_alpha, self.k_q])

    @classmethod
    def of(cls, values: np.ndarray) -> 'Gains':
        """From a (2,) array (k_alpha, k_q)."""
        return cls(float(values[0]), float(values[1]))


@dataclass(frozen=True)
class ShortPeriodModel:
    """Dimensional short-period derivatives (see the module docstring for the equations).

    ``z_alpha`` Z_α (1/s), ``z_q`` Z_q (-), ``z_alpha_dot`` Z_α̇ (-), ``z_elevator`` Z_δe (1/s):
    the α̇ equation divided by V; ``m_alpha`` (1/s²), ``m_q`` (1/s), ``m_alpha_dot`` (1/s),
    ``m_elevator`` (1/s²): pitch acceleration per unit α, q, α̇, δe.
    """

    z_alpha: float
    z_q: float
    z_alpha_dot: float
    z_elevator: float
    m_alpha: float
    m_q: float
    m_alpha_dot: float
    m_elevator: float

    @classmethod
    def from_derivatives(cls, derivatives: LabelledArray, *, airspeed: float, density: float,
                         vehicle: Vehicle) -> 'ShortPeriodModel':
        """Dimensionalise a labelled Jacobian at airspeed (m/s) and density (kg/m³).

        ``derivatives``: rows coefficients, columns model inputs (the ``derivatives`` message
        layout); the other entries the equations use count as 0 when absent.

        Raises:
            ValueError: an entry of :data:`REQUIRED` is missing, or airspeed/density <= 0.
        """
        rows, cols = derivatives.rows, derivatives.cols
        if cols is None:
            raise ValueError('derivatives must be a 2-D labelled array (coefficients x inputs)')
        if not (airspeed > 0.0 and density > 0.0):
            raise ValueError(f'airspeed and density must be > 0, got {airspeed}, {density}')
        missing = [f'{r}/{c}' for r, c in REQUIRED if r not in rows or c not in cols]
        if missing:
            raise ValueError(f'derivatives lack {", ".join(missing)}')

        def d(row: str, col: str) -> float:
            return derivatives.get(row, col) if row in rows and col in cols else 0.0

        airspeed, density = float(airspeed), float(density)
        qbar_s = 0.5 * density * airspeed ** 2 * vehicle.wing_area
        q_z = qbar_s / (vehicle.mass * airspeed)               # 1/s per unit CL
        q_m = qbar_s * vehicle.chord / vehicle.iyy             # 1/s² per unit Cm
        rate = vehicle.chord / (2.0 * airspeed)                # s: q_hat per unit q (rad/s)
        return cls(z_alpha=-q_z * d('CL', 'alpha'), z_q=-q_z * rate * d('CL', 'q_hat'),
                   z_alpha_dot=-q_z * rate * d('CL', 'alpha_dot_hat'),
                   z_elevator=-q_z * d('CL', 'elevator'),
                   m_alpha=q_m * d('Cm', 'alpha'), m_q=q_m * rate * d('Cm', 'q_hat'),
                   m_alpha_dot=q_m * rate * d('Cm', 'alpha_dot_hat'),
                   m_elevator=q_m * d('Cm', 'elevator'))

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """State matrix A (2, 2) and input matrix B (2,) of ẋ = A x + B δe, x = (α, q).

        The α̇ terms are folded in (α̇ solved from its own equation first).
        """
        scale = 1.0 / (1.0 - self.z_alpha_dot)
        alpha_row = scale * np.array([self.z_alpha, 1.0 + self.z_q, self.z_elevator])
        q_row = (np.array([self.m_alpha, self.m_q, self.m_elevator])
                 + self.m_alpha_dot * alpha_row)
        a = np.array([alpha_row[:2], q_row[:2]])
        return a, np.array([alpha_row[2], q_row[2]])


@dataclass(frozen=True)
class Actuator:
    """What lies between the command and the surface, as the design models it.

    A second-order servo ``δ̈ = ω_s²(δ_c - δ) - 2ζ_s ω_s δ̇`` (``natural_frequency`` ω_s rad/s;
    0 = an ideal surface) after a ``delay`` (s: computation, transport and half the command
    period of a sample-and-hold) modelled by the Padé term (1 - sT/2)/(1 + sT/2).
    """

    natural_frequency: float = 0.0
    damping: float = 0.8
    delay: float = 0.0

    def __post_init__(self) -> None:
        for name, low in (('natural_frequency', 0.0), ('damping', 0.0), ('delay', 0.0)):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= low):
                raise ConfigError(f'actuator.{name} must be a finite number >= {low:g}, '
                                  f'got {value!r}')
        if self.natural_frequency > 0.0 and self.damping <= 0.0:
            raise ConfigError(f'actuator.damping must be > 0, got {self.damping!r}')


@dataclass(frozen=True)
class LoopModel:
    """The linear loop the design sees: ż = (a + b fᵀ) z with f = K_α·f_alpha + K_q·f_q.

    ``states`` names the entries of z: 'alpha', 'q', then 'elevator', 'elevator_rate' (servo),
    'delay' (Padé state) and 'alpha_ref' (washout) when modelled. ``a`` (n, n), ``b`` (n,),
    ``f_alpha`` and ``f_q`` (n,): the command is K_α (α - α_ref) + K_q q.
    """

    a: np.ndarray
    b: np.ndarray
    f_alpha: np.ndarray
    f_q: np.ndarray
    states: tuple[str, ...]

    def closed_loop(self, gains: Gains) -> np.ndarray:
        """Closed-loop state matrix (n, n) for ``gains``."""
        return self.a + np.outer(self.b, gains.k_alpha * self.f_alpha + gains.k_q * self.f_q)


def loop_model(model: ShortPeriodModel, actuator: Actuator = Actuator(),
               alpha_washout: float = 0.0) -> LoopModel:
    """Short period + servo + delay + α_ref washout (time constant s; 0 = fixed reference)."""
    states = ['alpha', 'q']
    if actuator.natural_frequency > 0.0:
        states += ['elevator', 'elevator_rate']
    if actuator.delay > 0.0:
        states.append('delay')
    if alpha_washout > 0.0:
        states.append('alpha_ref')
    n = len(states)
    ix = {s: i for i, s in enumerate(states)}
    a, b = np.zeros((n, n)), np.zeros(n)
    plant_a, plant_b = model.matrices()
    a[:2, :2] = plant_a
    # The servo's input y = c_y·z + d_y·u: the command itself, or the Padé output x_d - u.
    c_y, d_y = np.zeros(n), 1.0
    if 'delay' in ix:
        i, t = ix['delay'], actuator.delay
        a[i, i], b[i] = -2.0 / t, 4.0 / t
        c_y[i], d_y = 1.0, -1.0
    if 'elevator' in ix:
        i, j, w = ix['elevator'], ix['elevator_rate'], actuator.natural_frequency
        a[:2, i] += plant_b
        a[i, j] = 1.0
        a[j] += w * w * c_y
        b[j] += w * w * d_y
        a[j, i] -= w * w
        a[j, j] -= 2.0 * actuator.damping * w
    else:
        a[:2] += np.outer(plant_b, c_y)
        b[:2] += plant_b * d_y
    f_alpha, f_q = np.zeros(n), np.zeros(n)
    f_alpha[0], f_q[1] = 1.0, 1.0
    if 'alpha_ref' in ix:
        i = ix['alpha_ref']
        a[i, 0], a[i, i] = 1.0 / alpha_washout, -1.0 / alpha_washout
        f_alpha[i] = -1.0
    return LoopModel(a, b, f_alpha, f_q, tuple(states))


@dataclass(frozen=True)
class Design:
    """Placed gains and the ``other`` closed-loop poles of the loop model, (n - 2,) complex."""

    gains: Gains
    other: np.ndarray


def place_short_period(loop: LoopModel, frequency: float, damping: float) -> Design:
    """Gains that put a closed-loop pole pair at ``frequency`` (rad/s) and ``damping`` ratio.

    Raises:
        DesignError: the loop is not controllable (e.g. M_δe = 0) or another pole of the
            closed loop would be unstable.
    """
    if not (frequency > 0.0 and damping > 0.0):
        raise ValueError(f'frequency and damping must be > 0, got {frequency}, {damping}')
    n = loop.b.size
    p0 = np.poly(loop.a).real
    p_alpha = np.poly(loop.a + np.outer(loop.b, loop.f_alpha)).real - p0
    p_q = np.poly(loop.a + np.outer(loop.b, loop.f_q)).real - p0
    pair = np.array([1.0, 2.0 * damping * frequency, frequency ** 2])
    # Unknowns (K_α, K_q, r_1 .. r_{n-2}); one equation per coefficient of s^(n-1) .. s^0:
    # p0_k + K_α pα_k + K_q pq_k = pair_k + Σ_j r_j pair_(k-j).
    m = np.zeros((n, n))
    rhs = -p0[1:].copy()
    rhs[:2] += pair[1:]
    m[:, 0], m[:, 1] = p_alpha[1:], p_q[1:]
    for j in range(1, n - 1):
        for k in range(j, min(j + 2, n) + 1):
            m[k - 1, 1 + j] = -pair[k - j]
    # Columns scaled to one: the coefficients span many decades once the servo is in the loop.
    scale = np.max(np.abs(m), axis=0)
    if not np.all(scale > 0.0) or np.linalg.cond(m / scale) > 1e12:
        raise DesignError('the short period is not controllable with these derivatives '
                          '(elevator effectiveness ~ 0)')
    solution = np.linalg.solve(m / scale, rhs) / scale
    if not np.all(np.isfinite(solution)):
        raise DesignError('pole placement gave non-finite gains')
    gains = Gains.of(solution[:2])
    other = np.roots(np.concatenate([[1.0], solution[2:]])) if n > 2 else np.zeros(0, complex)
    if np.any(other.real >= 0.0):
        raise DesignError(f'target {frequency:g} rad/s, damping {damping:g} leaves a pole at '
                          f'{_pole_text(other[np.argmax(other.real)])}: not reachable with '
                          'this actuator')
    return Design(gains, other.astype(complex))


def _pole_text(pole: complex) -> str:
    return f'{pole.real:.3g}{pole.imag:+.3g}j'


@dataclass(frozen=True)
class PitchControlConfig:
    """Target, actuator model, limits and fallback of :class:`PitchController`.

    ``target_frequency`` rad/s and ``target_damping`` of the closed-loop short period;
    ``actuator`` as the design models it (default: a 30 rad/s servo in a 50 Hz loop, 15 ms of
    delay); ``gain_limit``: |K| bounds per gain;
    ``gain_rate_limit``: |dK/dt| bounds per gain (per second); ``stale_timeout``: s after which
    derivatives count as stale; ``fallback``: the fixed gains used without good derivatives;
    ``blend_time``: s to blend from the fallback to the scheduled gains once derivatives are
    good again; ``alpha_washout``: s, time constant of α_ref; ``max_increment``: rad, bound of
    the elevator increment; ``max_relative_std``: a required derivative whose σ exceeds this
    times its magnitude is not used (fallback); σ unknown (NaN, or none given) never counts.
    Field names match the controller node's parameters.
    """

    target_frequency: float = 10.0
    target_damping: float = 0.9
    actuator: Actuator = Actuator(natural_frequency=30.0, damping=0.8, delay=0.015)
    gain_limit: Gains = Gains(0.5, 0.15)
    gain_rate_limit: Gains = Gains(0.5, 0.1)
    stale_timeout: float = 0.5
    fallback: Gains = Gains(0.0, 0.02)
    blend_time: float = 1.0
    alpha_washout: float = 5.0
    max_increment: float = math.radians(10.0)
    max_relative_std: float = 0.5

    def __post_init__(self) -> None:
        positive = {'target_frequency': self.target_frequency,
                    'target_damping': self.target_damping,
                    'max_relative_std': self.max_relative_std,
                    'gain_rate_limit.k_alpha': self.gain_rate_limit.k_alpha,
                    'gain_rate_limit.k_q': self.gain_rate_limit.k_q,
                    'stale_timeout': self.stale_timeout, 'alpha_washout': self.alpha_washout,
                    'max_increment': self.max_increment}
        at_least_zero = {'gain_limit.k_alpha': self.gain_limit.k_alpha,
                         'gain_limit.k_q': self.gain_limit.k_q, 'blend_time': self.blend_time}
        check_settings(positive, at_least_zero,
                       (('k_alpha', self.fallback.k_alpha, self.gain_limit.k_alpha),
                        ('k_q', self.fallback.k_q, self.gain_limit.k_q)))


def step_gains(gains: np.ndarray, blend: float, scheduled: Optional[np.ndarray],
               fallback: np.ndarray, rate_limit: np.ndarray, dt: float,
               blend_time: float) -> tuple[np.ndarray, float, str]:
    """One command step of a scheduled controller's gains: (gains, blend, mode).

    Without ``scheduled`` gains the target is ``fallback`` and the blend restarts at 0; with
    them the blend grows by ``dt / blend_time`` (instantly when 0) toward the scheduled gains.
    The gains move toward the target by at most ``rate_limit × dt``. ``mode`` is FALLBACK,
    BLENDING or SCHEDULED (blend complete and the target reached).
    """
    if scheduled is None:
        blend, target = 0.0, fallback
    else:
        blend = 1.0 if blend_time == 0.0 else min(1.0, blend + dt / blend_time)
        target = blend * scheduled + (1.0 - blend) * fallback
    step = rate_limit * dt
    gains = gains + np.clip(target - gains, -step, step)
    mode = (FALLBACK if scheduled is None
            else SCHEDULED if blend >= 1.0 and np.allclose(gains, target) else BLENDING)
    return gains, blend, mode


def check_settings(positive: Mapping[str, Any], at_least_zero: Mapping[str, Any],
                   fallbacks: Sequence[tuple[str, float, float]]) -> None:
    """Refuse a controller setting that is out of its range, by name.

    A setting must be a finite number, > 0 in ``positive`` and >= 0 in ``at_least_zero``; each
    ``(gain, fallback value, gain limit)`` of ``fallbacks`` must lie within ±limit.

    Raises:
        ConfigError: naming the first setting refused.
    """
    for name, value in {**positive, **at_least_zero}.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ConfigError(f'{name} must be a finite number, got {value!r}')
        if value < 0.0 or (name in positive and value == 0.0):
            raise ConfigError(f'{name} must be {"> 0" if name in positive else ">= 0"}, '
                              f'got {value!r}')
    for name, value, limit in fallbacks:
        if not (math.isfinite(value) and abs(value) <= limit):
            raise ConfigError(f'fallback.{name} must be within ±gain_limit.{name} = '
                              f'{limit:g}, got {value!r}')


@dataclass(frozen=True)
class ControllerStatus:
    """The controller after its latest command.

    ``mode``: 'scheduled' (designed gains), 'blending' (moving from the fallback to them) or
    'fallback'; ``reason``: why not scheduled ('' when scheduled); ``gains``: the gains applied;
    ``scheduled``: the designed gains (after the magnitude limits), None without a design;
    ``blend``: weight of the scheduled gains in the target, 0..1; ``derivative_age``: s between
    the command and the derivatives' stamp (None before any); ``saturated``: the design hit a
    gain limit, so the target poles are not achieved.
    """

    mode: str
    reason: str
    gains: Gains
    scheduled: Optional[Gains]
    blend: float
    derivative_age: Optional[float]
    saturated: bool


@dataclass(frozen=True)
class _Derivatives:
    array: Optional[LabelledArray]
    stamp: float
    valid: bool
    reason: str
    std: Optional[LabelledArray] = None


class PitchController:
    """Gain-scheduled pitch damper and α feedback (see the module docstring).

    Feed it with :meth:`update_derivatives` whenever an estimate arrives and call
    :meth:`command` at the control rate; :attr:`status` tells what the last command did.
    Times are in s on one clock (the derivatives' stamps and the command times).
    """

    def __init__(self, vehicle: Vehicle,
                 config: PitchControlConfig = PitchControlConfig()) -> None:
        self.vehicle = vehicle
        self.config = config
        self._derivatives: Optional[_Derivatives] = None
        self._gains = config.fallback.as_array()
        self._blend = 0.0
        self._time: Optional[float] = None
        self._alpha_ref = 0.0
        self.status = ControllerStatus(FALLBACK, 'no derivatives yet', config.fallback, None,
                                       0.0, None, False)

    @property
    def derivative_stamp(self) -> Optional[float]:
        """Stamp (s) of the latest derivatives taken, valid or not; None before any."""
        return None if self._derivatives is None else self._derivatives.stamp

    def reconfigure(self, config: PitchControlConfig) -> None:
        """Use new settings from the next command on; gains and α_ref carry over."""
        self.config = config

    def update_derivatives(self, derivatives: Optional[LabelledArray], stamp: float,
                           valid: bool = True, reason: str = '',
                           std: Optional[LabelledArray] = None) -> None:
        """Take the latest derivative estimate.

        ``derivatives``: rows coefficients, columns inputs (a decoded ``derivatives`` message;
        None when none could be read); ``stamp``: s, the state sample they belong to;
        ``valid``: the producer's flag, with its ``reason`` when False; ``std``: their standard
        deviations (a decoded ``derivatives_std``, same labels), None when not known.
        """
        if derivatives is None:
            valid, reason = False, reason or 'no readable derivatives'
        elif not valid:
            reason = reason or 'flagged invalid'
        elif not np.all(np.isfinite(derivatives.values)):
            valid, reason = False, 'non-finite derivatives'
        self._derivatives = _Derivatives(derivatives, float(stamp), bool(valid),
                                         reason if not valid else '', std)

    def command(self, t: float, alpha: float, q: float, airspeed: float, density: float) -> float:
        """Elevator increment (rad, + trailing edge down) at time ``t`` (s).

        ``alpha``: rad; ``q``: pitch rate, rad/s, positive nose up; ``airspeed``: m/s;
        ``density``: kg/m³. The increment is added to the pilot's elevator command. The gains
        move toward their target by at most the rate limits times the time since the previous
        command; a time going backwards restarts α_ref.
        """
        cfg = self.config
        dt = 0.0 if self._time is None else t - self._time
        if self._time is None or dt < 0.0:
            self._alpha_ref, dt = alpha, 0.0
        self._time = t
        self._alpha_ref += -math.expm1(-dt / cfg.alpha_washout) * (alpha - self._alpha_ref)
        age = None if self._derivatives is None else t - self._derivatives.stamp
        scheduled, saturated, reason = self._schedule(age, airspeed, density)
        self._gains, self._blend, mode = step_gains(
            self._gains, self._blend, None if scheduled is None else scheduled.as_array(),
            cfg.fallback.as_array(), cfg.gain_rate_limit.as_array(), dt, cfg.blend_time)
        self.status = ControllerStatus(mode, reason, Gains.of(self._gains), scheduled,
                                       self._blend, age, saturated)
        k_alpha, k_q = self._gains
        increment = k_alpha * (alpha - self._alpha_ref) + k_q * q
        return float(np.clip(increment, -cfg.max_increment, cfg.max_increment))

    def _schedule(self, age: Optional[float], airspeed: float, density: float
                  ) -> tuple[Optional[Gains], bool, str]:
        """Designed gains (limited) and whether limited; None and the reason when none."""
        cfg, d = self.config, self._derivatives
        if d is None or age is None:
            return None, False, 'no derivatives yet'
        if not d.valid or d.array is None:
            return None, False, f'derivatives invalid: {d.reason}'
        if age > cfg.stale_timeout:
            return None, False, f'derivatives stale: {age:.3f} s old'
        if age < -cfg.stale_timeout:
            return None, False, f'derivatives stamped {-age:.3f} s after the command'
        uncertain = uncertain_derivatives(d.array, d.std, cfg.max_relative_std)
        if uncertain:
            return None, False, f'derivatives uncertain: {uncertain}'
        try:
            model = ShortPeriodModel.from_derivatives(d.array, airspeed=airspeed,
                                                      density=density, vehicle=self.vehicle)
        except ValueError as exc:
            return None, False, f'derivatives unusable: {exc}'
        if not model.m_elevator < 0.0:
            return None, False, ('derivatives unusable: Cm/elevator = '
                                 f'{d.array.get("Cm", "elevator"):.3g}: expected < 0 '
                                 '(+elevator pitches nose down)')
        try:
            design = place_short_period(loop_model(model, cfg.actuator, cfg.alpha_washout),
                                        cfg.target_frequency, cfg.target_damping)
        except DesignError as exc:
            return None, False, f'no design: {exc}'
        limit = cfg.gain_limit.as_array()
        raw = design.gains.as_array()
        limited = np.clip(raw, -limit, limit)
        return Gains.of(limited), bool(np.any(limited != raw)), ''


def uncertain_derivatives(derivatives: LabelledArray, std: Optional[LabelledArray], ratio: float,
                          required: Sequence[tuple[str, str]] = REQUIRED) -> str:
    """The ``required`` derivatives whose σ exceeds ``ratio`` × |value|, as text ('' if none)."""
    if std is None or std.cols is None:
        return ''
    out = []
    for row, col in required:
        if row in std.rows and col in std.cols and row in derivatives.rows \
                and derivatives.cols is not None and col in derivatives.cols:
            value, sigma = derivatives.get(row, col), std.get(row, col)
            if sigma > ratio * abs(value):     # False for an unknown (NaN) σ
                out.append(f'{row}/{col} σ {sigma:.3g} > {ratio:g} × |{value:.3g}|')
    return '; '.join(out)
