"""Seed spread: whether the network loses to OLS on a shipped flight, for any seed.

The network's figures move with the training seed and with the last bits of its inputs (math
libraries pick kernels per CPU), so "the network never loses to OLS" is a property over seeds,
judged per figure against that figure's standard error on the flight
(:func:`nrms_difference_standard_error`, :func:`linear_difference_standard_error`): the amount
by which the network − OLS difference would change on another flight of the same kind.
:func:`run_seed_spread` fits every shipped comparison (clean, noisy, turbulent, stall) for each
seed; the table in docs/results.md is its :func:`format_table`.
"""

from dataclasses import dataclass, replace
import math
from pathlib import Path
import statistics
from typing import Optional, Sequence

import numpy as np

from aero_sysid.identification.training import correlation_length
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.studies.rpv_study import (
    ASSESSED,
    Evaluation,
    key,
    LINEAR_ALPHA,
    Progress,
    QUICK,
    run_stall,
    run_variant,
    StudyConfig,
    VARIANTS,
)

COEFFICIENTS = ('CL', 'Cm')
BOOTSTRAP = 200          # block-bootstrap resamples of a median's difference
# The same linear model evaluated by torch (the network's linear path) and by numpy (OlsModel):
# predictions agree to ~1e-13 relative on well-conditioned inputs (float64 rounding of an affine
# map, standardised and unstandardised), but a figure moves by up to the conditioning of the
# regressors times that: measured 7.9e-9 relative with MKL_CBWR=COMPATIBLE on a short JSBSim
# flight, 4.6e-9 on calm-air JSBSim flights whose rotational-gust inputs are noise a thousandth
# the size of the rates. 1e-7 of a figure covers both with margin and is 1e-4 below any real
# loss measured (>= 1e-3 relative).
SAME_MODEL = 1e-7


