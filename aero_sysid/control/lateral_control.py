"""A gain-scheduled yaw damper and roll-rate augmentation from the live lateral derivatives.

The lateral counterpart of :mod:`~aero_sysid.control.pitch_control`. Each design step turns a
labelled Jacobian (rows CY, Cl, Cn; columns beta, p_hat, r_hat, aileron, rudder) into the
dimensional lateral-directional model at the current dynamic pressure q̄ = ½ρV², then picks the
feedback

    δa = K_p·p                 δr = K_r·(r - r_ref)        (added to the pilot's commands)

so that the closed-loop roll mode has the target time constant τ (s) and the Dutch roll the
target damping ratio ζ. Units and signs (aerospace body axes): p, r in rad/s (positive right
wing down, nose right); +aileron rolls left (Cl_δa < 0) and +rudder yaws nose left (Cn_δr < 0),
so K_p > 0 and K_r > 0 damp. r_ref follows r through a first-order lag of time constant
``yaw_washout`` (the washout of a yaw damper): the damper opposes the Dutch-roll yaw rate, not the
steady yaw rate of a turn.

Lateral model (states β, p, r, φ about wings-level flight at α₀, with θ₀ = α₀, i.e. level),
Q_y = q̄S/(mV), b̂ = b/(2V)::

    β̇ = Y_β β + (Y_p + sin α₀) p + (Y_r - cos α₀) r + (g/V) cos α₀ φ + Y_δa δa + Y_δr δr
    Ixx ṗ - Ixz ṙ = q̄Sb (Cl_β β + Cl_p b̂ p + Cl_r b̂ r + Cl_δa δa + Cl_δr δr)
    Izz ṙ - Ixz ṗ = q̄Sb (Cn_β β + Cn_p b̂ p + Cn_r b̂ r + Cn_δa δa + Cn_δr δr)
    φ̇ = p + tan α₀ r

    Y_β = Q_y CY_β   Y_p = Q_y CY_p b̂   Y_r = Q_y CY_r b̂   Y_δ = Q_y CY_δ

Two-state Dutch-roll approximation (β, r only; :func:`two_state_yaw_gain`): with the damper
``N_r → N_r + N_δr K_r`` and ``β̇``'s r coefficient ``Y_r - 1 + Y_δr K_r``, the characteristic
polynomial s² - tr·s + det has trace and determinant affine in K_r, and tr² = 4ζ² det is a
quadratic for K_r. One-state roll approximation: τ = -1/(L_p + L_δa K_p).

The design (:func:`place_lateral`) starts from those two and solves, by Newton's method on the
full loop (the four rigid states, both servos and the loop delay as in
:func:`~aero_sysid.control.pitch_control.loop_model`, and the r_ref washout), for the exact
roll-mode pole -1/τ and the exact Dutch-roll damping; the modes are picked by their participation
factors (the roll mode has the largest p share of the real modes, the Dutch roll the largest β
share of the oscillatory ones).

:class:`LateralController` schedules, rate-limits and bounds these gains and falls back to fixed
conservative gains exactly as :class:`~aero_sysid.control.pitch_control.PitchController` does
(missing, flagged invalid, stale, too uncertain derivatives, or no feasible design), blending
back once they recover.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

from aero_sysid.control.pitch_control import (
    Actuator,
    check_settings,
    DesignError,
    FALLBACK,
    step_gains,
    uncertain_derivatives,
)
from aero_sysid.errors import ConfigError
from aero_sysid.messages.arrays import LabelledArray
from aero_sysid.sampling.atmosphere import GRAVITY
from aero_sysid.sampling.vehicle import Vehicle

# (coefficient, input) entries the design needs; the other lateral entries are used when
# present (else 0).
REQUIRED = (('Cl', 'p_hat'), ('Cl', 'aileron'), ('Cn', 'r_hat'), ('Cn', 'beta'),
            ('Cn', 'rudder'))
STATES = ('beta', 'p', 'r', 'phi')


@dataclass(frozen=True)
class LateralGains:
    """Lateral gains: ``k_p`` rad of aileron per rad/s of p, ``k_r`` rad of rudder per rad/s of r.

    Also used for per-gain limits (same units) and rate limits (units per second).
    """

    k_p: float
    k_r: float

    def as_array(self) -> np.ndarray:
        """(2,) array (k_p, k_r)."""
        return np.array([self.k_p, self.k_r])

    @classmethod
    def of(cls, values: np.ndarray) -> 'LateralGains':
        """From a (2,) array (k_p, k_r)."""
        return cls(float(values[0]), float(values[1]))


@dataclass(frozen=True)
class LateralModel:
    """Dimensional lateral model ẋ = a x + b_aileron δa + b_rudder δr, x = (β, p, r, φ).

    ``a`` (4, 4) in 1/s (β, φ in rad; p, r in rad/s); ``b_aileron``, ``b_rudder`` (4,) per rad.
    The inertia coupling (Ixz) is solved into the p and r rows (the primed derivatives).
    """

    a: np.ndarray
    b_aileron: np.ndarray
    b_rudder: np.ndarray

    @classmethod
    def from_derivatives(cls, derivatives: LabelledArray, *, airspeed: float, density: float,
                         vehicle: Vehicle, alpha: float = 0.0) -> 'LateralModel':
        """Dimensionalise a labelled Jacobian at airspeed (m/s), density (kg/m³), α₀ (rad).

        ``derivatives``: rows coefficients, columns model inputs (the ``derivatives`` message
        layout); the entries beyond :data:`REQUIRED` count as 0 when absent.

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

        def row(name: str) -> np.ndarray:
            """(β, p, r, δa, δr) derivatives of one coefficient, per rad and per rad/s."""
            values = [derivatives.get(name, c) if name in rows and c in cols else 0.0
                      for c in ('beta', 'p_hat', 'r_hat', 'aileron', 'rudder')]
            return np.array(values) * np.array([1.0, rate, rate, 1.0, 1.0])

        airspeed, density = float(airspeed), float(density)
        rate = vehicle.span / (2.0 * airspeed)                 # s: p_hat per unit p (rad/s)
        qbar_s = 0.5 * density * airspeed ** 2 * vehicle.wing_area
        side = qbar_s / (vehicle.mass * airspeed) * row('CY')
        inertia = np.array([[vehicle.ixx, -vehicle.ixz], [-vehicle.ixz, vehicle.izz]])
        moments = np.linalg.solve(inertia, qbar_s * vehicle.span * np.array([row('Cl'),
                                                                             row('Cn')]))
        a = np.zeros((4, 4))
        a[0, :3] = side[:3] + [0.0, math.sin(alpha), -math.cos(alpha)]
        a[0, 3] = GRAVITY * math.cos(alpha) / airspeed
        a[1:3, :3] = moments[:, :3]
        a[3, 1], a[3, 2] = 1.0, math.tan(alpha)
        b = np.vstack([side[3:], moments[:, 3:], [0.0, 0.0]])
        return cls(a, b[:, 0].copy(), b[:, 1].copy())


