"""Excitation library: control-increment histories relative to trim, and their concatenation.

A :class:`Manoeuvre` gives increments for (elevator, aileron, rudder, throttle) (rad, rad, rad,
throttle fraction) as a function of time since its start; a :class:`Schedule` flies several back
to back. Steps are smoothed with raised-cosine edges of a given ``transition`` time (as a pilot or
autopilot input is), so control positions stay smooth enough for numerical differentiation.

Manoeuvres (``NAME`` in :data:`MANOEUVRES`; parameters in :func:`parse_manoeuvre` syntax
``NAME:key=value,key=value``, tuples joined with ``+``):

- ``trim``: hold trim (``duration``).
- ``doublet``: +A for ``pulse`` s, -A for ``pulse`` s (``axis``, ``amplitude``).
- ``3211``: +A, -A, +A, -A for 3, 2, 1, 1 ``unit`` s.
- ``multisine``: orthogonal multisines, one harmonic set per axis (``axes``), phase-optimised.
- ``sweep``: logarithmic frequency sweep from ``f_start`` to ``f_end`` Hz.
- ``throttle_steps``: throttle held at each of ``levels`` × ``amplitude`` for ``dwell`` s.
- ``stall``: slow pull to beyond the stall at reduced power, then a push-and-power recovery.
- ``sideslip``: steady-heading sideslips, rudder held at +A then -A with cross-controlled aileron.
- ``bank_to_bank``: aileron pulses rolling to one bank, holding, rolling through to the other
  and back to wings level.

Randomness (the multisine's phase-search starts) comes from the generator passed in, so a
schedule is reproducible from its seed.
"""

from dataclasses import dataclass
import inspect
import math
from typing import Any, Callable, Sequence

import numpy as np

from aero_sysid.errors import ConfigError
from aero_sysid.sim.actuators import CONTROL_NAMES

DEFAULT_AMPLITUDE = {'elevator': math.radians(2.0), 'aileron': math.radians(3.0),
                     'rudder': math.radians(3.0), 'throttle': 0.1}


@dataclass(frozen=True)
class Manoeuvre:
    """Control increments over ``[0, duration]`` s: ``increments(t)`` maps (N,) s to (N, 4)."""

    name: str
    duration: float
    increments: Callable[[np.ndarray], np.ndarray]


def smooth_step(t: np.ndarray, width: float) -> np.ndarray:
    """0 before 0, 1 after ``width`` s, a raised-cosine (C1) rise in between."""
    if width <= 0.0:
        return (t >= 0.0).astype(float)
    s = np.clip(t / width, 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * s))


def _levels(t: np.ndarray, edges: Sequence[float], levels: Sequence[float],
            widths: 'float | Sequence[float]') -> np.ndarray:
    """Piecewise-constant ``levels`` switched on at ``edges`` (s) with smoothed transitions."""
    width_each = np.broadcast_to(np.asarray(widths, dtype=float), (len(edges),)).tolist()
    out = np.zeros_like(t, dtype=float)
    previous = 0.0
    for edge, level, width in zip(edges, levels, width_each):
        out += (level - previous) * smooth_step(t - edge, width)
        previous = level
    return out


def _axis(axis: str) -> int:
    if axis not in CONTROL_NAMES:
        raise ConfigError(f'axis {axis!r} unknown (choose from {", ".join(CONTROL_NAMES)})')
    return CONTROL_NAMES.index(axis)


def _amplitude(axis: str, amplitude: 'float | None') -> float:
    return DEFAULT_AMPLITUDE[CONTROL_NAMES[_axis(axis)]] if amplitude is None else float(amplitude)


def _on_axis(axis: int, signal: Callable[[np.ndarray], np.ndarray]
             ) -> Callable[[np.ndarray], np.ndarray]:
    def increments(t: np.ndarray) -> np.ndarray:
        out = np.zeros((np.size(t), len(CONTROL_NAMES)))
        out[:, axis] = signal(np.asarray(t, dtype=float))
        return out
    return increments


def hold(duration: float = 2.0) -> Manoeuvre:
    """Hold trim for ``duration`` s."""
    return Manoeuvre('trim', float(duration), lambda t: np.zeros((np.size(t), len(CONTROL_NAMES))))


