"""Figures of the RPV study and the noise sweep (PNG, matplotlib without a display).

Every function draws one figure and writes it atomically to ``path`` (OSError when it cannot).
The truth is black, the network blue, OLS orange (dashed where it is a constant); around each
derivative history its nominal 90 % interval (shaded; OLS's lighter, with dashed edges).
"""

import io
import math
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
import numpy as np

from aero_sysid.atomic_file import atomic_write_bytes
from aero_sysid.identification.training import TrainingReport
from aero_sysid.studies.calibration import Z90
from aero_sysid.studies.rpv_study import Evaluation, key, LINEAR_ALPHA, STALL_ALPHA, StudyResult

PathLike = Union[str, Path]
COLOURS = {'truth': 'k', 'network': 'tab:blue', 'ols': 'tab:orange'}
LABELS = {'network': 'network', 'ols': 'OLS'}
# The 90 % interval bands: the network's shaded, OLS's lighter with dashed edges.
BANDS: dict[str, dict[str, Any]] = {
    'network': {'facecolor': to_rgba(COLOURS['network'], 0.2), 'edgecolor': 'none'},
    'ols': {'facecolor': to_rgba(COLOURS['ols'], 0.1), 'edgecolor': to_rgba(COLOURS['ols'], 0.7),
            'lw': 0.6, 'ls': '--'}}
UNITS = {'alpha': '1/rad', 'q_hat': '', 'elevator': '1/rad', 'airspeed': 's/m', 'throttle': '',
         'beta': '1/rad', 'p_hat': '', 'r_hat': '', 'aileron': '1/rad', 'rudder': '1/rad'}


def _save(fig: Figure, path: PathLike) -> None:
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    atomic_write_bytes(path, buf.getvalue())


def coefficient_history(evaluation: Evaluation, coefficient: str, path: PathLike, *,
                        title: str = '') -> None:
    """One coefficient against time: truth, network and OLS (the paper's figures 5 and 6).

    Both models at the true state (solid/dashed); the network at the measured inputs, what the
    estimator publishes, in a faint line.
    """
    flight = evaluation.flight
    j = flight.samples.coefficient_names.index(coefficient)
    t = flight.time
    fig = Figure(figsize=(9.0, 4.2), dpi=110)
    ax = fig.add_subplot()
    ax.plot(t, evaluation.measured_coefficients['network'][:, j], color=COLOURS['network'],
            lw=0.6, alpha=0.35, label='network at the measured inputs')
    ax.plot(t, flight.true_coefficients[:, j], color=COLOURS['truth'], lw=1.6, label='truth')
    for method, style in (('network', '-'), ('ols', '--')):
        nrms = evaluation.scores[method].nrms[coefficient]
        ax.plot(t, evaluation.coefficients[method][:, j], style, color=COLOURS[method], lw=1.0,
                label=f'{LABELS[method]} (NRMS {nrms:.4f})')
    ax.set_xlabel('time (s)')
    ax.set_ylabel(coefficient)
    ax.set_title(title or f'{flight.name}: {coefficient}', fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='best')
    _save(fig, path)


def interval_band(estimate: np.ndarray, std: np.ndarray) -> Optional[tuple[np.ndarray,
                                                                           np.ndarray]]:
    """The nominal 90 % interval estimate ± 1.645σ: (lower, upper), each (N,).

    None when σ is nowhere finite (a model without a noise model): no band is drawn.
    """
    std = np.asarray(std, dtype=float)
    if not np.isfinite(std).any():
        return None
    return estimate - Z90 * std, estimate + Z90 * std