def two_state_yaw_gain(model: LateralModel, damping: float) -> float:
    """K_r (rad per rad/s) giving the two-state (β, r) Dutch roll the ``damping`` ratio.

    Uses the model's β and r rows only (module docstring; no washout, ideal rudder).

    Raises:
        DesignError: no real gain reaches the damping (or the rudder has no yaw authority).
    """
    a, b = model.a[np.ix_([0, 2], [0, 2])], model.b_rudder[[0, 2]]
    trace0, det0 = np.trace(a), np.linalg.det(a)
    trace1, det1 = b[1], a[0, 0] * b[1] - a[1, 0] * b[0]   # d trace/dK, d det/dK
    # (trace0 + trace1 K)² = 4ζ² (det0 + det1 K), with trace < 0.
    z4 = 4.0 * damping ** 2
    roots = np.roots([trace1 ** 2, 2.0 * trace0 * trace1 - z4 * det1, trace0 ** 2 - z4 * det0])
    good = [float(k.real) for k in roots if abs(k.imag) <= 1e-9 * max(1.0, abs(k))
            and trace0 + trace1 * k.real < 0.0 and det0 + det1 * k.real > 0.0]
    if trace1 == 0.0 or not good:
        raise DesignError(f'no yaw-damper gain gives the two-state Dutch roll damping {damping:g}')
    return min(good, key=abs)


