"""Figure 5: training wall time to the validation accuracy target, against OLS and the paper.

Accuracy is the coefficient NRMS on the validation flight: per coefficient, the RMS error of the
model's prediction against the simulator's true coefficient, divided by the true coefficient's
standard deviation over the flight. The target for a coefficient is :data:`TARGET_NRMS`, or the
level the fully trained reference model reaches there (plus :data:`LEVEL_SLACK`) where that is
higher: a coefficient whose variation on the flight is buried in sensor noise (CD) cannot reach
a fixed level, and the question is how fast training gets to what it can reach.

Time to target: the training settings are run from scratch with a growing epoch budget; the
first run whose model meets every coefficient's target gives the wall time (``fit_model``, one
torch thread). OLS is the classical alternative, fitted on the same samples.
"""

from dataclasses import dataclass, replace
import math
from typing import Optional, Sequence

import numpy as np

from aero_sysid.benchmarks.timing import time_call, time_once
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.sampling.samples import SampleSet

TARGET_NRMS = 0.08
LEVEL_SLACK = 0.05          # relative: within 5% of the reference model's NRMS
PAPER_TRAINING_S = 300.0    # "approximately five minutes on an 80486"
EPOCH_BUDGETS = (25, 50, 100, 200, 400, 800, 1600, 3200)


def coefficient_nrms(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-coefficient RMS(predicted − truth) / std(truth), (n_out,), for (N, n_out) arrays."""
    error = np.sqrt(np.mean((predicted - truth) ** 2, axis=0))
    return error / np.maximum(np.std(truth, axis=0), 1e-12)


def nrms_targets(reference: np.ndarray) -> np.ndarray:
    """Per-coefficient targets: TARGET_NRMS, or the reference level + LEVEL_SLACK if higher."""
    return np.maximum(TARGET_NRMS, reference * (1.0 + LEVEL_SLACK))


@dataclass(frozen=True)
class BudgetRun:
    """One training run: epoch budget, epochs run, wall time (s) and validation NRMS."""

    max_epochs: int
    epochs: int
    seconds: float
    nrms: tuple[float, ...]
    met: bool


@dataclass(frozen=True)
class TrainingResult:
    """Time to target (s; NaN if never met), the runs tried, OLS fit time and accuracies."""

    seconds_to_target: float
    runs: tuple[BudgetRun, ...]
    targets: tuple[float, ...]
    reference_nrms: tuple[float, ...]
    ols_fit_s: float
    ols_nrms: tuple[float, ...]
    coefficient_names: tuple[str, ...]


def model_nrms(model: AeroModel, validation: SampleSet, truth: np.ndarray) -> np.ndarray:
    """Validation NRMS (n_out,) of ``model``."""
    return coefficient_nrms(model.predict(validation.inputs), truth)


def measure(training: SampleSet, validation: SampleSet, truth: np.ndarray,
            config: TrainingConfig, reference: AeroModel, *,
            budgets: Sequence[int] = EPOCH_BUDGETS) -> TrainingResult:
    """Time to the target over growing epoch budgets (stopping at the first that meets it)."""
    reference_nrms = model_nrms(reference, validation, truth)
    targets = nrms_targets(reference_nrms)
    runs: list[BudgetRun] = []
    seconds: Optional[float] = None
    for budget in sorted({min(b, config.max_epochs) for b in budgets}):
        trial = replace(config, max_epochs=budget)
        holder: list[AeroModel] = []
        wall = time_once(lambda: holder.append(fit_model(training, trial)[0]))
        nrms = model_nrms(holder[0], validation, truth)
        met = bool(np.all(nrms <= targets))
        epochs = int(holder[0].config.metadata.get('epochs', budget))
        runs.append(BudgetRun(budget, epochs, wall, tuple(float(v) for v in nrms), met))
        if met:
            seconds = wall
            break
    ols_time = time_call(lambda: OlsModel.fit(training), blocks=5, block_s=0.05).median_s
    ols = OlsModel.fit(training)
    return TrainingResult(
        math.nan if seconds is None else seconds, tuple(runs), tuple(float(t) for t in targets),
        tuple(float(v) for v in reference_nrms), ols_time,
        tuple(float(v) for v in coefficient_nrms(ols.predict(validation.inputs), truth)),
        validation.coefficient_names)
