"""Uncertainty calibration: do the ±1.645σ intervals of the estimates hold the truth.

For each variant the network is trained on ``baseline_<variant>`` with the RPV study's
settings (:mod:`aero_sysid.studies.rpv_study`, an ensemble of :data:`MEMBERS`), given the noise
model of its training samples (:func:`~aero_sysid.identification.uncertainty.with_uncertainty`)
and evaluated, as the estimator evaluates it, at the measured inputs of every sample of
``validation_<variant>``. Against the study's reference derivative (α̇ eliminated) on the
linear-region samples (true α below the lift-curve break) each assessed derivative gets:

- ``coverage``: the fraction of samples whose nominal 90 % interval (±1.645σ) holds the truth;
- ``sharpness``: the median half-width 1.645σ over the median absolute error (≤ 4: the
  interval is not calibrated by being uselessly wide).

The turbulent variant's reference is approximate (see the RPV study): its Cm errors have a
floor from gust-driven α̇ that no α̇-free model, and no σ of one, can see.
"""

from dataclasses import dataclass, replace
from functools import lru_cache
import math
from pathlib import Path
from typing import Optional, Sequence

import numpy as np
import torch

from aero_sysid.errors import ConfigError
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.uncertainty import UncertainModel, with_uncertainty
from aero_sysid.sampling.samples import SampleSet
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.studies.rpv_study import (
    ASSESSED,
    fit_methods,
    Flight,
    key,
    LINEAR_ALPHA,
    load_flight,
    Progress,
    QUICK,
    StudyConfig,
)

Z90 = 1.6448536269514722        # two-sided 90 % normal quantile
COVERAGE_TARGET = (0.80, 0.98)  # coverage of ±1.645σ: neither too narrow nor saturated
SHARPNESS_TARGET = 4.0          # half-width / median error at most: not bought by width
MEMBERS = 3
# The study's quick fit (600 epochs, 25 Hz) with an ensemble, so the member spread is measured.
CONFIG = replace(QUICK, training=replace(QUICK.training, ensemble=MEMBERS))


@dataclass(frozen=True)
class DerivativeCalibration:
    """One derivative on one validation flight (linear-region samples).

    ``coverage``: fraction of samples with |error| <= 1.645σ; ``median_std`` σ and
    ``median_error`` |estimate − truth| (the derivative's units); ``sharpness``: 1.645 ×
    median σ / median |error|; ``estimate`` and ``truth``: medians over the samples.
    """

    name: str
    coverage: float
    median_std: float
    median_error: float
    estimate: float
    truth: float

    @property
    def sharpness(self) -> float:
        """Median half-width of the 90 % interval over the median absolute error."""
        return Z90 * self.median_std / self.median_error if self.median_error > 0 else math.inf


@dataclass(frozen=True)
class CalibrationResult:
    """One variant: the training and validation flights and every assessed derivative."""

    variant: str
    training: str
    validation: str
    n_samples: int
    derivatives: tuple[DerivativeCalibration, ...]


def calibrate(training: Sequence['str | Path'], validation: 'str | Path', vehicle: Vehicle,
              config: StudyConfig = CONFIG, *, variant: str = '',
              progress: Optional[Progress] = None,
              pairs: Sequence[tuple[str, str]] = ASSESSED) -> CalibrationResult:
    """Train on the ``training`` bags, score the σ of ``pairs`` on the ``validation`` bag.

    Raises:
        BagError: a bag is missing or unreadable, or has no truth topics.
    """
    flights = [load_flight(p, vehicle, config.sampler, pairs=pairs) for p in training]
    check = load_flight(validation, vehicle, config.sampler, pairs=pairs)
    fit = fit_methods(flights, config, progress=progress, label=variant or 'calibration')
    # The noise model from every training sample, at the sampler's rate (its input-noise
    # differences are tuned to it).
    model = with_uncertainty(fit.network, SampleSet.concatenate([f.samples for f in flights]))
    n_samples, derivatives = calibrate_flight(model, check)
    return CalibrationResult(variant, ', '.join(f.name for f in flights), check.name, n_samples,
                             derivatives)


def derivative_calibration(name: str, estimate: np.ndarray, std: np.ndarray,
                           truth: np.ndarray) -> DerivativeCalibration:
    """The figures of one derivative from its per-sample ``estimate``, ``std`` and ``truth``.

    The three arrays (N,) share the derivative's units; NaN σ counts as not covering.
    """
    error = np.abs(estimate - truth)
    return DerivativeCalibration(name, float(np.mean(error <= Z90 * std)), float(np.median(std)),
                                 float(np.median(error)), float(np.median(estimate)),
                                 float(np.median(truth)))