@dataclass(frozen=True)
class LateralLoop:
    """The linear loop: ż = (a + K_p b_a f_pᵀ + K_r b_r f_rᵀ) z; ``states`` names z's entries.

    'beta', 'p', 'r', 'phi', then per modelled channel 'aileron', 'aileron_rate', 'rudder',
    'rudder_rate' (servos), 'aileron_delay', 'rudder_delay' (Padé states) and 'r_ref' (washout).
    """

    a: np.ndarray
    b_aileron: np.ndarray
    b_rudder: np.ndarray
    f_p: np.ndarray
    f_r: np.ndarray
    states: tuple[str, ...]

    def closed_loop(self, gains: LateralGains) -> np.ndarray:
        """Closed-loop state matrix (n, n) for ``gains``."""
        return (self.a + gains.k_p * np.outer(self.b_aileron, self.f_p)
                + gains.k_r * np.outer(self.b_rudder, self.f_r))


def lateral_loop(model: LateralModel, actuator: Actuator = Actuator(),
                 yaw_washout: float = 0.0) -> LateralLoop:
    """Lateral model + servo and delay per surface + r_ref washout (s; 0 = no washout)."""
    states = list(STATES)
    for surface in ('aileron', 'rudder'):
        if actuator.natural_frequency > 0.0:
            states += [surface, f'{surface}_rate']
        if actuator.delay > 0.0:
            states.append(f'{surface}_delay')
    if yaw_washout > 0.0:
        states.append('r_ref')
    n = len(states)
    ix = {s: i for i, s in enumerate(states)}
    a = np.zeros((n, n))
    a[:4, :4] = model.a
    inputs = {}
    for surface, plant_b in (('aileron', model.b_aileron), ('rudder', model.b_rudder)):
        b = np.zeros(n)
        # The servo's input y = c_y·z + d_y·u: the command itself, or the Padé output x_d - u.
        c_y, d_y = np.zeros(n), 1.0
        if f'{surface}_delay' in ix:
            i, t = ix[f'{surface}_delay'], actuator.delay
            a[i, i], b[i] = -2.0 / t, 4.0 / t
            c_y[i], d_y = 1.0, -1.0
        if surface in ix:
            i, j, w = ix[surface], ix[f'{surface}_rate'], actuator.natural_frequency
            a[:4, i] += plant_b
            a[i, j] = 1.0
            a[j] += w * w * c_y
            b[j] += w * w * d_y
            a[j, i] -= w * w
            a[j, j] -= 2.0 * actuator.damping * w
        else:
            a[:4] += np.outer(plant_b, c_y)
            b[:4] += plant_b * d_y
        inputs[surface] = b
    f_p, f_r = np.zeros(n), np.zeros(n)
    f_p[1], f_r[2] = 1.0, 1.0
    if 'r_ref' in ix:
        i = ix['r_ref']
        a[i, 2], a[i, i] = 1.0 / yaw_washout, -1.0 / yaw_washout
        f_r[i] = -1.0
    return LateralLoop(a, inputs['aileron'], inputs['rudder'], f_p, f_r, tuple(states))


@dataclass(frozen=True)
class LateralModes:
    """Roll-mode pole (1/s, real) and the Dutch-roll pole (upper half plane) of a loop."""

    roll: float
    dutch_roll: complex

    @property
    def roll_time_constant(self) -> float:
        """s, -1/roll."""
        return -1.0 / self.roll

    @property
    def dutch_roll_damping(self) -> float:
        """Damping ratio of the Dutch roll."""
        return float(-self.dutch_roll.real / abs(self.dutch_roll))

    @property
    def dutch_roll_frequency(self) -> float:
        """Natural frequency (rad/s) of the Dutch roll."""
        return float(abs(self.dutch_roll))