def derivative_figure(evaluation: Evaluation, *, title: str = '') -> Figure:
    """The figure :func:`derivative_histories` writes.

    Around each model's history its :func:`interval_band` from ``evaluation.derivative_std``:
    shaded for the network, lighter with dashed edges for OLS.
    """
    flight = evaluation.flight
    t = flight.time
    fig = Figure(figsize=(9.0, 2.2 * len(flight.pairs) + 0.6), dpi=110)
    axes = fig.subplots(len(flight.pairs), 1, sharex=True, squeeze=False)[:, 0]
    for ax, (coefficient, name) in zip(axes, flight.pairs):
        k = key(coefficient, name)
        if not np.allclose(flight.recorded[k], flight.reference[k]):
            ax.plot(t, flight.recorded[k], ':', color='0.5', lw=1.0,
                    label='truth/derivatives (α̇ fixed)')
        ax.plot(t, flight.reference[k], color=COLOURS['truth'], lw=1.6, label='reference')
        for method, style in (('network', '-'), ('ols', '--')):
            error = evaluation.scores[method].linear.get(k, math.nan)
            estimate = evaluation.derivatives[method][k]
            ax.plot(t, estimate, style, color=COLOURS[method], lw=1.0,
                    label=f'{LABELS[method]} ({100 * error:.1f} %)')
            std = evaluation.derivative_std.get(method, {}).get(k)
            band = None if std is None else interval_band(estimate, std)
            if band is not None:
                ax.fill_between(t, *band, label=f'{LABELS[method]} 90 % interval',
                                **BANDS[method])
        unit = UNITS.get(name, '')
        ax.set_ylabel(f'∂{coefficient}/∂{name}' + (f' ({unit})' if unit else ''), fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc='best', ncol=2)
    axes[0].set_title(title or f'{flight.name}: derivatives (median relative error, '
                      f'α < {math.degrees(LINEAR_ALPHA):g}°)', fontsize=10)
    axes[-1].set_xlabel('time (s)')
    return fig


def derivative_histories(evaluation: Evaluation, path: PathLike, *, title: str = '') -> None:
    """Each assessed derivative against time: reference, network, OLS, and the recorded column.

    The recorded ``truth/derivatives`` column (α̇ held fixed) is dotted where it differs from
    the quasi-steady reference. Each model's history carries its nominal 90 % interval
    (±1.645σ), where its σ is known (:func:`derivative_figure`).
    """
    _save(derivative_figure(evaluation, title=title), path)


def training_curve(report: TrainingReport, path: PathLike, *, title: str = '') -> None:
    """Training and validation loss (standardised, member mean) against epoch."""
    fig = Figure(figsize=(7.0, 4.0), dpi=110)
    ax = fig.add_subplot()
    epochs = np.arange(1, len(report.train_loss) + 1)
    ax.semilogy(epochs, report.train_loss, lw=1.0, label='training')
    if report.val_loss and np.any(np.isfinite(report.val_loss)):
        ax.semilogy(epochs, report.val_loss, lw=1.0, label='validation blocks')
        ax.axvline(report.best_epoch, color='0.5', lw=0.8, ls='--',
                   label=f'best epoch {report.best_epoch}')
    ax.set_xlabel('epoch')
    ax.set_ylabel('loss (standardised MSE)')
    kept = (f'; OLS kept for {", ".join(report.fallback_outputs)}'
            if report.fallback_outputs else '')
    ax.set_title(title or f'training: {report.n_samples} samples{kept}', fontsize=10)
    ax.grid(alpha=0.3, which='both')
    ax.legend(fontsize=8)
    _save(fig, path)


