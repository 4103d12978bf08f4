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
  (Cm_q̂: predicted 0.40, measured 0.42). With ``correct_input_noise`` (:func:`with_uncertainty`)
  the model's slopes are moved by the corrected-least-squares shift instead
  (:mod:`~aero_sysid.identification.errors_in_variables`: the inputs whose noise measurement
  is white), and the term is half the range of shifts its noise scales allow, with the bias
  of the inputs left uncorrected.
- Model disagreement (derivatives only): where the network's flight-mean slope and the OLS
  slope on the same samples differ by more than :data:`Z_DISAGREE` Cramér–Rao standard errors
  and :data:`REL_DISAGREE` of the OLS slope (:func:`slope_disagreements`), their difference is
  added as one more standard deviation. Two fits of the same data that disagree that much say
  that the flight does not fix the slope on its own (inputs that move together let the MLP
  trade one slope for another), or that it is nonlinear (then OLS is the one that is wrong,
  and the σ is conservative). Measured on JSBSim's pa28 fitted on a calm-air card: network
  CL_α 0.28 against a truth of 5.9, σ 0.2 without this term, 2.9 with it (flagged).
- The roll gust (derivatives only): the bias the roll gust no gyro sees puts on the slopes of
  least squares (:mod:`~aero_sysid.identification.roll_gust`): the shift at the largest
  attenuation the flight allows, |shift|, is added as one more standard deviation. With
  ``correct_roll_gust`` (:func:`with_uncertainty`) the model's slopes are moved by that shift
  instead, and half the range of shifts the flight allows is the σ. Samples without a measured
  wind (no ``air_velocity``) or in calm air give 0.