def lateral_modes(a: np.ndarray, states: tuple[str, ...] = STATES) -> LateralModes:
    """Roll and Dutch-roll modes of a state matrix, by participation factors (module docstring).

    Raises:
        DesignError: no real mode or no oscillatory mode.
    """
    values, right = np.linalg.eig(a)
    participation = np.abs(right * np.linalg.inv(right).T)
    share = participation / participation.sum(axis=0)
    p, beta = share[states.index('p')], share[states.index('beta')]
    real = [i for i, v in enumerate(values) if abs(v.imag) <= 1e-9 * max(1.0, abs(v))]
    oscillatory = [i for i, v in enumerate(values) if v.imag > 1e-9 * max(1.0, abs(v))]
    if not real or not oscillatory:
        raise DesignError('the lateral loop has no separate roll and Dutch-roll modes')
    roll = max(real, key=lambda i: p[i])
    dutch = max(oscillatory, key=lambda i: beta[i])
    return LateralModes(float(values[roll].real), complex(values[dutch]))


@dataclass(frozen=True)
class LateralDesign:
    """Designed gains and the closed-loop modes of the loop model they give."""

    gains: LateralGains
    modes: LateralModes


def place_lateral(loop: LateralLoop, model: LateralModel, roll_time_constant: float,
                  dutch_roll_damping: float, *, iterations: int = 30) -> LateralDesign:
    """Gains giving the loop the roll time constant (s) and the Dutch-roll damping ratio.

    ``model``: the plant of ``loop``, for the starting guess (one-state roll, two-state Dutch
    roll). Newton's method with a finite-difference Jacobian, to 1e-9 on both targets.

    Raises:
        DesignError: no aileron or rudder authority, no convergence, or a closed-loop mode other
            than the spiral unstable.
    """
    if not (roll_time_constant > 0.0 and 0.0 < dutch_roll_damping < 1.0):
        raise ValueError('need roll_time_constant > 0 and 0 < dutch_roll_damping < 1, got '
                         f'{roll_time_constant}, {dutch_roll_damping}')
    l_p, l_aileron = model.a[1, 1], model.b_aileron[1]
    if not l_aileron < 0.0 or model.b_rudder[2] == 0.0:
        raise DesignError('no aileron or rudder authority with these derivatives '
                          '(expected Cl/aileron < 0 and Cn/rudder != 0)')
    gains = np.array([(-1.0 / roll_time_constant - l_p) / l_aileron,
                      two_state_yaw_gain(model, dutch_roll_damping)])

    def residual(k: np.ndarray) -> np.ndarray:
        modes = lateral_modes(loop.closed_loop(LateralGains.of(k)), loop.states)
        return np.array([modes.roll * roll_time_constant + 1.0,
                         modes.dutch_roll_damping - dutch_roll_damping])

    for _ in range(iterations):
        r = residual(gains)
        if np.all(np.abs(r) < 1e-9):
            break
        steps = 1e-6 * np.maximum(np.abs(gains), 1e-3)
        jac = np.column_stack([(residual(gains + np.eye(2)[j] * steps[j]) - r) / steps[j]
                               for j in range(2)])
        if not np.all(np.isfinite(jac)) or abs(np.linalg.det(jac)) < 1e-300:
            raise DesignError('lateral design: singular Newton step')
        gains = gains - np.linalg.solve(jac, r)
    else:
        raise DesignError(f'lateral design did not converge for τ {roll_time_constant:g} s, '
                          f'ζ {dutch_roll_damping:g}')
    result = LateralGains.of(gains)
    closed = loop.closed_loop(result)
    modes = lateral_modes(closed, loop.states)
    spiral = min((v for v in np.linalg.eigvals(closed) if abs(v.imag) < 1e-9),
                 key=abs, default=0.0)
    unstable = [v for v in np.linalg.eigvals(closed) if v.real >= 0.0 and v != spiral]
    if unstable:
        raise DesignError(f'lateral design leaves a pole at {complex(unstable[0]):.3g}')
    return LateralDesign(result, modes)


