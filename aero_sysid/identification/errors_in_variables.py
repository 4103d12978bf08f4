"""Errors in variables: the slopes least squares would have without the inputs' noise.

Noise on the measured inputs attenuates least squares' slopes: with centred regressors X̃ =
X + U (U the noise), input-noise covariance Σ_n = UᵀU/N (diagonal) and S = X̃ᵀX̃/N, least
squares β̂ = S⁻¹ X̃ᵀy/N tends to S⁻¹ (S − Σ_n) β for the true slopes β. The corrected
least-squares estimator (Fuller, *Measurement Error Models*, 1987: the moments with the noise
covariance taken out) inverts that: β = (S − Σ_n)⁻¹ S β̂. Its shift β − β̂ is what
:func:`input_noise_correction` gives, for every coefficient at once; the uncertainty model
carries the first-order bias −S⁻¹ Σ_n β̂ as a σ instead where the correction is not asked for
(:mod:`~aero_sysid.identification.uncertainty`).

The correction is only as good as Σ_n. The samples measure it from lag-2 second differences
(:meth:`~aero_sysid.sampling.samples.SampleSet.noise_variance`), which count as noise any part
of the signal that is rough at the sample rate: in moderate turbulence the gusts' own α, β and V
(measured on the JSBSim development aircraft: 2.5–13 times the same sensors' calm-air value). So
only the inputs whose measurement does not grow with the lag (:data:`WHITE_GROWTH`,
:func:`~aero_sysid.sampling.samples.measured_noise_growth`) are corrected; the others keep
their bias in the σ. Where the noise takes most of a direction of the inputs
(:data:`MIN_CONDITION`), (S − Σ_n)⁻¹ amplifies Σ_n's own error: the inputs whose noise is the
largest share of their variance are then left to the σ too.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.sampling.samples import SampleSet

# An input's noise is measured (and corrected) where v(4) / v(2) is at most this. White noise
# gives 1 ± 0.05 on a 5000-sample flight; a signal part growing linearly with the lag that
# reaches this ratio is a quarter of v(2), which NOISE_SCALES allows. Measured on the JSBSim
# development aircraft: calm-air α, β, V 0.86-1.03, q̂ 0.97-1.22, r̂ 1.08-1.32, the controls
# 1.12-1.38 (the excitation's own fast part); in moderate turbulence α, β, V 1.62-1.97, the
# gust inputs 1.41-1.81, q̂ 0.96-6.1, the aileron 1.18-1.40.
WHITE_GROWTH = 1.25
# The factors on Σ_n whose corrections bound the correction's own error (half their range is its
# σ). Measured on the calm-air training flights of four development aircraft (pa28, c310, T37,
# J3Cub), the lag-2 measurement against the true noise of α, q̂, V, δe and δt: 0.72-1.13 (the
# elevator lowest), so the truth is 0.88-1.39 times it; and a measurement passed as white may
# overstate it by a quarter (WHITE_GROWTH): 0.8.
NOISE_SCALES = (0.8, 1.4)
# The corrected inputs' smallest eigenvalue of S^-1/2 (S − λΣ_n) S^-1/2, λ the larger noise
# scale, must be at least this: the noise at most half of any direction's variance. Measured
# at λ = 1 on the 100 s JSBSim training flights: calm air 0.62-0.99 (J3Cub's longitudinal
# inputs the lowest, 0.47 at λ = 1.4), A4's turbulent lateral inputs with its yaw damper 0.44;
# on a 40 s calm pa28 flight, V and δt (noise 51-57 % of their variance) -0.50.
MIN_CONDITION = 0.5


@dataclass(frozen=True, eq=False)
class InputNoiseCorrection:
    """The corrected-least-squares shift of every slope on one sample set.

    ``shift`` (n_out, n_in): corrected minus least-squares slope; ``range_std`` (n_out, n_in):
    half the range of shifts over :data:`NOISE_SCALES`, the correction's σ; ``white`` (n_in,)
    bool: the inputs whose noise measurement is white (:func:`white_inputs`); ``corrected``
    (n_in,) bool: those whose noise was taken out; ``centre`` (n_in,): the samples' mean inputs
    (a correction keeps the coefficients there); ``condition``: the smallest eigenvalue of
    S^-1/2 (S − Σ_n) S^-1/2 for the corrected inputs at the larger noise scale (1: none).
    """

    shift: np.ndarray
    range_std: np.ndarray
    white: np.ndarray
    corrected: np.ndarray
    centre: np.ndarray
    condition: float

    @property
    def correctable(self) -> bool:
        """Whether any input's noise was taken out."""
        return bool(self.corrected.any())