def doublet(axis: str = 'elevator', amplitude: 'float | None' = None, pulse: float = 0.4,
            delay: float = 0.5, settle: float = 4.0, transition: float = 0.1) -> Manoeuvre:
    """+A then -A, each for ``pulse`` s, after ``delay`` s; then ``settle`` s at trim."""
    a = _amplitude(axis, amplitude)
    edges = [delay, delay + pulse, delay + 2.0 * pulse]
    return Manoeuvre('doublet', delay + 2.0 * pulse + settle,
                     _on_axis(_axis(axis), lambda t: _levels(t, edges, [a, -a, 0.0], transition)))


def three_two_one_one(axis: str = 'elevator', amplitude: 'float | None' = None, unit: float = 0.3,
                      delay: float = 0.5, settle: float = 4.0,
                      transition: float = 0.1) -> Manoeuvre:
    """The 3-2-1-1: +A, -A, +A, -A lasting 3, 2, 1 and 1 ``unit`` s, then ``settle`` s."""
    a = _amplitude(axis, amplitude)
    edges = [delay + unit * k for k in (0, 3, 5, 6, 7)]
    return Manoeuvre('3211', delay + 7.0 * unit + settle,
                     _on_axis(_axis(axis), lambda t: _levels(t, edges, [a, -a, a, -a, 0.0],
                                                             transition)))


def throttle_steps(amplitude: 'float | None' = None, dwell: float = 5.0,
                   levels: Sequence[float] = (1.0, -1.0, 0.0),
                   transition: float = 0.3) -> Manoeuvre:
    """Throttle increments ``levels`` × ``amplitude``, each held ``dwell`` s (end on 0: retrim)."""
    a = _amplitude('throttle', amplitude)
    lv = [a * float(v) for v in np.atleast_1d(levels)]
    edges = [dwell * k for k in range(len(lv))]
    return Manoeuvre('throttle_steps', dwell * len(lv),
                     _on_axis(_axis('throttle'), lambda t: _levels(t, edges, lv, transition)))


def sweep(axis: str = 'elevator', amplitude: 'float | None' = None, duration: float = 12.0,
          f_start: float = 0.2, f_end: float = 3.0, fade: float = 0.5) -> Manoeuvre:
    """Logarithmic frequency sweep f_start → f_end (Hz) over ``duration`` s, faded in and out."""
    if not 0.0 < f_start < f_end:
        raise ConfigError(f'sweep: need 0 < f_start < f_end, got {f_start}, {f_end}')
    a = _amplitude(axis, amplitude)
    rate = math.log(f_end / f_start) / duration

    def signal(t: np.ndarray) -> np.ndarray:
        phase = 2.0 * math.pi * f_start * np.expm1(rate * t) / rate
        return a * np.sin(phase) * _fade(t, duration, fade)
    return Manoeuvre('sweep', float(duration), _on_axis(_axis(axis), signal))


def _fade(t: np.ndarray, duration: float, fade: float) -> np.ndarray:
    return smooth_step(t, fade) * smooth_step(duration - t, fade)


def relative_peak_factor(x: np.ndarray) -> float:
    """(max - min) / (2√2 rms): 1 for a single sinusoid, lower is better for excitation."""
    return float((x.max() - x.min()) / (2.0 * math.sqrt(2.0) * math.sqrt(np.mean(x ** 2))))


def _optimise_phases(harmonics: np.ndarray, n_samples: int, start: np.ndarray,
                     iterations: int) -> tuple[np.ndarray, float]:
    """Lower the peak factor of Σ cos(2πkt/T + φ_k) by clipping and re-projecting the phases."""
    grid = np.arange(n_samples) / n_samples
    basis = 2.0 * np.pi * np.outer(grid, harmonics)
    phases, best, best_rpf = start, start, np.inf
    for _ in range(iterations):
        x = np.cos(basis + phases).sum(axis=1)
        rpf = relative_peak_factor(x)
        if rpf < best_rpf:
            best, best_rpf = phases, rpf
        limit = 0.85 * np.abs(x).max()
        spectrum = np.fft.rfft(np.clip(x, -limit, limit))
        phases = np.angle(spectrum[harmonics])
    return best, best_rpf