@dataclass(frozen=True)
class LateralControlConfig:
    """Targets, actuator model, limits and fallback of :class:`LateralController`.

    ``roll_time_constant`` s and ``dutch_roll_damping`` of the closed loop; ``actuator`` as the
    design models it (default the 30 rad/s servo, 15 ms of delay); ``gain_limit``: |K| bounds;
    ``gain_rate_limit``: |dK/dt| bounds (per second); ``stale_timeout`` s; ``fallback``: the
    fixed gains used without good derivatives; ``blend_time`` s; ``yaw_washout`` s, time
    constant of r_ref; ``max_increment``: rad, bound of each surface increment;
    ``max_relative_std`` as in :class:`~aero_sysid.control.pitch_control.PitchControlConfig`.
    """

    roll_time_constant: float = 0.15
    dutch_roll_damping: float = 0.6
    actuator: Actuator = Actuator(natural_frequency=30.0, damping=0.8, delay=0.015)
    gain_limit: LateralGains = LateralGains(0.3, 0.5)
    gain_rate_limit: LateralGains = LateralGains(0.3, 0.5)
    stale_timeout: float = 0.5
    fallback: LateralGains = LateralGains(0.0, 0.05)
    blend_time: float = 1.0
    yaw_washout: float = 4.0
    max_increment: float = math.radians(10.0)
    max_relative_std: float = 0.5

    def __post_init__(self) -> None:
        positive = {'roll_time_constant': self.roll_time_constant,
                    'dutch_roll_damping': self.dutch_roll_damping,
                    'max_relative_std': self.max_relative_std,
                    'gain_rate_limit.k_p': self.gain_rate_limit.k_p,
                    'gain_rate_limit.k_r': self.gain_rate_limit.k_r,
                    'stale_timeout': self.stale_timeout, 'yaw_washout': self.yaw_washout,
                    'max_increment': self.max_increment}
        at_least_zero = {'gain_limit.k_p': self.gain_limit.k_p,
                         'gain_limit.k_r': self.gain_limit.k_r, 'blend_time': self.blend_time}
        check_settings(positive, at_least_zero,
                       (('k_p', self.fallback.k_p, self.gain_limit.k_p),
                        ('k_r', self.fallback.k_r, self.gain_limit.k_r)))
        if not self.dutch_roll_damping < 1.0:
            raise ConfigError(f'dutch_roll_damping must be < 1, got {self.dutch_roll_damping!r}')


@dataclass(frozen=True)
class LateralStatus:
    """The controller after its latest command (fields as in the pitch ``ControllerStatus``)."""

    mode: str
    reason: str
    gains: LateralGains
    scheduled: Optional[LateralGains]
    blend: float
    derivative_age: Optional[float]
    saturated: bool


