"""A standard deviation for every coefficient and derivative the model estimates, per sample.

Its parts, added as variances:

- Ensemble spread: the variance over the K members of each coefficient and derivative at the
  sample (ddof 1; zero for one member). It measures how much the fit itself is undetermined
  where the members were free to disagree, and vanishes where they all equal OLS (the outputs
  the OLS guard handed back).
- Label noise (the Cramér–Rao floor): the model's residuals on its training samples, with their
  autocorrelation, mapped onto the parameters of the local linear model C = C_0 + Σ C_x x by
  the coloured-residual covariance of :class:`~aero_sysid.identification.baselines.OlsModel`
  (Morelli & Klein). For an output the guard handed to OLS this is exactly OLS's Cramér–Rao
  standard error; for a network output it is the same bound with the network's (smaller)
  residuals. A derivative's floor is its parameter's variance; a coefficient's is the
  prediction variance [1, x] Cov [1, x]ᵀ.
- Errors in variables (derivatives only): noise on the measured inputs biases every slope
  toward zero, by b = −(X̃ᵀX̃/N)⁻¹ Σ_n β for centred regressors X̃, input-noise covariance Σ_n
  (diagonal) and slopes β. Σ_n is the training samples' noise variance
  (:meth:`~aero_sysid.sampling.samples.SampleSet.noise_variance`: measured before the offline
  smoothing where there was one) and |b| is added as one more standard deviation. On the
  shipped noisy flights this bias, not the label noise, is most of the derivative error
  (Cm_q̂: predicted 0.40, measured 0.42).
- Model disagreement (derivatives only): where the network's flight-mean slope and the OLS
  slope on the same samples differ by more than :data:`Z_DISAGREE` Cramér–Rao standard errors
  and :data:`REL_DISAGREE` of the OLS slope (:func:`slope_disagreements`), their difference is
  added as one more standard deviation. Two fits of the same data that disagree that much say
  that the flight does not fix the slope on its own (inputs that move together let the MLP
  trade one slope for another), or that it is nonlinear (then OLS is the one that is wrong,
  and the σ is conservative). Measured on JSBSim's pa28 fitted on a calm-air card: network
  CL_α 0.28 against a truth of 5.9, σ 0.2 without this term, 2.9 with it (flagged).
- The roll gust (derivatives only): the damping acts on the rate relative to the air, and the
  gyro's p̂ includes the airframe's response to the roll gust p̂_g, which no input measures
  (:mod:`~aero_sysid.sampling.gusts`). Least squares then estimates β̂ = (I − γ Σ⁻¹ e_p e_pᵀ) β
  for every coefficient's slopes β (Σ = X̃ᵀX̃/N, e_p the p̂ column, γ = cov(p̂, p̂_g) predicted
  from the measured vertical gust): the p̂ slope shrinks by f = γ (Σ⁻¹)_pp and the slopes
  correlated with p̂ move with it. By Sherman–Morrison the bias is
  β̂ − β = −γ Σ⁻¹ e_p β̂_p / (1 − f); γ depends on the true Cl_p̂, so f is solved from β̂
  and Cl's residual, which must have room for the gust's moment (:func:`_roll_gust_bias`; at
  most :data:`MAX_ROLL_GUST_SHARE`, which leaves σ = 9 |β̂| on a p̂ slope the gust hides
  entirely), and |bias| is added as one more standard deviation.
  Samples without a measured wind (no ``air_velocity``) or in calm air give 0.

The noise model is computed once from the training samples (:func:`with_uncertainty`) and kept
in the model's metadata under :data:`METADATA_KEY`, so it travels in the checkpoint (inside the
config, beside the weights' digest). A model without it (an old checkpoint, an on-line model)
gets σ = NaN: no number is better than one that was not measured.
"""

from dataclasses import dataclass
import math
from typing import Any, Mapping, Optional

import numpy as np

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.forward_mode import (
    ForwardModeNetwork,
    merge_members,
    stack_members,
)
from aero_sysid.identification.model import AeroModel
from aero_sysid.sampling.gusts import (
    roll_gust_covariance,
    roll_gust_variance,
    vertical_gust_variance,
)
from aero_sysid.sampling.samples import SampleSet

METADATA_KEY = 'uncertainty'