def multisine(axes: 'str | Sequence[str]' = ('elevator', 'throttle'),
              amplitude: 'float | Sequence[float] | None' = None, duration: float = 10.0,
              f_min: float = 0.2, f_max: float = 2.0, fade: float = 0.5, starts: int = 4,
              iterations: int = 60, *, rng: np.random.Generator) -> Manoeuvre:
    """Orthogonal phase-optimised multisines (Morelli), one per axis, peaking at its amplitude.

    Harmonics of 1/duration in [f_min, f_max] Hz are dealt round-robin to the axes, so the inputs
    are mutually orthogonal over the period. Phases start from Schroeder's (and ``starts - 1``
    random sets from ``rng``) and are refined to a low relative peak factor by iterative clipping.
    """
    axes = (axes,) if isinstance(axes, str) else tuple(axes)
    idx = [_axis(a) for a in axes]
    amps = ([_amplitude(a, None) for a in axes] if amplitude is None
            else list(np.broadcast_to(np.asarray(amplitude, dtype=float), (len(axes),))))
    k_all = np.arange(max(1, math.ceil(f_min * duration)), math.floor(f_max * duration) + 1)
    if len(k_all) < len(axes):
        raise ConfigError(f'multisine: [{f_min}, {f_max}] Hz over {duration} s has too few '
                          f'harmonics for {len(axes)} axes')
    n_samples = 16 * int(k_all[-1]) + 64
    sets = []
    for j in range(len(axes)):
        k = k_all[j::len(axes)]
        m = np.arange(1, len(k) + 1)
        candidates = [-np.pi * m * (m - 1) / len(k)]
        candidates += [rng.uniform(-np.pi, np.pi, len(k)) for _ in range(starts - 1)]
        results = [_optimise_phases(k, n_samples, c, iterations) for c in candidates]
        phases = min(results, key=lambda r: r[1])[0]
        grid = np.arange(n_samples) / n_samples
        peak = np.abs(np.cos(2.0 * np.pi * np.outer(grid, k) + phases).sum(axis=1)).max()
        sets.append((k, phases, amps[j] / peak))

    def increments(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, len(CONTROL_NAMES)))
        window = _fade(t, duration, fade)
        for col, (k, phases, scale) in zip(idx, sets):
            arg = 2.0 * np.pi * np.outer(t / duration, k) + phases
            out[:, col] += scale * window * np.cos(arg).sum(axis=1)
        return out
    return Manoeuvre('multisine', float(duration), increments)


def stall(approach: float = 12.0, hold: float = 1.5, recovery: float = 8.0,
          pull: float = -0.24, power: float = -0.35, release: float = -0.03,
          recovery_power: float = 0.45) -> Manoeuvre:
    """Slow stall approach and recovery.

    Over ``approach`` s the elevator increment ramps (smoothly) to ``pull`` rad (negative: nose
    up) while the throttle drops by ``power``; both are held ``hold`` s. The recovery releases
    the elevator to ``release`` rad within 0.5 s with ``recovery_power`` extra throttle, then
    eases both back to trim over the rest of ``recovery`` s.
    """
    t_rec = approach + hold
    duration = t_rec + recovery
    ease = recovery - 3.0

    def increments(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, len(CONTROL_NAMES)))
        out[:, 0] = _levels(t, [0.0, t_rec, t_rec + 1.0], [pull, release, 0.0],
                            [approach, 0.5, ease])
        out[:, 3] = _levels(t, [0.0, t_rec, t_rec + 1.0], [power, recovery_power, 0.0],
                            [2.0, 0.5, ease])
        return out
    return Manoeuvre('stall', float(duration), increments)


def sideslip(amplitude: 'float | None' = None, aileron_ratio: float = -0.45, ramp: float = 1.0,
             hold: float = 3.0, settle: float = 2.0) -> Manoeuvre:
    """Steady sideslips: rudder +A, then -A, each held ``hold`` s after a ``ramp`` s, then 0.

    The aileron is cross-controlled at ``aileron_ratio`` × the rudder: -0.45 is the RPV's
    wings-level steady sideslip (Cl = Cn = 0 at p̂ = r̂ = 0 with its Cl_β, Cn_β, Cl_δa, Cn_δa,
    Cl_δr, Cn_δr: β ≈ 0.91 δr).
    """
    a = _amplitude('rudder', amplitude)
    edges = [0.0, ramp + hold, 3.0 * ramp + 2.0 * hold]
    widths = [ramp, 2.0 * ramp, ramp]

    def increments(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, len(CONTROL_NAMES)))
        rudder = _levels(t, edges, [a, -a, 0.0], widths)
        out[:, _axis('rudder')] = rudder
        out[:, _axis('aileron')] = aileron_ratio * rudder
        return out
    return Manoeuvre('sideslip', 4.0 * ramp + 2.0 * hold + settle, increments)


