"""Coefficient samples: model inputs and measured coefficients at a common set of stamps.

The one data type that flows from the sampler (inverse kinematics) to training, the baselines
and the experiments.
"""

from dataclasses import dataclass, replace
from typing import Optional, Sequence

import numpy as np

from aero_sysid.messages.records import NS_PER_S
from aero_sysid.sampling.gusts import EXPOSURE_COLUMNS

DEFAULT_INPUTS = ('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle')
DEFAULT_COEFFICIENTS = ('CL', 'CD', 'Cm')
ALL_COEFFICIENTS = ('CL', 'CD', 'Cm', 'CY', 'Cl', 'Cn')
KINEMATIC_INPUTS = ('alpha', 'beta', 'q_hat', 'p_hat', 'r_hat', 'alpha_dot_hat', 'airspeed')
CONTROL_INPUTS = ('elevator', 'aileron', 'rudder', 'throttle')
# The rotational gusts of the measured wind (aero_sysid/sampling/gusts.py): inputs the sampler
# computes from air data and odometry, opt-in, beside the rates they correct.
GUST_OF = {'q_hat': 'q_gust_hat', 'r_hat': 'r_gust_hat'}     # body rate → its air rotation
GUST_INPUTS = tuple(GUST_OF.values())
MODEL_INPUTS = KINEMATIC_INPUTS + GUST_INPUTS + CONTROL_INPUTS   # every input the sampler knows
# The axis sets a model can be identified on: name → (inputs, coefficients). Longitudinal is the
# default above; lateral keeps alpha (Cl_r and Cn_p grow with lift); full is all six degrees of
# freedom over every rate and control (alpha_dot_hat stays an opt-in input, as it is in the
# longitudinal set).
AXES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    'longitudinal': (DEFAULT_INPUTS, DEFAULT_COEFFICIENTS),
    'lateral': (('alpha', 'beta', 'p_hat', 'r_hat', 'airspeed', 'aileron', 'rudder'),
                ('CY', 'Cl', 'Cn')),
    'full': (('alpha', 'beta', 'p_hat', 'q_hat', 'r_hat', 'airspeed') + CONTROL_INPUTS,
             ALL_COEFFICIENTS),
}
# Sample flags (bits): what was measured rather than taken from the vehicle file or assumed.
FLAG_AIR_VELOCITY = 1   # air data from the air_velocity topic (else odometry: calm air)
FLAG_THRUST = 2         # thrust subtracted (else the coefficients include propulsion)
FLAG_MASS = 4           # mass (and scaled inertia) from the mass topic
FLAG_AIR_DATA = 8       # density from static pressure and temperature (else file or ISA)
FLAG_NAMES = {'air_velocity': FLAG_AIR_VELOCITY, 'thrust': FLAG_THRUST, 'mass': FLAG_MASS,
              'air_data': FLAG_AIR_DATA}