@dataclass(frozen=True, eq=False)
class NoiseModel:
    """The Cramér–Rao floor of one model's estimates.

    ``covariance`` (n_out, 1 + n_in, 1 + n_in): per coefficient, the coloured-residual covariance
    of the local linear parameters [C_0, C_x...] (bias first, inputs in model order);
    ``residual_std`` (n_out,): the training residuals' standard deviation; ``slope_bias``
    (n_out, n_in): the errors-in-variables bias b of each slope; ``n_samples``;
    ``disagreement`` (n_out, n_in): the model-disagreement term of each slope (0 where the
    network and OLS agree; all 0 in a noise model written before the term existed);
    ``roll_gust`` (n_out, n_in): the roll gust's bias of each slope (None: none measured);
    ``roll_gust_share``: f, the predicted attenuation of the p̂ slopes; ``vertical_gust_std``:
    σ_w (m/s) of the training samples' measured vertical wind.
    """

    covariance: np.ndarray
    residual_std: np.ndarray
    slope_bias: np.ndarray
    n_samples: int
    disagreement: np.ndarray
    roll_gust: Optional[np.ndarray] = None
    roll_gust_share: float = 0.0
    vertical_gust_std: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (stored in the model's metadata)."""
        out = {'covariance': self.covariance.tolist(),
               'residual_std': self.residual_std.tolist(),
               'slope_bias': self.slope_bias.tolist(), 'n_samples': self.n_samples,
               'disagreement': self.disagreement.tolist()}
        if self.roll_gust is not None:
            out.update(roll_gust=self.roll_gust.tolist(), roll_gust_share=self.roll_gust_share,
                       vertical_gust_std=self.vertical_gust_std)
        return out

    @classmethod
    def from_model(cls, model: AeroModel) -> Optional['NoiseModel']:
        """The noise model ``model``'s metadata holds; None when absent or malformed."""
        d = model.config.metadata.get(METADATA_KEY)
        if not isinstance(d, Mapping):
            return None
        n_in, n_out = len(model.input_names), len(model.output_names)
        try:
            cov = np.asarray(d['covariance'], dtype=float)
            std = np.asarray(d['residual_std'], dtype=float)
            bias = np.asarray(d['slope_bias'], dtype=float)
            count = int(d['n_samples'])
            gap = np.asarray(d.get('disagreement', np.zeros((n_out, n_in))), dtype=float)
            gust = (None if 'roll_gust' not in d
                    else np.asarray(d['roll_gust'], dtype=float))
            share = float(d.get('roll_gust_share', 0.0))
            sigma_w = float(d.get('vertical_gust_std', 0.0))
        except (KeyError, TypeError, ValueError):
            return None
        if (cov.shape != (n_out, n_in + 1, n_in + 1) or std.shape != (n_out,)
                or bias.shape != (n_out, n_in) or gap.shape != (n_out, n_in)
                or (gust is not None and gust.shape != (n_out, n_in))):
            return None
        return cls(cov, std, bias, count, gap, gust, share, sigma_w)

    def roll_gust_note(self) -> str:
        """One line on the roll gust's predicted attenuation of the p̂ slopes ('' for none)."""
        return roll_gust_note(self.roll_gust_share, self.vertical_gust_std)

    def derivative_variance(self) -> np.ndarray:
        """The floor's variance of every derivative (n_out, n_in): Cramér–Rao and the biases²."""
        gust = 0.0 if self.roll_gust is None else self.roll_gust ** 2
        return (np.diagonal(self.covariance, axis1=1, axis2=2)[:, 1:] + self.slope_bias ** 2
                + self.disagreement ** 2 + gust)


# A network slope "disagrees" with least squares when its flight mean differs from the OLS slope
# by more than both of these: Z_DISAGREE Cramér–Rao standard errors (not chance) and
# REL_DISAGREE of the OLS slope (not a small nonlinear correction). Measured (flight-mean slope
# against OLS): the shipped clean and turbulent flights 0.1-8 %; JSBSim aircraft fitted on a
# calm-air card, where α, V and q̂ move together, 27-210 % (T37 CL_α 2.2 against 4.3); the
# stall flights 47-550 % (OLS is the one that is wrong there).
Z_DISAGREE = 3.0
REL_DISAGREE = 0.25
# The largest roll-gust attenuation f the bias term solves for: at f → 1 the gust hides the
# p̂ slope entirely (predicted 1.25 for JSBSim's c310, whose OLS Cl_p̂ is 99 % low), and the
# σ it leaves, f / (1 − f) = 9 times the estimate, marks the slope not identifiable.
MAX_ROLL_GUST_SHARE = 0.9
# How far the roll gust may be from its Dryden prediction (a factor λ on var(p̂_g)). Measured:
# σ_p predicted from the measured σ_w at 0.86-0.92 of JSBSim's, and the attenuation predicted
# with the true damping at 0.75-1.27 of JSBSim's on the four aircraft whose tables feel the
# roll gust (docs/results.md): a factor 2 either way holds that with margin. JSBSim's pa28,
# whose tables ignore the roll gust, would need λ below 0.06.
ROLL_GUST_SCALES = (0.5, 2.0)


def _slope_check(model: AeroModel,
                 s: SampleSet) -> tuple[np.ndarray, OlsModel, np.ndarray, np.ndarray]:
    """Flight-mean network slopes against OLS's, on samples ``s``.

    Returns the network's mean derivative over ``s`` (n_out, n_in), the OLS fit of ``s``, the
    OLS slopes' Cramér–Rao standard errors (n_out, n_in) and a (n_out, n_in) bool array, True
    where the two slopes differ by more than :data:`Z_DISAGREE` standard errors and
    :data:`REL_DISAGREE` of the OLS slope.
    """
    ols = OlsModel.fit(s)
    _, jac = model.evaluate(s.inputs)
    mean = jac.mean(axis=0)
    std = np.sqrt(np.diagonal(ols.covariance, axis1=1, axis2=2))[:, 1:]
    gap = np.abs(mean - ols.theta[:, 1:])
    disagree = (gap > Z_DISAGREE * std) & (gap > REL_DISAGREE * np.abs(ols.theta[:, 1:]))
    return mean, ols, std, disagree


def _model_samples(model: AeroModel, samples: SampleSet) -> SampleSet:
    """The model's inputs and coefficients of ``samples``, rows with a non-finite value dropped."""
    s = samples.select(model.input_names, model.output_names)
    return s.subset(np.isfinite(s.inputs).all(axis=1) & np.isfinite(s.coefficients).all(axis=1))


def noise_model(model: AeroModel, samples: SampleSet) -> NoiseModel:
    """The noise model of ``model`` from its training ``samples`` (time-ordered, sampler rate).

    Rows with a non-finite value are dropped, as training drops them.

    Raises:
        ValueError: as :meth:`OlsModel.fit` (too few samples, non-finite values, collinear
            inputs), or the samples are not the model's inputs and coefficients.
    """
    s = _model_samples(model, samples)
    residuals = s.coefficients - model.predict(s.inputs)
    fit = OlsModel.fit(SampleSet(s.stamps, s.inputs, residuals, s.input_names,
                                 s.coefficient_names, s.weights))
    mean, ols, _, disagree = _slope_check(model, s)
    slopes = ols.theta[:, 1:]                                             # β (n_out, n_in)
    spread = _spread(s)
    bias = -np.linalg.solve(spread, s.noise_variance()[:, None] * slopes.T).T
    gap = np.where(disagree, np.abs(mean - slopes), 0.0)
    gust, share, sigma_w = _roll_gust_bias(s, ols, spread)
    return NoiseModel(fit.covariance, fit.residual_std, bias, len(s), gap, gust, share, sigma_w)


def roll_gust_note(share: float, sigma_w: float) -> str:
    """One line on a predicted roll-gust attenuation ``share`` of the p̂ slopes ('' for none)."""
    if not share > 0.0:
        return ''
    if share >= MAX_ROLL_GUST_SHARE:
        hidden = (f"at least {share:.0%} of the p_hat slopes (the airframe's Cl/p_hat is more "
                  f'than {1 / (1 - share):.0f} times what this flight shows')
    else:
        hidden = (f"{share:.0%} of the p_hat slopes (the airframe's Cl/p_hat is about "
                  f'{1 / (1 - share):.2g} times what this flight shows')
    return (f'the measured vertical gust (σ_w {sigma_w:.2g} m/s) predicts a roll gust the gyro '
            f'cannot see, which hides {hidden}; the σ carries the bias)')


def roll_gust_attenuation(samples: SampleSet) -> tuple[float, float]:
    """The predicted roll-gust attenuation f of the p̂ slopes of least squares on ``samples``, σ_w.

    (0, 0) where the samples carry no roll-gust exposure, p̂ or Cl (see the module docstring).

    Raises:
        ValueError: as :meth:`OlsModel.fit`.
    """
    if not _has_roll_gust(samples):          # no least-squares fit for nothing to say
        return 0.0, 0.0
    s = samples.subset(np.isfinite(samples.inputs).all(axis=1)
                       & np.isfinite(samples.coefficients).all(axis=1))
    _, share, sigma_w = _roll_gust_bias(s, OlsModel.fit(s), _spread(s))
    return share, sigma_w


def _spread(s: SampleSet) -> np.ndarray:
    """X̃ᵀX̃/N of the centred inputs (n_in, n_in)."""
    centred = s.inputs - s.inputs.mean(axis=0)
    return centred.T @ centred / len(s)


def _has_roll_gust(s: SampleSet) -> bool:
    """Whether ``s`` carries the roll-gust exposure, p̂ among its inputs and Cl among outputs."""
    return (s.roll_gust is not None and 'p_hat' in s.input_names
            and 'Cl' in s.coefficient_names)


def _runs(stamps: np.ndarray) -> np.ndarray:
    """(N,) run labels: a new run where the stamps step back or by more than a second (joins)."""
    step = np.diff(stamps)
    return np.concatenate([[0], np.cumsum((step <= 0.0) | (step > 1.0))])


def _roll_gust_bias(s: SampleSet, ols: OlsModel,
                    spread: np.ndarray) -> tuple[Optional[np.ndarray], float, float]:
    """The roll gust's slope bias (n_out, n_in), its share f and σ_w (see the module docstring).

    ``ols``: least squares on ``s``; ``spread``: X̃ᵀX̃/N. (None, 0, 0) where ``s`` carries no
    exposure, p̂ is not an input or Cl not a coefficient.

    The attenuation f and the true damping |β̂_p| / (1 − f) must explain the flight twice: f =
    λ γ (Σ⁻¹)_pp, with the predicted roll gust's variance scaled by λ (the Dryden prediction's
    own error, :data:`ROLL_GUST_SCALES`), and the gust's moment the regressors cannot take up,
    β_p² (λ var(p̂_g) − λ² γ² (Σ⁻¹)_pp), must fit in Cl's least-squares residual variance (with
    no label noise at all it is that residual). f is the largest attenuation that does both:
    conservative where the labels are noisy, about the truth where the gust dominates the
    residual. No such f (the roll rate does not move with the gust, or the residual has no room
    for its moment): the flight contradicts the prediction and the bias is 0.
    """
    if not _has_roll_gust(s):
        return None, 0.0, 0.0
    assert s.roll_gust is not None
    p, roll = s.input_names.index('p_hat'), s.coefficient_names.index('Cl')
    slopes = ols.theta[:, 1:]
    u = np.linalg.solve(spread, np.eye(len(spread))[p])                  # Σ⁻¹ e_p
    u_p = float(u[p])
    var_w = vertical_gust_variance(s.roll_gust, _runs(s.stamps))
    if var_w <= 0.0:                          # no wind measured, or a constant one
        return np.zeros_like(slopes), 0.0, 0.0
    exposure = s.roll_gust[np.isfinite(s.roll_gust).all(axis=1)]   # once, for every share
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
        return np.zeros_like(slopes), 0.0, math.sqrt(var_w)
    i = int(ok[-1])
    share = float(grid[i])
    if i < len(grid) - 1 and share < MAX_ROLL_GUST_SHARE:   # bisect to the edge above it
        lo, hi = share, float(grid[i + 1])
        while hi - lo > 1e-9:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if explains(mid) else (lo, mid)
        share = lo
    share = min(share, MAX_ROLL_GUST_SHARE)
    gamma = share / u_p
    return (np.abs(gamma * np.outer(slopes[:, p], u) / (1.0 - share)), share,
            math.sqrt(var_w))


def with_uncertainty(model: AeroModel, samples: SampleSet) -> AeroModel:
    """``model`` with the noise model of its training ``samples`` in its metadata."""
    return model.with_metadata(**{METADATA_KEY: noise_model(model, samples).to_dict()})


class UncertainModel:
    """Per-sample mean and standard deviation of a model's coefficients and derivatives.

    The members are evaluated on their own (one ForwardModeNetwork per member for batches, whose
    arithmetic sums to the merged network's; one stacked network for a single sample, which
    costs about what the merged one does); the mean is the members' mean, the model's estimate
    to rounding. Without a noise model every σ is NaN (see the module docstring).
    """

    def __init__(self, model: AeroModel) -> None:
        self.model = model
        self.noise = NoiseModel.from_model(model)
        members = model.member_layers()
        self._k = len(members)
        self._n_out = len(model.output_names)
        self._stacked = ForwardModeNetwork(stack_members(members))
        self._members = [ForwardModeNetwork(merge_members([m])) for m in members]
        if self.noise is None:
            self._floor_j = np.full((self._n_out, len(model.input_names)), math.nan)
            self._cov = np.full((self._n_out,) + (len(model.input_names) + 1,) * 2, math.nan)
        else:
            self._floor_j = self.noise.derivative_variance()
            self._cov = self.noise.covariance
        self._ddof = 1 if self._k > 1 else 0
        # The single-sample statistics as small matrix products over the stacked rows (member
        # m's output o is row m·n_out + o), which cost less than numpy's mean and var calls:
        # mean = M y, deviations D y = y − Mᵀ-tiled mean, variance V (D y)² with V = M K/(K−1).
        k, n_out = self._k, self._n_out
        self._mean = np.tile(np.eye(n_out), (1, k)) / k                      # (n_out, K·n_out)
        self._dev = np.eye(k * n_out) - np.tile(self._mean, (k, 1))         # (K·n_out, K·n_out)
        self._var = self._mean * (k / (k - 1) if k > 1 else 0.0)

    def evaluate_one(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                   np.ndarray]:
        """Mean (n_out,), Jacobian (n_out, n_in) and their σ at one input x (n_in,)."""
        y, jac = self._stacked.evaluate_one(x)
        dy, dj = self._dev @ y, self._dev @ jac
        xt = np.concatenate(([1.0], x))
        floor_y = (self._cov @ xt) @ xt
        return (self._mean @ y, self._mean @ jac, np.sqrt(self._var @ (dy * dy) + floor_y),
                np.sqrt(self._var @ (dj * dj) + self._floor_j))

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Means (N, n_out), Jacobians (N, n_out, n_in) and their σ at inputs x (N, n_in)."""
        outs = [m.evaluate(x) for m in self._members]
        y = np.stack([o[0] for o in outs])                                   # (K, N, n_out)
        jac = np.stack([o[1] for o in outs])                                 # (K, N, n_out, n_in)
        xt = np.column_stack([np.ones(len(x)), x])                           # (N, 1 + n_in)
        floor_y = np.einsum('np,opq,nq->no', xt, self._cov, xt)
        return (y.mean(axis=0), jac.mean(axis=0),
                np.sqrt(y.var(axis=0, ddof=self._ddof) + floor_y),
                np.sqrt(jac.var(axis=0, ddof=self._ddof) + self._floor_j))


@dataclass(frozen=True)
class SlopeDisagreement:
    """A derivative whose flight-mean network slope and OLS slope differ (see above).

    ``coefficient``/``input``: names; ``network``: the mean over the samples of the network's
    derivative; ``ols`` ± ``ols_std``: the least-squares slope and its Cramér–Rao standard error;
    ``partner``/``correlation``: the other input most correlated with ``input`` on the samples
    ('' and 0 for a one-input model).
    """

    coefficient: str
    input: str
    network: float
    ols: float
    ols_std: float
    partner: str
    correlation: float

    def describe(self) -> str:
        """One line for a report."""
        why = (f' ({self.input} moves with {self.partner}, r = {self.correlation:+.2f})'
               if self.partner else '')
        return (f'{self.coefficient}/{self.input}: network and least squares disagree (flight '
                f'mean {self.network:+.4g} against {self.ols:+.4g} ± {2 * self.ols_std:.2g}): '
                f'nonlinear aerodynamics, or a slope this flight does not determine{why}')


def slope_disagreements(model: AeroModel, samples: SampleSet) -> list[SlopeDisagreement]:
    """The derivatives of ``model`` whose flight-mean slope on ``samples`` departs from OLS's.

    ``samples``: time-ordered, with the model's inputs and coefficients (selected by name; rows
    with a non-finite value dropped).

    Raises:
        ValueError: as :meth:`OlsModel.fit`.
    """
    s = _model_samples(model, samples)
    mean, ols, std, disagree = _slope_check(model, s)
    slope = ols.theta[:, 1:]
    corr = np.atleast_2d(np.corrcoef(s.inputs.T))
    out = []
    for o, c in enumerate(model.output_names):
        for i, n in enumerate(model.input_names):
            if not disagree[o, i]:
                continue
            r = np.where(np.arange(len(corr)) == i, 0.0, np.nan_to_num(corr[i]))
            j = int(np.argmax(np.abs(r)))
            partner = model.input_names[j] if j != i else ''
            out.append(SlopeDisagreement(c, n, float(mean[o, i]), float(slope[o, i]),
                                         float(std[o, i]), partner, float(r[j])))
    return out