@lru_cache(maxsize=64)
def chi2_quantile(dof: int, p: float) -> float:
    """The ``p`` quantile of the χ² distribution with ``dof`` degrees of freedom (bisection).

    Raises:
        ConfigError: ``dof`` < 1 or ``p`` outside (0, 1).
    """
    if dof < 1 or not 0.0 < p < 1.0:
        raise ConfigError(f'chi-square quantile needs dof >= 1 and 0 < p < 1, got {dof}, {p}')
    half = torch.tensor(dof / 2.0, dtype=torch.float64)
    lo, hi = 0.0, 10.0 * dof + 100.0          # the CDF there is 1 to double precision
    for _ in range(100):                        # 2^-100 of the bracket
        mid = 0.5 * (lo + hi)
        if torch.special.gammainc(half, torch.tensor(mid / 2.0, dtype=torch.float64)) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def sigma_scale(standardized: Sequence[float],
                level: float = 0.90) -> tuple[float, tuple[float, float]]:
    """The factor the σ needs, from the standardized errors (error / σ) of independent repeats.

    Returns the root mean square of ``standardized`` and its ``level`` confidence interval: were
    the errors normal with standard deviation c σ, Σ z² / c² would be χ² with one degree of
    freedom per repeat. An interval holding 1 is a σ consistent with the scatter of its errors
    (the flight tester's scatter over Cramér–Rao ratio); below 1 it is too wide, above too
    narrow. A non-finite z (σ of 0 or NaN) makes both ends infinite.

    Raises:
        ConfigError: no repeat, or ``level`` outside (0, 1).
    """
    if len(standardized) == 0:
        raise ConfigError('the sigma scale needs at least one standardized error')
    if not 0.0 < level < 1.0:
        raise ConfigError(f'confidence level must be in (0, 1), got {level}')
    z = np.asarray(standardized, dtype=float)
    if not np.isfinite(z).all():
        return math.inf, (math.inf, math.inf)
    n = len(z)
    scale = float(np.sqrt(np.mean(z ** 2)))
    tail = (1.0 - level) / 2.0
    return scale, (scale * math.sqrt(n / chi2_quantile(n, 1.0 - tail)),
                   scale * math.sqrt(n / chi2_quantile(n, tail)))


def calibrate_flight(model: AeroModel,
                     flight: Flight) -> tuple[int, tuple[DerivativeCalibration, ...]]:
    """Score the σ of ``model``'s derivatives of ``flight.pairs`` against ``flight.reference``.

    ``model`` carries its noise model (:func:`with_uncertainty`); it is evaluated at the measured
    inputs of the samples whose true α is below :data:`LINEAR_ALPHA`. Returns the number of
    those samples and one :class:`DerivativeCalibration` per pair.

    Raises:
        ConfigError: ``model`` has no noise model, or ``flight`` no linear-region sample.
    """
    uncertain = UncertainModel(model)
    if uncertain.noise is None:
        raise ConfigError(f'{flight.name}: the model has no noise model (see with_uncertainty)')
    linear = flight.alpha < LINEAR_ALPHA
    if not linear.any():
        raise ConfigError(f'{flight.name}: no sample with true alpha below {LINEAR_ALPHA} rad')
    _, jac, _, jac_std = uncertain.evaluate(flight.samples.inputs[linear])
    out = []
    for c, n in flight.pairs:
        o, i = model.output_names.index(c), model.input_names.index(n)
        out.append(derivative_calibration(f'{c}/{n}', jac[:, o, i], jac_std[:, o, i],
                                          flight.reference[key(c, n)][linear]))
    return int(linear.sum()), tuple(out)


def run_variant(bags: 'str | Path', variant: str, vehicle: Vehicle,
                config: StudyConfig = CONFIG, *,
                progress: Optional[Progress] = None) -> CalibrationResult:
    """Train on ``baseline_<variant>``, score on ``validation_<variant>`` (both in ``bags``)."""
    bags = Path(bags)
    return calibrate([bags / f'baseline_{variant}'], bags / f'validation_{variant}', vehicle,
                     config, variant=variant, progress=progress)


def format_table(results: Sequence[CalibrationResult]) -> str:
    """The calibration as a Markdown table: one row per variant and derivative."""
    lines = ['| variant | derivative | truth | estimate | median σ | coverage of ±1.645σ '
             '(target 0.80-0.98) | half-width / median error (target ≤ 4) |',
             '|---|---|---|---|---|---|---|']
    for r in results:
        for d in r.derivatives:
            lines.append(f'| {r.variant} | {d.name} | {d.truth:.4g} | {d.estimate:.4g} | '
                         f'{d.median_std:.3g} | {d.coverage:.3f} | {d.sharpness:.2f} |')
    return '\n'.join(lines)