def bank_to_bank(amplitude: 'float | None' = None, roll: float = 2.0, hold: float = 2.0,
                 settle: float = 2.0, transition: float = 0.2) -> Manoeuvre:
    """Bank-to-bank roll on the aileron, to the right bank, through to the left and back level.

    -A (rolls right) for ``roll`` s, ``hold`` s at neutral, +A for 2 ``roll`` s, ``hold`` s,
    -A for ``roll`` s, then ``settle`` s at neutral.

    The bank reached is about the steady roll rate -(Cl_δa / Cl_p)·A·2V/b times ``roll``
    (the RPV at 23 m/s: 0.06 rad for 2 s gives about 28 deg).
    """
    a = _amplitude('aileron', amplitude)
    edges = np.cumsum([0.0, roll, hold, 2.0 * roll, hold, roll]).tolist()
    levels = [-a, 0.0, a, 0.0, -a, 0.0]
    return Manoeuvre('bank_to_bank', edges[-1] + settle,
                     _on_axis(_axis('aileron'), lambda t: _levels(t, edges, levels, transition)))


MANOEUVRES: dict[str, Callable[..., Manoeuvre]] = {
    'trim': hold, 'doublet': doublet, '3211': three_two_one_one, 'multisine': multisine,
    'sweep': sweep, 'throttle_steps': throttle_steps, 'stall': stall, 'sideslip': sideslip,
    'bank_to_bank': bank_to_bank,
}


def _value(text: str) -> Any:
    if '+' in text and not text.startswith('+'):
        return tuple(_value(part) for part in text.split('+'))
    try:
        return float(text)
    except ValueError:
        return text


def parse_manoeuvre(spec: str, rng: np.random.Generator) -> Manoeuvre:
    """Build a manoeuvre from ``NAME`` or ``NAME:key=value,...`` (e.g. ``doublet:amplitude=0.05``).

    Raises ConfigError naming the manoeuvre and the bad parameter.
    """
    name, _, params = spec.partition(':')
    if name not in MANOEUVRES:
        raise ConfigError(f'manoeuvre {name!r} unknown (choose from {", ".join(MANOEUVRES)})')
    builder = MANOEUVRES[name]
    accepted = inspect.signature(builder).parameters
    kwargs: dict[str, Any] = {}
    for item in filter(None, params.split(',')):
        key, eq, text = item.partition('=')
        if not eq or key not in accepted or key == 'rng':
            raise ConfigError(f'manoeuvre {name}: bad parameter {item!r} (accepted: '
                              f'{", ".join(k for k in accepted if k != "rng")})')
        kwargs[key] = _value(text)
    if 'rng' in accepted:
        kwargs['rng'] = rng
    try:
        return builder(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f'manoeuvre {spec!r}: {exc}') from None


@dataclass(frozen=True)
class Schedule:
    """Manoeuvres flown back to back; increments are zero after the last one."""

    manoeuvres: tuple[Manoeuvre, ...]

    @property
    def starts(self) -> np.ndarray:
        """Start time (s) of each manoeuvre."""
        return np.concatenate([[0.0], np.cumsum([m.duration for m in self.manoeuvres])[:-1]])

    @property
    def duration(self) -> float:
        """Total duration (s)."""
        return float(sum(m.duration for m in self.manoeuvres))

    def increments(self, t: np.ndarray) -> np.ndarray:
        """Control increments (N, 4) at flight times ``t`` (N,) s."""
        t = np.asarray(t, dtype=float)
        out = np.zeros((t.size, len(CONTROL_NAMES)))
        for start, m in zip(self.starts, self.manoeuvres):
            inside = (t >= start) & (t < start + m.duration)
            if np.any(inside):
                out[inside] = m.increments(t[inside] - start)
        return out
