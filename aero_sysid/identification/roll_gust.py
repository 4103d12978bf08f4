"""The bias the unmeasured roll gust puts on least squares' slopes, and its correction.

The damping acts on the rate relative to the air, and the gyro's p̂ includes the airframe's
response to the roll gust p̂_g, which no input measures (:mod:`~aero_sysid.sampling.gusts`).
Least squares then estimates β̂ = (I − γ Σ⁻¹ e_p e_pᵀ) β for every coefficient's slopes β
(Σ = X̃ᵀX̃/N, e_p the p̂ column, γ = cov(p̂, p̂_g) predicted from the measured vertical gust):
the p̂ slope shrinks by the attenuation f = γ (Σ⁻¹)_pp, and the slopes correlated with p̂ move
with it. By Sherman–Morrison the true slopes are β = β̂ + γ Σ⁻¹ e_p β̂_p / (1 − f).

γ depends on the true Cl_p̂, so f is solved from the estimate and Cl's residual
(:func:`solve`): the attenuations whose damping |β̂_p| / (1 − f) explains the estimate, with
the predicted roll gust's variance scaled by λ in :data:`ROLL_GUST_SCALES`, and whose gust
moment the regressors cannot take up fits in Cl's residual. The uncertainty model adds the
shift at the largest such f as one more standard deviation
(:mod:`~aero_sysid.identification.uncertainty`); ``fit --correct-roll-gust`` adds it to the
slopes instead (:attr:`RollGustBias.correctable`), keeping half the range the flight allows as
the σ. Samples without a measured wind (no ``air_velocity``) or in calm air give no bias.
"""

from dataclasses import dataclass
import math
from typing import Callable, Optional

import numpy as np

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.sampling.gusts import (
    roll_gust_covariance,
    roll_gust_variance,
    vertical_gust_variance,
)
from aero_sysid.sampling.samples import SampleSet

# The largest roll-gust attenuation f solved for: at f → 1 the gust hides the p̂ slope entirely
# (predicted 1.25 for JSBSim's c310, whose OLS Cl_p̂ is 99 % low), and the σ it leaves,
# f / (1 − f) = 9 times the estimate, marks the slope not identifiable; such a slope is not
# corrected.
MAX_ROLL_GUST_SHARE = 0.9
# How far the roll gust may be from its Dryden prediction (a factor λ on var(p̂_g)). Measured:
# σ_p predicted from the measured σ_w at 0.86-0.92 of JSBSim's, and the attenuation predicted
# with the true damping at 0.75-1.27 of JSBSim's on the four aircraft whose tables feel the
# roll gust (docs/results.md): a factor 2 either way holds that with margin. JSBSim's pa28,
# whose tables ignore the roll gust, would need λ below 0.06.
ROLL_GUST_SCALES = (0.5, 2.0)


@dataclass(frozen=True, eq=False)
class RollGustBias:
    """What the roll gust does to least squares' slopes on one sample set.

    ``shift`` (n_out, n_in): true minus estimated slope at the largest attenuation the flight
    allows, ``share``; ``shift_low``: the same at the smallest, ``share_low`` (all 0 where none
    is allowed); ``centre`` (n_in,): the samples' mean inputs (a correction keeps the
    coefficients there); ``vertical_gust_std``: σ_w (m/s) of the measured vertical wind.
    """

    shift: np.ndarray
    shift_low: np.ndarray
    share: float
    share_low: float
    centre: np.ndarray
    vertical_gust_std: float

    @property
    def correctable(self) -> bool:
        """Whether a correction is defined: some attenuation found, below the cap."""
        return 0.0 < self.share < MAX_ROLL_GUST_SHARE

    @property
    def range_std(self) -> np.ndarray:
        """Half the range of slopes the flight allows (n_out, n_in): the corrected slopes' σ."""
        return 0.5 * np.abs(self.shift - self.shift_low)

    def note(self) -> str:
        """One line on the attenuation ('' for none): see :func:`roll_gust_note`."""
        return roll_gust_note(self.share, self.vertical_gust_std)


def roll_gust_note(share: float, sigma_w: float, *, corrected: bool = False) -> str:
    """One line on a predicted roll-gust attenuation ``share`` of the p̂ slopes ('' for none).

    ``corrected``: the slopes were moved by the predicted shift (:func:`solve`).
    """
    if not share > 0.0:
        return ''
    if share >= MAX_ROLL_GUST_SHARE:
        hidden = (f"at least {share:.0%} of the p_hat slopes (the airframe's Cl/p_hat is more "
                  f'than {1 / (1 - share):.0f} times what this flight shows')
    else:
        hidden = (f"{share:.0%} of the p_hat slopes (the airframe's Cl/p_hat is about "
                  f'{1 / (1 - share):.2g} times what this flight shows')
    if corrected:
        outcome = 'the slopes are corrected for it, and the σ carries the range this flight allows'
    elif share < MAX_ROLL_GUST_SHARE:
        outcome = 'the σ carries the bias; fit --correct-roll-gust moves the slopes instead'
    else:
        outcome = 'the σ carries the bias'
    return (f'the measured vertical gust (σ_w {sigma_w:.2g} m/s) predicts a roll gust the gyro '
            f'cannot see, which hides {hidden}; {outcome})')