def white_inputs(samples: SampleSet) -> np.ndarray:
    """(n_in,) bool: the inputs whose measured noise does not grow with the lag."""
    return samples.input_noise_growth() <= WHITE_GROWTH


def _condition(root: np.ndarray, noise: np.ndarray) -> float:
    """Smallest eigenvalue of S^-1/2 (S − λ Σ_n) S^-1/2, λ the larger of NOISE_SCALES.

    ``root``: the Cholesky factor L of S; ``noise``: Σ_n's diagonal.
    """
    whitened = np.linalg.solve(root, np.linalg.solve(root, np.diag(noise)).T)  # L⁻¹ Σ_n L⁻ᵀ
    return 1.0 - max(NOISE_SCALES) * float(np.max(np.linalg.eigvalsh(whitened)))


def input_noise_correction(s: SampleSet, ols: OlsModel) -> InputNoiseCorrection:
    """The errors-in-variables correction of least squares ``ols`` on finite samples ``s``.

    The :func:`white_inputs` are corrected (the module docstring), but for those whose noise is
    the largest share of their own variance, left out one at a time until the rest are well
    posed (:data:`MIN_CONDITION`; a flight that barely moves the airspeed leaves V's slopes to
    the σ and still corrects α's). ``shift`` and ``range_std`` are zero where nothing is.
    """
    white = white_inputs(s)
    measured = s.noise_variance()
    spread = s.input_spread()
    share = measured / np.diag(spread)
    corrected = white & (measured > 0.0)
    root = np.linalg.cholesky(spread)
    condition = _condition(root, np.where(corrected, measured, 0.0))
    while corrected.any() and condition < MIN_CONDITION:
        corrected[np.argmax(np.where(corrected, share, -np.inf))] = False
        condition = _condition(root, np.where(corrected, measured, 0.0))
    centre = s.inputs.mean(axis=0)
    if not corrected.any():
        zero = np.zeros_like(ols.theta[:, 1:])
        return InputNoiseCorrection(zero, zero, white, corrected, centre, condition)
    noise = np.diag(np.where(corrected, measured, 0.0))
    slopes = ols.theta[:, 1:].T                                    # β̂ (n_in, n_out)

    def shift(scale: float) -> np.ndarray:     # corrected − least-squares slopes (n_out, n_in)
        return (np.linalg.solve(spread - scale * noise, spread @ slopes) - slopes).T

    low, high = NOISE_SCALES
    return InputNoiseCorrection(shift(1.0), 0.5 * np.abs(shift(high) - shift(low)), white,
                                corrected, centre, condition)


def uncorrected_bias(s: SampleSet, ols: OlsModel,
                     corrected: Optional[np.ndarray] = None) -> np.ndarray:
    """First-order errors-in-variables bias (n_out, n_in) of the slopes, −S⁻¹ Σ_n β̂.

    ``corrected`` (n_in,) bool: inputs whose noise a correction took out, left out of Σ_n.
    """
    noise = s.noise_variance()
    if corrected is not None:
        noise = np.where(corrected, 0.0, noise)
    return -np.linalg.solve(s.input_spread(), noise[:, None] * ols.theta[:, 1:].T).T


def why_uncorrected(correction: InputNoiseCorrection) -> str:
    """Why ``correction`` corrected nothing, one phrase."""
    if not correction.white.any():
        return ("no input's noise measurement is white (each grows with the lag: turbulence or "
                'fast manoeuvres), so the σ carries the bias')
    return ('the noise of every input with a white noise measurement is more than half the '
            'variance this flight gives it, so the σ carries the bias')