@dataclass(frozen=True)
class SampleSet:
    """N samples of model inputs and coefficients.

    ``stamps``: (N,) s; ``inputs``: (N, n_in) in the units of each input name (rad, m/s, ...);
    ``coefficients``: (N, n_out), non-dimensional; ``weights``: (N,) >= 0 or None (uniform);
    ``flags``: (N,) int bit sets of :data:`FLAG_NAMES`, or None (not recorded);
    ``input_noise``: (n_in,) each input's noise variance at a sample (units²) where it was
    measured before the inputs were filtered (:func:`~aero_sysid.sampling.sampler.smooth_samples`),
    or None: :meth:`noise_variance` measures it from the inputs; ``roll_gust``: (N, 4) the
    per-sample roll-gust exposure (:func:`~aero_sysid.sampling.gusts.roll_gust_exposure`; its
    wind NaN where no air velocity measured it) where the sampler was asked for it (offline,
    p̂ an input), else None; ``noise_growth``: (n_in,) each input's
    :func:`measured_noise_growth`, measured with ``input_noise`` before the filtering, or None:
    :meth:`input_noise_growth` measures it from the inputs.
    """

    stamps: np.ndarray
    inputs: np.ndarray
    coefficients: np.ndarray
    input_names: tuple[str, ...]
    coefficient_names: tuple[str, ...]
    weights: Optional[np.ndarray] = None
    flags: Optional[np.ndarray] = None
    input_noise: Optional[np.ndarray] = None
    roll_gust: Optional[np.ndarray] = None
    noise_growth: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        n = np.shape(self.stamps)[0] if np.ndim(self.stamps) == 1 else -1
        if n < 0:
            raise ValueError('stamps must be 1-D')
        if np.shape(self.inputs) != (n, len(self.input_names)):
            raise ValueError(f'inputs shape {np.shape(self.inputs)} != '
                             f'({n}, {len(self.input_names)})')
        if np.shape(self.coefficients) != (n, len(self.coefficient_names)):
            raise ValueError(f'coefficients shape {np.shape(self.coefficients)} != '
                             f'({n}, {len(self.coefficient_names)})')
        if self.weights is not None and np.shape(self.weights) != (n,):
            raise ValueError(f'weights shape {np.shape(self.weights)} != ({n},)')
        if self.flags is not None and np.shape(self.flags) != (n,):
            raise ValueError(f'flags shape {np.shape(self.flags)} != ({n},)')
        if self.input_noise is not None and np.shape(self.input_noise) != (len(self.input_names),):
            raise ValueError(f'input_noise shape {np.shape(self.input_noise)} != '
                             f'({len(self.input_names)},)')
        n_in = len(self.input_names)
        if self.noise_growth is not None and np.shape(self.noise_growth) != (n_in,):
            raise ValueError(f'noise_growth shape {np.shape(self.noise_growth)} != ({n_in},)')
        if self.roll_gust is not None and np.shape(self.roll_gust) != (n, len(EXPOSURE_COLUMNS)):
            raise ValueError(f'roll_gust shape {np.shape(self.roll_gust)} != '
                             f'({n}, {len(EXPOSURE_COLUMNS)})')

    def __len__(self) -> int:
        return int(np.shape(self.stamps)[0])

    def input(self, name: str) -> np.ndarray:
        """One input column (N,) by name."""
        return self.inputs[:, self.input_names.index(name)]

    def coefficient(self, name: str) -> np.ndarray:
        """One coefficient column (N,) by name."""
        return self.coefficients[:, self.coefficient_names.index(name)]

    def select(self, inputs: Optional[Sequence[str]] = None,
               coefficients: Optional[Sequence[str]] = None) -> 'SampleSet':
        """The same samples restricted to (and ordered by) the named inputs and coefficients."""
        ins = tuple(inputs) if inputs is not None else self.input_names
        outs = tuple(coefficients) if coefficients is not None else self.coefficient_names
        missing = [n for n in ins if n not in self.input_names]
        missing += [n for n in outs if n not in self.coefficient_names]
        if missing:
            raise KeyError('not in this sample set: ' + ', '.join(missing))
        in_idx = [self.input_names.index(n) for n in ins]
        out_idx = [self.coefficient_names.index(n) for n in outs]
        return replace(self, inputs=self.inputs[:, in_idx],
                       coefficients=self.coefficients[:, out_idx],
                       input_names=ins, coefficient_names=outs,
                       input_noise=None if self.input_noise is None
                       else self.input_noise[in_idx],
                       noise_growth=None if self.noise_growth is None
                       else self.noise_growth[in_idx])

    def noise_variance(self) -> np.ndarray:
        """Each input's noise variance (n_in,) in its units squared.

        :attr:`input_noise` where set; otherwise measured from the (time-ordered) inputs by
        :func:`measured_noise_variance`, which sees only noise that is white at the sample rate.
        """
        if self.input_noise is not None:
            return np.asarray(self.input_noise, dtype=float)
        return measured_noise_variance(self.inputs)

    def input_noise_growth(self) -> np.ndarray:
        """Each input's :func:`measured_noise_growth` (n_in,): stored, or from the inputs."""
        if self.noise_growth is not None:
            return np.asarray(self.noise_growth, dtype=float)
        return measured_noise_growth(self.inputs)

    def input_spread(self) -> np.ndarray:
        """X̃ᵀX̃/N (n_in, n_in) of the centred inputs, in their units' products."""
        centred = self.inputs - self.inputs.mean(axis=0)
        return centred.T @ centred / len(self)

    def finite(self) -> 'SampleSet':
        """The samples whose inputs and coefficients are all finite."""
        return self.subset(np.isfinite(self.inputs).all(axis=1)
                           & np.isfinite(self.coefficients).all(axis=1))

    def subset(self, index: np.ndarray) -> 'SampleSet':
        """The samples at a boolean mask or integer index array."""
        return replace(self, stamps=self.stamps[index], inputs=self.inputs[index],
                       coefficients=self.coefficients[index],
                       weights=None if self.weights is None else self.weights[index],
                       flags=None if self.flags is None else self.flags[index],
                       roll_gust=None if self.roll_gust is None else self.roll_gust[index])

    @staticmethod
    def concatenate(sets: Sequence['SampleSet']) -> 'SampleSet':
        """Join sample sets with identical names, in the order given."""
        if not sets:
            raise ValueError('nothing to concatenate')
        first = sets[0]
        for s in sets[1:]:
            names = (s.input_names, s.coefficient_names)
            if names != (first.input_names, first.coefficient_names):
                raise ValueError('sample sets have different input or coefficient names')
        weights = None
        if any(s.weights is not None for s in sets):
            weights = np.concatenate(
                [np.ones(len(s)) if s.weights is None else s.weights for s in sets])
        flags = None
        if all(s.flags is not None for s in sets):
            flags = np.concatenate([s.flags for s in sets])
        roll_gust = None
        if any(s.roll_gust is not None for s in sets):     # NaN (not measured) for the others
            roll_gust = np.concatenate([np.full((len(s), len(EXPOSURE_COLUMNS)), np.nan)
                                        if s.roll_gust is None
                                        else s.roll_gust for s in sets])
        noise = None
        if any(s.input_noise is not None for s in sets):   # the sets' sample-weighted mean
            sizes = np.array([len(s) for s in sets], dtype=float)
            noise = (sizes @ np.stack([s.noise_variance() for s in sets])) / max(sizes.sum(), 1.0)
        growth = None
        if any(s.noise_growth is not None for s in sets):  # the largest: the least white set
            growth = np.max([s.input_noise_growth() for s in sets], axis=0)
        return SampleSet(np.concatenate([s.stamps for s in sets]),
                         np.concatenate([s.inputs for s in sets]),
                         np.concatenate([s.coefficients for s in sets]),
                         first.input_names, first.coefficient_names, weights, flags, noise,
                         roll_gust, growth)