def _has_roll_gust(s: SampleSet) -> bool:
    """Whether ``s`` carries the roll-gust exposure, p̂ among its inputs and Cl among outputs."""
    return (s.roll_gust is not None and 'p_hat' in s.input_names
            and 'Cl' in s.coefficient_names)


def roll_gust_bias(samples: SampleSet) -> Optional[RollGustBias]:
    """The roll gust's bias of least squares on ``samples`` (rows with a non-finite value dropped).

    None where the samples carry no roll-gust exposure, p̂ or Cl (see the module docstring).

    Raises:
        ValueError: as :meth:`OlsModel.fit`.
    """
    if not _has_roll_gust(samples):           # no least-squares fit for nothing to say
        return None
    s = samples.finite()
    return solve(s, OlsModel.fit(s), s.input_spread())


def _runs(stamps: np.ndarray) -> np.ndarray:
    """(N,) run labels: a new run where the stamps step back or by more than a second (joins)."""
    step = np.diff(stamps)
    return np.concatenate([[0], np.cumsum((step <= 0.0) | (step > 1.0))])


def _edge(explains: Callable[[float], bool], inside: float, outside: float) -> float:
    """The attenuation between ``inside`` (explains) and ``outside`` (does not), by bisection."""
    while abs(outside - inside) > 1e-9:
        mid = 0.5 * (inside + outside)
        inside, outside = (mid, outside) if explains(mid) else (inside, mid)
    return inside


def solve(s: SampleSet, ols: OlsModel, spread: np.ndarray) -> Optional[RollGustBias]:
    """The roll gust's bias on samples ``s`` (finite rows) given least squares ``ols`` on them.

    ``spread``: X̃ᵀX̃/N. None where ``s`` carries no exposure, p̂ is not an input or Cl not a
    coefficient.

    The attenuation f and the true damping |β̂_p| / (1 − f) must explain the flight twice: f =
    λ γ (Σ⁻¹)_pp, with the predicted roll gust's variance scaled by λ (the Dryden prediction's
    own error, :data:`ROLL_GUST_SCALES`), and the gust's moment the regressors cannot take up,
    β_p² (λ var(p̂_g) − λ² γ² (Σ⁻¹)_pp), must fit in Cl's least-squares residual variance (with
    no label noise at all it is that residual). The largest f that does both is conservative
    where the labels are noisy and about the truth where the gust dominates the residual; the
    smallest bounds the correction from below. No such f (the roll rate does not move with the
    gust, or the residual has no room for its moment): the flight contradicts the prediction
    and the bias is 0.
    """
    if not _has_roll_gust(s):
        return None
    assert s.roll_gust is not None
    p, roll = s.input_names.index('p_hat'), s.coefficient_names.index('Cl')
    slopes = ols.theta[:, 1:]
    centre = s.inputs.mean(axis=0)
    u = np.linalg.solve(spread, np.eye(len(spread))[p])                  # Σ⁻¹ e_p
    u_p = float(u[p])
    var_w = vertical_gust_variance(s.roll_gust, _runs(s.stamps))
    none = np.zeros_like(slopes)
    if var_w <= 0.0:                          # no wind measured, or a constant one
        return RollGustBias(none, none, 0.0, 0.0, centre, 0.0)
    exposure = s.roll_gust[np.isfinite(s.roll_gust).all(axis=1)]   # measured rows, once
    estimate = abs(float(slopes[roll, p]))
    residual = float(ols.residual_std[roll]) ** 2
    var_g = roll_gust_variance(exposure, var_w)
    low, high = ROLL_GUST_SCALES

    def explains(share: float) -> bool:       # both conditions at attenuation ``share``
        damping = estimate / (1.0 - share)
        cov = roll_gust_covariance(exposure, damping, var_w) * u_p
        if not cov > 0.0:
            return False
        scale = share / cov
        unexplained = damping ** 2 * scale * (var_g - scale * cov ** 2 / u_p)
        return low <= scale <= high and unexplained <= residual

    # f from 0.001 to 0.999, evenly in log(1 − f): the true damping |β̂| / (1 − f) spans
    # three decades, and a gust that hides nearly all of it (JSBSim's c310: 0.99) is found.
    grid = 1.0 - np.geomspace(0.999, 0.001, 121)
    ok = np.flatnonzero([explains(f) for f in grid])
    if not len(ok):                           # the data contradict the predicted gust
        return RollGustBias(none, none, 0.0, 0.0, centre, math.sqrt(var_w))
    first, last = int(ok[0]), int(ok[-1])
    share = float(grid[last])
    if last < len(grid) - 1 and share < MAX_ROLL_GUST_SHARE:   # bisect to the edge above it
        share = _edge(explains, share, float(grid[last + 1]))
    share = min(share, MAX_ROLL_GUST_SHARE)
    share_low = float(grid[first])
    if first > 0:                                              # and to the edge below
        share_low = _edge(explains, share_low, float(grid[first - 1]))
    share_low = min(share_low, share)

    def shift(f: float) -> np.ndarray:        # true − estimated slopes at attenuation f
        return (f / u_p) * np.outer(slopes[:, p], u) / (1.0 - f)

    return RollGustBias(shift(share), shift(share_low), share, share_low, centre,
                        math.sqrt(var_w))