def _block(d: np.ndarray) -> int:
    """Twice the correlation length of d (N,), samples: neighbours share a manoeuvre."""
    return int(max(1, min(len(d) // 4, 2 * correlation_length(d[:, None])[0])))


def nrms_difference_standard_error(evaluation: Evaluation, coefficient: str) -> float:
    """Standard error of network NRMS − OLS NRMS for ``coefficient`` on one flight.

    NRMS_net² − NRMS_ols² is the flight mean of d_i = (e_net,i² − e_ols,i²) / σ² (errors at the
    true state, σ the truth's standard deviation); its standard error sums the autocorrelation
    of d over lags up to twice its correlation length, and the delta method divides by
    NRMS_net + NRMS_ols.
    """
    j = evaluation.flight.samples.coefficient_names.index(coefficient)
    truth = evaluation.flight.true_coefficients[:, j]
    net, ols = (evaluation.coefficients[m][:, j] - truth for m in ('network', 'ols'))
    d = (net ** 2 - ols ** 2) / np.var(truth)
    n = len(d)
    e = d - d.mean()
    var = sum((1.0 if k == 0 else 2.0) * float(e[:n - k] @ e[k:]) / n
              for k in range(_block(d) + 1))
    total = (evaluation.scores['network'].nrms[coefficient]
             + evaluation.scores['ols'].nrms[coefficient])
    return math.sqrt(max(var, 0.0) / n) / max(total, 1e-300)


def linear_difference_standard_error(evaluation: Evaluation, name: str) -> float:
    """Standard error of the network − OLS linear-region median relative error of ``name``.

    A moving-block bootstrap (:data:`BOOTSTRAP` resamples, seeded, blocks of twice the
    correlation length of the network's relative error) of the two medians over the samples
    with α < :data:`~aero_sysid.studies.rpv_study.LINEAR_ALPHA`; NaN without such samples.
    """
    flight = evaluation.flight
    mask = flight.alpha < LINEAR_ALPHA
    if mask.sum() < 4:
        return math.nan
    truth = flight.reference[name][mask]
    rel = [np.abs(evaluation.derivatives[m][name][mask] - truth) / np.abs(truth)
           for m in ('network', 'ols')]
    n, block = int(mask.sum()), _block(rel[0] - np.median(rel[0]))
    rng = np.random.default_rng(0)
    starts = rng.integers(0, n - block + 1, size=(BOOTSTRAP, -(-n // block)))
    rows = (starts[:, :, None] + np.arange(block)).reshape(BOOTSTRAP, -1)[:, :n]
    diffs = np.median(rel[0][rows], axis=1) - np.median(rel[1][rows], axis=1)
    return float(np.std(diffs))


@dataclass(frozen=True)
class Margin:
    """One figure on one flight for one seed: network, OLS, and the difference's standard error."""

    comparison: str
    flight: str
    figure: str          # 'nrms_CL', ..., or a derivative key ('CL_alpha', ...)
    seed: int
    network: float
    ols: float
    standard_error: float

    @property
    def loses(self) -> bool:
        """True when the network is worse than OLS by more than one standard error.

        Plus :data:`SAME_MODEL` × the OLS figure: where the guard handed a coefficient to OLS
        the network computes the same linear model in torch (the standard error is then 0),
        and the two figures differ by rounding only.
        """
        return self.network > self.ols + self.standard_error + SAME_MODEL * abs(self.ols)

    @property
    def is_coefficient(self) -> bool:
        """True for an NRMS figure, False for a linear-region derivative."""
        return self.figure.startswith('nrms_')


def margins(comparison: str, evaluation: Evaluation, seed: int) -> list[Margin]:
    """Every assessed figure of one evaluation (CL and Cm NRMS, linear-region derivatives)."""
    scores, name = evaluation.scores, evaluation.flight.name
    out = [Margin(comparison, name, f'nrms_{c}', seed, scores['network'].nrms[c],
                  scores['ols'].nrms[c], nrms_difference_standard_error(evaluation, c))
           for c in COEFFICIENTS]
    for c, n in ASSESSED:
        k = key(c, n)
        if k in evaluation.flight.reference and math.isfinite(scores['network'].linear[k]):
            out.append(Margin(comparison, name, k, seed, scores['network'].linear[k],
                              scores['ols'].linear[k],
                              linear_difference_standard_error(evaluation, k)))
    return out


def run_seed_spread(bags: 'str | Path', vehicle: Vehicle, seeds: Sequence[int],
                    config: StudyConfig = QUICK, *,
                    progress: Optional[Progress] = None) -> list[Margin]:
    """The margins of every shipped comparison (clean, noisy, turbulent, stall) per seed."""
    out = []
    for seed in seeds:
        c = replace(config, training=replace(config.training, seed=seed))
        results = [run_variant(bags, v, vehicle, c) for v in VARIANTS] + [
            run_stall(bags, vehicle, c)]
        for r in results:
            for e in r.evaluations.values():
                out.extend(margins(r.name, e, seed))
        if progress is not None:
            progress(f'seed {seed}: {sum(m.loses for m in out)} figures lost so far')
    return out


def format_table(rows: Sequence[Margin]) -> str:
    """A markdown table: per comparison, flight and figure, OLS and the network over seeds.

    Columns: OLS, the network's median and range, the median standard error and how many
    seeds lose by more than it.
    """
    groups: dict[tuple[str, str, str], list[Margin]] = {}
    for m in rows:
        groups.setdefault((m.comparison, m.flight, m.figure), []).append(m)
    lines = ['| comparison / flight | figure | OLS | network median | network min–max | '
             'median SE | seeds losing > SE |', '|---|---|---|---|---|---|---|']
    for (comparison, flight, figure), ms in groups.items():
        net = [m.network for m in ms]
        lines.append(f'| {comparison} / {flight} | {figure} | {ms[0].ols:.4f} | '
                     f'{statistics.median(net):.4f} | {min(net):.4f}–{max(net):.4f} | '
                     f'{statistics.median(m.standard_error for m in ms):.4f} | '
                     f'{sum(m.loses for m in ms)}/{len(ms)} |')
    return '\n'.join(lines)