# Lag (samples) of the differences that measure input noise: the sampler's interpolation
# correlates the noise of neighbouring samples (autocorrelation about 0.7 at lag 1 and 0.2 at
# lag 2 on the shipped noisy flights), so lag-1 differences see a tenth of it; at lag 2 the
# estimate is 70-80 % of the true noise variance of alpha, airspeed, elevator and throttle.
NOISE_LAG = 2


def measured_noise_variance(inputs: np.ndarray, lag: int = NOISE_LAG) -> np.ndarray:
    """Noise variance (n_in,) of time-ordered inputs (N, n_in), in the inputs' units squared.

    From the lag-``lag`` second differences x(t + 2L) − 2 x(t + L) + x(t), whose variance is
    6 σ² for white noise while a smooth signal contributes little; taken robustly (1.4826 ×
    median absolute deviation) so steps, manoeuvre edges and joins between flights do not count.
    """
    x = np.asarray(inputs, dtype=float)
    return _noise_of(_second_differences(x, lag), x.shape[1])


def measured_noise_growth(inputs: np.ndarray, lag: int = NOISE_LAG) -> np.ndarray:
    """How much the noise measurement grows with the lag (n_in,): v(2L) / v(L), dimensionless.

    v(L) is :func:`measured_noise_variance` at lag L. White noise gives 1 at every lag beyond
    the sampler's interpolation; a signal rough at the sample rate (turbulence moves α, β and V
    faster than any manoeuvre) adds a part that grows about linearly with the lag, a smooth
    one (manoeuvres, the excitation) with its cube. So a ratio near 1 says that v(L) is noise;
    well above it, that v(L) also holds signal and overstates the noise (at most by
    (r − 1) / (2 − r) of the noise for a ratio r below 2, when the signal's part grows
    linearly). 1 where neither lag sees anything, inf where only the longer does.
    """
    x = np.asarray(inputs, dtype=float)
    short = measured_noise_variance(x, lag)
    long = measured_noise_variance(x, 2 * lag)
    with np.errstate(divide='ignore', invalid='ignore'):
        return np.where(short > 0.0, long / np.where(short > 0.0, short, 1.0),
                        np.where(long > 0.0, np.inf, 1.0))