The noise model is computed once from the training samples (:func:`with_uncertainty`) and kept
in the model's metadata under :data:`METADATA_KEY`, so it travels in the checkpoint (inside the
config, beside the weights' digest). A model without it (an old checkpoint, an on-line model)
gets σ = NaN: no number is better than one that was not measured.
"""

from dataclasses import dataclass, replace
import math
from typing import Any, Mapping, Optional

import numpy as np

from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.errors_in_variables import (
    input_noise_correction,
    InputNoiseCorrection,
    uncorrected_bias,
)
from aero_sysid.identification.forward_mode import (
    ForwardModeNetwork,
    merge_members,
    stack_members,
)
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.roll_gust import roll_gust_note, RollGustBias, solve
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
    σ_w (m/s) of the training samples' measured vertical wind; ``roll_gust_corrected``: the
    model's slopes were moved by the roll gust's shift, and ``roll_gust`` is that correction's
    σ (:func:`with_uncertainty`); ``input_noise_corrected``: the inputs whose noise the
    errors-in-variables correction took out of the model's slopes (empty: none), and then
    ``slope_bias`` is that correction's σ with the other inputs' bias.
    """

    covariance: np.ndarray
    residual_std: np.ndarray
    slope_bias: np.ndarray
    n_samples: int
    disagreement: np.ndarray
    roll_gust: Optional[np.ndarray] = None
    roll_gust_share: float = 0.0
    vertical_gust_std: float = 0.0
    roll_gust_corrected: bool = False
    input_noise_corrected: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (stored in the model's metadata)."""
        out = {'covariance': self.covariance.tolist(),
               'residual_std': self.residual_std.tolist(),
               'slope_bias': self.slope_bias.tolist(), 'n_samples': self.n_samples,
               'disagreement': self.disagreement.tolist()}
        if self.roll_gust is not None:
            out.update(roll_gust=self.roll_gust.tolist(), roll_gust_share=self.roll_gust_share,
                       vertical_gust_std=self.vertical_gust_std,
                       roll_gust_corrected=self.roll_gust_corrected)
        if self.input_noise_corrected:
            out['input_noise_corrected'] = list(self.input_noise_corrected)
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
            corrected = bool(d.get('roll_gust_corrected', False))
            denoised = tuple(str(n) for n in d.get('input_noise_corrected', ()))
        except (KeyError, TypeError, ValueError):
            return None
        if (cov.shape != (n_out, n_in + 1, n_in + 1) or std.shape != (n_out,)
                or bias.shape != (n_out, n_in) or gap.shape != (n_out, n_in)
                or (gust is not None and gust.shape != (n_out, n_in))
                or not set(denoised) <= set(model.input_names)):
            return None
        return cls(cov, std, bias, count, gap, gust, share, sigma_w, corrected, denoised)

    def roll_gust_note(self) -> str:
        """One line on the roll gust's predicted attenuation of the p̂ slopes ('' for none)."""
        return roll_gust_note(self.roll_gust_share, self.vertical_gust_std,
                              corrected=self.roll_gust_corrected)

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
    return samples.select(model.input_names, model.output_names).finite()


def _noise_model(model: AeroModel, s: SampleSet, correct_input_noise: bool
                 ) -> tuple[NoiseModel, Optional[RollGustBias], Optional[InputNoiseCorrection]]:
    """The noise model of ``model`` on finite training samples ``s``, and its corrections.

    Returns the noise model, the roll gust's bias (None without an exposure) and, with
    ``correct_input_noise``, the errors-in-variables correction (else None).
    """
    residuals = s.coefficients - model.predict(s.inputs)
    fit = OlsModel.fit(SampleSet(s.stamps, s.inputs, residuals, s.input_names,
                                 s.coefficient_names, s.weights))
    mean, ols, _, disagree = _slope_check(model, s)
    slopes = ols.theta[:, 1:]                                             # β (n_out, n_in)
    denoise = input_noise_correction(s, ols) if correct_input_noise else None
    if denoise is not None and denoise.correctable:
        bias = np.hypot(denoise.range_std, uncorrected_bias(s, ols, denoise.corrected))
    else:
        bias = uncorrected_bias(s, ols)
    gap = np.where(disagree, np.abs(mean - slopes), 0.0)
    gust = solve(s, ols, s.input_spread())
    noise = NoiseModel(fit.covariance, fit.residual_std, bias, len(s), gap)
    if gust is not None:
        noise = replace(noise, roll_gust=np.abs(gust.shift), roll_gust_share=gust.share,
                        vertical_gust_std=gust.vertical_gust_std)
    return noise, gust, denoise


def input_noise_correction_of(model: AeroModel, samples: SampleSet) -> InputNoiseCorrection:
    """The errors-in-variables correction of least squares on ``model``'s training ``samples``.

    The samples are selected by the model's names, rows with a non-finite value dropped.
    """
    s = _model_samples(model, samples)
    return input_noise_correction(s, OlsModel.fit(s))


def with_uncertainty(model: AeroModel, samples: SampleSet, *,
                     correct_roll_gust: bool = False,
                     correct_input_noise: bool = False) -> AeroModel:
    """``model`` with the noise model of its training ``samples`` in its metadata.

    ``samples``: time-ordered, at the sampler's rate; rows with a non-finite value are dropped,
    as training drops them. ``correct_roll_gust``: where the samples predict a roll-gust
    attenuation below the cap (:attr:`RollGustBias.correctable`), move the model's slopes by
    the roll gust's shift (:meth:`AeroModel.with_linear_shift`, about the samples' mean
    inputs) and keep half the range of shifts the flight allows as that term's σ (the module
    docstring). ``correct_input_noise``: where the correction is defined
    (:attr:`~aero_sysid.identification.errors_in_variables.InputNoiseCorrection.correctable`),
    move the slopes by the errors-in-variables shift, about the same mean, and keep its σ.

    Raises:
        ValueError: as :meth:`OlsModel.fit` (too few samples, non-finite values, collinear
            inputs), or the samples are not the model's inputs and coefficients.
    """
    noise, gust, denoise = _noise_model(model, _model_samples(model, samples),
                                        correct_input_noise)
    if correct_roll_gust and gust is not None and gust.correctable:
        model = model.with_linear_shift(gust.shift, gust.centre)
        noise = replace(noise, roll_gust=gust.range_std, roll_gust_corrected=True)
    if denoise is not None and denoise.correctable:
        model = model.with_linear_shift(denoise.shift, denoise.centre)
        noise = replace(noise, input_noise_corrected=tuple(
            n for n, c in zip(model.input_names, denoise.corrected) if c))
    return model.with_metadata(**{METADATA_KEY: noise.to_dict()})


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