def stall_curves(evaluation: Evaluation, path: PathLike, *, title: str = '') -> None:
    """CL against α and ∂CL/∂α against α over a stall flight: truth, network, OLS."""
    flight = evaluation.flight
    alpha = np.degrees(flight.alpha)
    j = flight.samples.coefficient_names.index('CL')
    k = key('CL', 'alpha')
    fig = Figure(figsize=(9.0, 7.0), dpi=110)
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(alpha, flight.true_coefficients[:, j], '.', color=COLOURS['truth'], ms=2.5,
             label='truth')
    bottom.plot(alpha, flight.reference[k], '.', color=COLOURS['truth'], ms=2.5,
                label='truth')
    for method in ('network', 'ols'):
        scores = evaluation.scores[method]
        top.plot(alpha, evaluation.coefficients[method][:, j], '.', color=COLOURS[method],
                 ms=1.5, label=f'{LABELS[method]} (NRMS {scores.nrms["CL"]:.3f})')
        bottom.plot(alpha, evaluation.derivatives[method][k], '.', color=COLOURS[method],
                    ms=1.5, label=f'{LABELS[method]} (RMS error above '
                    f'{math.degrees(STALL_ALPHA):g}°: {scores.stall.get(k, math.nan):.2f}/rad)')
    for ax in (top, bottom):
        ax.axvline(math.degrees(STALL_ALPHA), color='0.6', lw=0.8, ls='--')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, markerscale=4)
    top.set_ylabel('CL')
    bottom.set_ylabel('∂CL/∂α (1/rad)')
    bottom.set_xlabel('angle of attack α (deg)')
    top.set_title(title or f'{flight.name}: lift curve and its slope', fontsize=10)
    _save(fig, path)


def noise_sweep(factors: Sequence[float],
                values: Mapping[str, Mapping[str, Sequence[float]]], path: PathLike, *,
                title: str = 'Network (solid) and OLS (dashed) against sensor noise') -> None:
    """Errors against the noise factor: ``values[method][metric]`` (one per factor).

    Metrics named 'nrms_<coefficient>' go in the left panel, the others (derivative relative
    errors) in the right one.
    """
    fig = Figure(figsize=(10.0, 4.2), dpi=110)
    left, right = fig.subplots(1, 2)
    colours: dict[str, str] = {}
    for method, style in (('network', '-o'), ('ols', '--s')):
        for metric, series in values[method].items():
            ax = left if metric.startswith('nrms_') else right
            label = metric.removeprefix('nrms_')
            line = ax.plot(factors, series, style, ms=4, lw=1.1,
                           color=colours.get(metric),
                           label=label if method == 'network' else None)
            colours[metric] = line[0].get_color()
    left.set_ylabel('coefficient NRMS (true state)')
    right.set_ylabel(f'median relative error, α < {math.degrees(LINEAR_ALPHA):g}°')
    for ax in (left, right):
        ax.set_xlabel('noise (× realistic)')
        ax.set_yscale('log')
        ax.grid(alpha=0.3, which='both')
        ax.legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    _save(fig, path)


def study_figures(result: StudyResult, folder: PathLike, prefix: str = 'rpv', *,
                  coefficients: Sequence[str] = ('CL', 'Cm')) -> list[Path]:
    """Every figure of one comparison into ``folder``; returns the files written.

    Variants: ``<prefix>_<name>_<coefficient>.png`` for each of ``coefficients`` (default CL and
    Cm: figures 5 and 6), ``_derivatives.png``
    and ``_training.png``, all on the validation flight. With α above
    :data:`~aero_sysid.studies.rpv_study.STALL_ALPHA` on the validation flight (the stall
    comparison), also ``_lift_curve.png``.
    """
    folder = Path(folder)
    check = result.validation
    where = (f'{result.name}: validation on {check.flight.name}, '
             f'trained on {", ".join(result.training)}')
    stem = f'{prefix}_{result.name}'
    files = []
    for coefficient in coefficients:
        files.append(folder / f'{stem}_{coefficient}.png')
        coefficient_history(check, coefficient, files[-1], title=f'{where}\n{coefficient} at '
                            'the true state')
    files.append(folder / f'{stem}_derivatives.png')
    derivative_histories(check, files[-1], title=f'{where}\nderivatives at the true state '
                         f'(median relative error, α < {math.degrees(LINEAR_ALPHA):g}°)')
    files.append(folder / f'{stem}_training.png')
    training_curve(result.fit.report, files[-1], title=f'{result.name}: training on '
                   f'{result.fit.n_samples} samples')
    if check.scores['network'].stall:
        files.append(folder / f'{stem}_lift_curve.png')
        stall_curves(check, files[-1], title=f'{where}\nlift curve and its slope')
    return files