def _second_differences(x: np.ndarray, lag: int) -> np.ndarray:
    """x(t + 2L) − 2 x(t + L) + x(t), (N − 2L, n) (empty when N <= 2L)."""
    if len(x) <= 2 * lag:
        return np.zeros((0, x.shape[1]))
    return x[2 * lag:] - 2.0 * x[lag:-lag] + x[:-2 * lag]


def _noise_of(d2: np.ndarray, n: int) -> np.ndarray:
    """White-noise variance (n,) behind second differences d2: (1.4826 MAD)² / 6; 0 if none."""
    if not len(d2):
        return np.zeros(n)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    return (1.4826 * mad) ** 2 / 6.0


class NoiseMeter:
    """:func:`measured_noise_variance` of a stream of time-ordered batches of inputs.

    The batches are joined as one series (a batch's first differences reach back into the
    previous one), and the variance is measured over the last ``capacity`` second differences:
    what an on-line trainer needs, whose buffer is thinned and so no longer a time series.
    """

    def __init__(self, n_inputs: int, capacity: int = 20000, lag: int = NOISE_LAG) -> None:
        self._lag, self._capacity = int(lag), int(capacity)
        self._tail = np.zeros((0, n_inputs))
        self._d2 = np.zeros((0, n_inputs))

    def add(self, inputs: np.ndarray) -> None:
        """Append the inputs (N, n_inputs) that follow the previous batch in time."""
        x = np.concatenate([self._tail, np.asarray(inputs, dtype=float)])
        self._d2 = np.concatenate([self._d2, _second_differences(x, self._lag)])[-self._capacity:]
        self._tail = x[-2 * self._lag:]

    def variance(self) -> np.ndarray:
        """Noise variance (n_inputs,) of the stream so far (zeros before 2 lag + 1 inputs)."""
        return _noise_of(self._d2, self._tail.shape[1])


@dataclass(frozen=True)
class Sample:
    """One sample at the IMU ``stamp`` (s): inputs (n_in,) and coefficients (n_out,) or None.

    ``stamp_ns``: the same stamp exactly, in integer ns (default: ``stamp`` rounded to ns);
    ``flags``: what was measured (bits of :data:`FLAG_NAMES`); ``roll_gust``: (4,) the
    sample's roll-gust exposure (:func:`~aero_sysid.sampling.gusts.roll_gust_exposure`) or None.
    """

    stamp: float
    inputs: np.ndarray
    coefficients: Optional[np.ndarray]
    stamp_ns: int = -1
    flags: int = 0
    roll_gust: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        if self.stamp_ns < 0:
            object.__setattr__(self, 'stamp_ns', int(round(self.stamp * NS_PER_S)))