class LateralController:
    """Gain-scheduled roll-rate augmentation and yaw damper (see the module docstring).

    Feed it with :meth:`update_derivatives` whenever an estimate arrives and call
    :meth:`command` at the control rate; :attr:`status` tells what the last command did.
    Times are in s on one clock.
    """

    def __init__(self, vehicle: Vehicle,
                 config: LateralControlConfig = LateralControlConfig()) -> None:
        self.vehicle = vehicle
        self.config = config
        self._derivatives: Optional[tuple[Optional[LabelledArray], float, bool, str,
                                          Optional[LabelledArray]]] = None
        self._gains = config.fallback.as_array()
        self._blend = 0.0
        self._time: Optional[float] = None
        self._r_ref = 0.0
        self.status = LateralStatus(FALLBACK, 'no derivatives yet', config.fallback, None, 0.0,
                                    None, False)

    @property
    def derivative_stamp(self) -> Optional[float]:
        """Stamp (s) of the latest derivatives taken, valid or not; None before any."""
        return None if self._derivatives is None else self._derivatives[1]

    def reconfigure(self, config: LateralControlConfig) -> None:
        """Use new settings from the next command on; gains and r_ref carry over."""
        self.config = config

    def update_derivatives(self, derivatives: Optional[LabelledArray], stamp: float,
                           valid: bool = True, reason: str = '',
                           std: Optional[LabelledArray] = None) -> None:
        """Take the latest derivative estimate (arguments as for the pitch controller)."""
        if derivatives is None:
            valid, reason = False, reason or 'no readable derivatives'
        elif not valid:
            reason = reason or 'flagged invalid'
        elif not np.all(np.isfinite(derivatives.values)):
            valid, reason = False, 'non-finite derivatives'
        self._derivatives = (derivatives, float(stamp), bool(valid), reason if not valid else '',
                             std)

    def command(self, t: float, p: float, r: float, airspeed: float, density: float,
                alpha: float = 0.0) -> dict[str, float]:
        """Aileron and rudder increments (rad, keys 'aileron', 'rudder') at time ``t`` (s).

        ``p``, ``r``: body rates, rad/s; ``airspeed`` m/s; ``density`` kg/m³; ``alpha`` rad
        (the design's α₀). Gains move toward their target within the rate limits; a time going
        backwards restarts r_ref.
        """
        cfg = self.config
        dt = 0.0 if self._time is None else t - self._time
        if self._time is None or dt < 0.0:
            self._r_ref, dt = r, 0.0
        self._time = t
        self._r_ref += -math.expm1(-dt / cfg.yaw_washout) * (r - self._r_ref)
        age = None if self._derivatives is None else t - self._derivatives[1]
        scheduled, saturated, reason = self._schedule(age, airspeed, density, alpha)
        self._gains, self._blend, mode = step_gains(
            self._gains, self._blend, None if scheduled is None else scheduled.as_array(),
            cfg.fallback.as_array(), cfg.gain_rate_limit.as_array(), dt, cfg.blend_time)
        self.status = LateralStatus(mode, reason, LateralGains.of(self._gains), scheduled,
                                    self._blend, age, saturated)
        k_p, k_r = self._gains
        limit = cfg.max_increment
        return {'aileron': float(np.clip(k_p * p, -limit, limit)),
                'rudder': float(np.clip(k_r * (r - self._r_ref), -limit, limit))}

    def _schedule(self, age: Optional[float], airspeed: float, density: float, alpha: float
                  ) -> tuple[Optional[LateralGains], bool, str]:
        """Designed gains (limited) and whether limited; None and the reason when none."""
        cfg = self.config
        if self._derivatives is None or age is None:
            return None, False, 'no derivatives yet'
        array, _, valid, why, std = self._derivatives
        if not valid or array is None:
            return None, False, f'derivatives invalid: {why}'
        if age > cfg.stale_timeout:
            return None, False, f'derivatives stale: {age:.3f} s old'
        if age < -cfg.stale_timeout:
            return None, False, f'derivatives stamped {-age:.3f} s after the command'
        uncertain = uncertain_derivatives(array, std, cfg.max_relative_std, REQUIRED)
        if uncertain:
            return None, False, f'derivatives uncertain: {uncertain}'
        try:
            model = LateralModel.from_derivatives(array, airspeed=airspeed, density=density,
                                                  vehicle=self.vehicle, alpha=alpha)
            design = place_lateral(lateral_loop(model, cfg.actuator, cfg.yaw_washout), model,
                                   cfg.roll_time_constant, cfg.dutch_roll_damping)
        except ValueError as exc:
            return None, False, f'derivatives unusable: {exc}'
        except DesignError as exc:
            return None, False, f'no design: {exc}'
        limit = cfg.gain_limit.as_array()
        raw = design.gains.as_array()
        limited = np.clip(raw, -limit, limit)
        return LateralGains.of(limited), bool(np.any(limited != raw)), ''
