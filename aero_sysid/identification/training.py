"""Training the identification network: ``fit_model`` (batch) and ``IncrementalTrainer`` (on-line).

Both train an :class:`~aero_sysid.identification.network.EnsembleMLP` on standardised samples:

1. The samples (in time order) are split into training data and ``validation_blocks``
   contiguous held-out blocks spread over the record, with a gap of one residual correlation
   length (at most half a block) on either side used for neither: a random split would put a
   validation sample between two training neighbours with the same turbulence, and the
   network, which can memorise turbulence along the flight path, would validate too well.
2. The linear path starts at the ordinary-least-squares solution and is pulled toward it
   (``linear_decay``); the MLP starts small and is weight-decayed, so it learns only the residual
   the linear model leaves.
3. Adam (full batch, its gradient summed over chunks of rows, or minibatches), early
   stopping on the validation loss per member, then an optional L-BFGS polish kept only where
   it improves validation.
4. The OLS guard: for each coefficient, unless the ensemble's validation loss beats the OLS
   model's by ``guard_z`` standard errors, the network's nonlinear part for that coefficient is
   switched off, leaving OLS (refitted on all samples). Where the aerodynamics are linear the
   network is then OLS, not OLS plus a fit to turbulence; it never loses to OLS on held-out
   data. The roughness guard also hands back a coefficient whose slopes change on the scale
   of the input noise (``roughness_limit``, :func:`slope_roughness`) or flatten where the
   flight sat at trim (``dip_limit``, :func:`trim_dip`): held-out data cannot see that
   failure, since a fit flattened by errors in variables is the better predictor. It does
   not where the network validates far better than least squares (below ``structure_ratio``
   of its RMSE): errors in variables buy a flexible fit only a little, so the network has
   found structure least squares lacks (a kink in the aerodynamics as sharp as the noise),
   and handing it back would bias every slope of that coefficient.
5. The refit: the selected configuration is retrained from the same initial weights on all
   samples (validation blocks and gaps included), each member for its selected number of
   epochs, so the final model — like the OLS it is compared with — uses every sample. A refit
   that moves an output by more than ``REFIT_DRIFT`` of the validated network's departure from
   OLS is not the network the guard validated: with the guard on, the validated network is
   kept instead.

The loss is the sample-weighted mean squared error or, with ``loss='huber'``, the Huber loss with
a threshold of ``huber_delta`` robust residual standard deviations (so rare spikes of tens of σ
pull linearly, not quadratically). Training is seeded and single-threaded, hence deterministic.
"""

from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields, replace
import math
import time
from typing import Any, Callable, Iterator, Mapping, Optional, Sequence

import numpy as np
import torch

from aero_sysid.errors import CheckpointError, ConfigError, TrainingError
from aero_sysid.identification.adam import Adam
from aero_sysid.identification.envelope import Envelope
from aero_sysid.identification.model import AeroModel, ModelConfig, Standardiser
from aero_sysid.identification.network import ACTIVATIONS, EnsembleMLP
from aero_sysid.identification.sample_buffer import CoverageBuffer
from aero_sysid.sampling.samples import CONTROL_INPUTS, NoiseMeter, SampleSet

Progress = Callable[[int, float, float], None]
LOSSES = ('mse', 'huber')
# Rows per forward/backward pass. A step over more rows sums its chunks' gradients, so only one
# chunk's activations are alive (~6 MiB per layer for 3 members of 32 units) however long the
# flight: one pass over 10^5 rows runs from main memory at about 3x the time per row, and its
# autograd graph set the trainer node's peak memory. 4096 rows measured ~20% faster per row
# still, but 8192 keeps every flight of the studies and benchmarks (up to ~6000 samples) in one
# pass, so their models are the same to the last bit as without chunks.
CHUNK_ROWS = 8192
# The refit is kept only while it changes each output's prediction by less than this fraction
# of the validated network's departure from OLS (see _refit_drifted); otherwise the validated
# network itself is the model. Measured on the clean baseline flight, one member, 600 epochs:
# refits that generalised moved 0.13-0.28 of the departure, the one that lost moved 3.2.
REFIT_DRIFT = 0.5
# The roughness guard (see slope_roughness): an output the network kept goes to OLS when one of
# its judged slopes (SLOPE_SIZE) changes across ± one input-noise std by more than this share of
# its RMS size. Measured, the largest judged slope of each output the validation guard kept
# (the noise of the samples before smoothing, times the smoother's gain, where they were
# smoothed): the package's own shipped flights, quick settings, seeds 0-4, at most 0.27
# (CD/elevator, turbulent; CL at most 0.083, Cm 0.032; with the full settings the turbulent CD
# crosses the limit and goes to OLS, NRMS 0.77 -> 0.82); JSBSim development aircraft fitted on
# turbulent flights, seeds 0-2, at most 0.25 (737 Cl/alpha); fitted on calm-air flights, where
# the network's pitch slopes come out flat at trim and wrong on the check flight, CL and Cm
# 0.32-0.68 on pa28, c310, T37 and 737 Cm, but 0.22-0.25 on two of A4's three Cm fits and
# below 0.1 on 737 CL and one A4 CL (those pass). 0.3 lies between 0.27 and 0.32.
ROUGHNESS_LIMIT = 0.3
# Slopes smaller than this RMS (output standard deviations per input standard deviation) are
# not judged: the network's slope of an input the output hardly depends on is noise-sized and
# rough by nature, and says nothing about the slopes that carry the output.
SLOPE_SIZE = 0.05
# Training rows the on-line trainer measures the roughness on (evenly spaced; off-line: all).
# Measured: 5000 rows of 5 inputs, 32x32 x3 members, cost 0.25 s, against the trainer's
# default 0.5 s budget per update; the median over 2048 rows moves by a few %.
ONLINE_ROUGHNESS_ROWS = 2048
# The trim-dip guard (see trim_dip): an output the network kept goes to OLS when one of its
# judged slopes of a state input (not a control) is shallower in the input's central half than
# in the manoeuvres on both sides by more than this share, where that central half spans fewer
# than NARROW_SPREAD noise stds. Measured, the judged dips of the outputs the validation guard
# kept: calm-air JSBSim 737 CL 0.20-0.23 (its CL_alpha 6.9x OLS's error), A4 CL 0.27-0.39 and
# Cm 0.36-0.66 (Cm_alpha 49x), the other calm fits 0.67-0.93 (already rough); turbulent JSBSim
# at most 0.04; the package's own shipped flights, quick settings, seeds 0-4, at most 0. At
# 10 noise stds the posterior mean's slope is within 2 % of the truth across a Gaussian trim.
DIP_LIMIT = 0.15
NARROW_SPREAD = 10.0
# Neither the roughness nor the trim-dip guard hands back an output whose network validates
# below this fraction of OLS's RMSE (see structure_ratio). Measured, the network / OLS
# validation RMSE of every output those guards handed back on the calm-air JSBSim fits (all
# seven development aircraft, seeds 0-2, the network unguarded; errors in variables, its
# slopes wrong on the check flight): 0.73-1.00 (pa28 CL lowest). DHC6's Cl, whose roll table
# is V-shaped in β at its trim α (a kink the network resolves and the noise roughens):
# 0.44-0.46 (its Cl_p̂ 5.7 % off against OLS's 71 %, seed 0). 0.6 lies between.
STRUCTURE_RATIO = 0.6
TAIL_ROWS = 10          # rows beyond each of Tukey's fences for a dip to be measured


@dataclass(frozen=True)
class TrainingConfig:
    """Network architecture and training settings (see the module docstring).

    ``hidden``: hidden-layer widths; ``weight_decay``: L2 weight on the MLP's weight matrices;
    ``linear_decay``: L2 pull of the linear path toward the OLS slopes (standardised units);
    ``max_epochs``: passes over the training data (= optimiser steps when ``batch_size`` is
    None, full batch); ``lbfgs_polish``: L-BFGS iterations after Adam (0 = none);
    ``ensemble``: members K, each from its own seed; ``validation_fraction`` of the samples in
    ``validation_blocks`` contiguous blocks (0 = no validation: no early stopping, no guard);
    ``patience``: epochs without validation improvement before stopping (None = never);
    ``loss``: 'mse' or 'huber'; ``huber_delta``: Huber threshold in robust residual σ (with
    'huber' the outputs are scaled robustly and ``weight_decay`` around 1e-4 is measured to
    work; the default 1e-3 can hold the MLP at its linear start);
    ``guard_ols``: per coefficient, fall back to OLS unless the network validates better by
    ``guard_z`` standard errors of the loss difference; ``mlp_inputs``: the inputs the MLP sees
    (None: all; the others enter through the linear path only, so their derivatives are one
    slope per flight, see :func:`linear_inputs`); ``roughness_limit`` / ``dip_limit``: hand
    a kept coefficient to OLS when a slope it depends on changes across ± one input-noise std
    by more than this share of its size (:func:`slope_roughness`) or is shallower where the
    flight sat than in its tails by more than this share (:func:`trim_dip`; inf: never),
    unless its validation RMSE is below ``structure_ratio`` of OLS's (0: always);
    ``refit``: after selection, retrain on all samples (validation blocks and gaps too), each
    member for its selected epochs.
    """

    hidden: tuple[int, ...] = (32, 32)
    activation: str = 'tanh'
    linear_path: bool = True
    weight_decay: float = 1e-3
    linear_decay: float = 1e-3
    learning_rate: float = 1e-2
    max_epochs: int = 2000
    batch_size: Optional[int] = None
    lbfgs_polish: int = 0
    ensemble: int = 3
    validation_fraction: float = 0.2
    validation_blocks: int = 4
    patience: Optional[int] = 200
    loss: str = 'mse'
    huber_delta: float = 3.0
    guard_ols: bool = True
    guard_z: float = 2.0
    roughness_limit: float = ROUGHNESS_LIMIT
    dip_limit: float = DIP_LIMIT
    structure_ratio: float = STRUCTURE_RATIO
    mlp_inputs: Optional[tuple[str, ...]] = None
    refit: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        """Normalise ``hidden`` to a tuple and check every value; ConfigError names the field."""
        try:
            hidden = tuple(int(h) for h in self.hidden)
        except (TypeError, ValueError):
            raise ConfigError(f'training.hidden must be a list of widths, got {self.hidden!r}')
        object.__setattr__(self, 'hidden', hidden)
        if self.mlp_inputs is not None:
            if isinstance(self.mlp_inputs, str) or not all(
                    isinstance(n, str) for n in self.mlp_inputs):
                raise ConfigError('training.mlp_inputs must be a list of input names, '
                                  f'got {self.mlp_inputs!r}')
            object.__setattr__(self, 'mlp_inputs', tuple(self.mlp_inputs))
        checks = [
            ('hidden', bool(hidden) and min(hidden) >= 1, 'non-empty widths >= 1'),
            ('activation', self.activation in ACTIVATIONS, f'one of {sorted(ACTIVATIONS)}'),
            ('weight_decay', self.weight_decay >= 0, '>= 0'),
            ('linear_decay', self.linear_decay >= 0, '>= 0'),
            ('learning_rate', self.learning_rate > 0, '> 0'),
            ('max_epochs', self.max_epochs >= 0, '>= 0'),
            ('batch_size', self.batch_size is None or self.batch_size >= 1, 'None or >= 1'),
            ('lbfgs_polish', self.lbfgs_polish >= 0, '>= 0'),
            ('ensemble', self.ensemble >= 1, '>= 1'),
            ('validation_fraction', 0 <= self.validation_fraction <= 0.5, 'in [0, 0.5]'),
            ('validation_blocks', self.validation_blocks >= 1, '>= 1'),
            ('patience', self.patience is None or self.patience >= 1, 'None or >= 1'),
            ('loss', self.loss in LOSSES, f'one of {LOSSES}'),
            ('huber_delta', self.huber_delta > 0, '> 0'),
            ('guard_z', self.guard_z >= 0, '>= 0'),
            ('roughness_limit', self.roughness_limit > 0, '> 0 (inf: off)'),
            ('dip_limit', self.dip_limit > 0, '> 0 (inf: off)'),
            ('structure_ratio', 0 <= self.structure_ratio <= 1, 'in [0, 1]'),
        ]
        for name, ok, rule in checks:
            if not ok:
                raise ConfigError(f'training.{name} must be {rule}, got {getattr(self, name)!r}')
        for name in ('weight_decay', 'linear_decay', 'learning_rate', 'huber_delta',
                     'validation_fraction', 'guard_z'):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f'training.{name} must be finite')

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> 'TrainingConfig':
        """A config from a mapping (YAML, ROS parameters); unknown keys raise ConfigError."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f'unknown training parameter(s): {", ".join(unknown)}')
        try:
            return cls(**dict(values))
        except TypeError as exc:
            raise ConfigError(f'training parameters: {exc}') from exc

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        d = asdict(self)
        d['hidden'] = list(self.hidden)
        if self.mlp_inputs is not None:
            d['mlp_inputs'] = list(self.mlp_inputs)
        return d


@dataclass(frozen=True)
class TrainingReport:
    """What a training run did: loss histories (standardised units, member mean) per epoch.

    ``n_samples``: finite samples used; ``n_train`` + ``n_val`` is fewer by the gaps around
    the validation blocks.

    ``validation_rmse`` / ``ols_validation_rmse``: per coefficient, physical units, on the
    held-out blocks, of the selected network before the refit (empty without validation);
    ``fallback_outputs``: coefficients the OLS guard handed back to the linear model;
    ``refitted``: the model was retrained on all samples after selection;
    ``slope_roughness``: per coefficient and input the MLP sees, how much the selected
    network's slope changes across ± one input-noise std, relative to its size
    (:func:`slope_roughness`); ``slope_dip``: the same for how much shallower the slope is
    where the flight sat than in its tails (:func:`trim_dip`); ``rough_outputs``: the
    fallback outputs handed back for either (a judged slope rougher than ``roughness_limit``
    or dipping more than ``dip_limit``), not for validating worse; ``structured_outputs``:
    outputs as rough or dipping that the network kept, validating below ``structure_ratio``
    of OLS's RMSE.
    """

    train_loss: tuple[float, ...]
    val_loss: tuple[float, ...]
    best_epoch: int
    epochs: int
    stopped_early: bool
    wall_time_s: float
    n_samples: int
    n_train: int
    n_val: int
    validation_rmse: dict[str, float] = field(default_factory=dict)
    ols_validation_rmse: dict[str, float] = field(default_factory=dict)
    fallback_outputs: tuple[str, ...] = ()
    refitted: bool = False
    slope_roughness: dict[str, dict[str, float]] = field(default_factory=dict)
    slope_dip: dict[str, dict[str, float]] = field(default_factory=dict)
    rough_outputs: tuple[str, ...] = ()
    structured_outputs: tuple[str, ...] = ()


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch threads, restoring the previous setting after."""
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@dataclass
class _Problem:
    """Standardised training problem (torch float64)."""

    x: torch.Tensor              # (N, n_in)
    y: torch.Tensor              # (N, n_out)
    w: torch.Tensor              # (N,), mean 1 over the training rows
    train: torch.Tensor          # index (n_train,)
    val: torch.Tensor            # index (n_val,)
    slope: torch.Tensor          # OLS (n_out, n_in) on the training rows
    intercept: torch.Tensor      # OLS (n_out,)
    slope_all: torch.Tensor      # OLS on all rows: what the guard falls back to
    intercept_all: torch.Tensor
    delta: Optional[torch.Tensor]  # Huber thresholds (n_out,) or None (MSE)
    linear_inputs: tuple[int, ...] = ()  # inputs the MLP does not see (linear_inputs)


def validation_split(n: int, fraction: float, blocks: int,
                     gap: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, val) of n time-ordered samples: ``blocks`` contiguous validation blocks.

    The record is cut into ``round(blocks / fraction)`` equal chunks and every
    ``1/fraction``-th chunk, starting half a period in, is held out. The ``gap`` samples on
    either side of each validation block are used for neither, so noise correlated over a few
    samples (turbulence) cannot leak from training into validation.
    """
    idx = np.arange(n)
    if fraction <= 0 or n < 4:
        return idx, idx[:0]
    chunks = max(blocks, int(round(blocks / fraction)))
    bounds = np.linspace(0, n, chunks + 1).round().astype(int)
    period = chunks / blocks
    chosen = {int(period * (b + 0.5)) for b in range(blocks)}
    val = np.zeros(n, dtype=bool)
    near = np.zeros(n, dtype=bool)
    for c in chosen:
        val[bounds[c]:bounds[c + 1]] = True
        near[max(0, bounds[c] - gap):bounds[c + 1] + gap] = True
    return idx[~near], idx[val]


def correlation_length(residuals: np.ndarray) -> np.ndarray:
    """Residual correlation lengths, (m,) int, of the columns of residuals (N, m).

    Each is the lag (samples) at which the column's autocorrelation first drops below the
    2/√N noise level; at most N/4.
    """
    n = residuals.shape[0]
    r = residuals - residuals.mean(axis=0)
    # Zero-padded to a power of two >= 2N: the circular correlation is then the linear one,
    # and the transform several times faster than at 2N itself (often with a large prime).
    spectrum = np.fft.rfft(r, 1 << (2 * n - 1).bit_length(), axis=0)
    acf = np.fft.irfft(np.abs(spectrum) ** 2, axis=0)[:max(1, n // 4)]
    acf = acf / np.where(acf[0] > 0, acf[0], 1.0)
    lags = [int(np.argmax(np.abs(col) < 2.0 / np.sqrt(n))) if np.any(np.abs(col) < 2.0 /
            np.sqrt(n)) else len(col) for col in acf.T]
    return np.maximum(1, np.array(lags, dtype=int))


def stable_validation_split(sequence: np.ndarray, fraction: float, block: int,
                            gap: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (train, val) by arrival number, the same for a sample in every later split.

    Arrival numbers are cut into blocks of ``block``; one block in every ``round(1/fraction)``
    is validation, and samples within ``gap`` (< block) of a validation block are neither. On-line
    training needs this: a sample trained on once must never be validated on later.
    """
    idx = np.arange(len(sequence))
    if fraction <= 0:
        return idx, idx[:0]
    period = max(2, int(round(1.0 / fraction)))
    gap = min(int(gap), block - 1)

    def held_out(s: np.ndarray) -> np.ndarray:
        return (s // block) % period == period // 2
    val = held_out(sequence)
    near = val | held_out(np.maximum(sequence - gap, 0)) | held_out(sequence + gap)
    return idx[~near], idx[val]


def _residual_lag(samples: SampleSet) -> int:
    """Correlation length (samples) of the residuals of an OLS fit to all samples."""
    w = _weights(samples)
    x, y = samples.inputs, samples.coefficients
    slope, intercept = _ols(x, y, w)
    scale = np.std(y, axis=0)
    return int(correlation_length((y - intercept - x @ slope.T)
                                  / np.where(scale > 0, scale, 1.0)).max())


def _split(samples: SampleSet, config: TrainingConfig) -> tuple[np.ndarray, np.ndarray]:
    """Training and validation indices of a record.

    The gap is the residual correlation length of an OLS fit to all samples (at most half a
    validation block).
    """
    block = len(samples) * config.validation_fraction / config.validation_blocks
    gap = int(min(_residual_lag(samples), block / 2))
    return validation_split(len(samples), config.validation_fraction,
                            config.validation_blocks, gap)


def _finite(samples: SampleSet) -> SampleSet:
    ok = np.all(np.isfinite(samples.inputs), axis=1) & np.all(np.isfinite(samples.coefficients),
                                                             axis=1)
    if samples.weights is not None:
        ok &= np.isfinite(samples.weights) & (samples.weights >= 0)
    return samples if ok.all() else samples.subset(ok)


def _weights(samples: SampleSet) -> np.ndarray:
    return np.ones(len(samples)) if samples.weights is None else np.asarray(samples.weights)


def _ols(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares y ≈ b + A x; returns A (n_out, n_in), b (n_out,)."""
    sw = np.sqrt(w)[:, None]
    reg = np.column_stack([np.ones(len(x)), x]) * sw
    theta = np.linalg.lstsq(reg, y * sw, rcond=None)[0]               # (1 + n_in, n_out)
    return theta[1:].T, theta[0]


def _problem(samples: SampleSet, train: np.ndarray, val: np.ndarray, in_scaler: Standardiser,
             out_scaler: Standardiser, config: TrainingConfig) -> _Problem:
    x = (samples.inputs - in_scaler.mean) / in_scaler.scale
    y = (samples.coefficients - out_scaler.mean) / out_scaler.scale
    w = _weights(samples)
    w = w / max(float(np.mean(w[train])), 1e-300)
    slope, intercept = _ols(x[train], y[train], w[train])
    slope_all, intercept_all = _ols(x, y, w)
    delta = None
    if config.loss == 'huber':
        resid = y[train] - intercept - x[train] @ slope.T
        mad = np.median(np.abs(resid - np.median(resid, axis=0)), axis=0) * 1.4826
        delta = torch.from_numpy(config.huber_delta * np.maximum(mad, 1e-6))

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float64))
    return _Problem(t(x), t(y), t(w), torch.from_numpy(train), torch.from_numpy(val),
                    t(slope), t(intercept), t(slope_all), t(intercept_all), delta,
                    linear_inputs(samples.input_names, config))


def linear_inputs(input_names: Sequence[str], config: TrainingConfig) -> tuple[int, ...]:
    """Indices of the inputs that enter only through the linear path (``config.mlp_inputs``).

    Without a linear path the MLP sees every input. Names in ``mlp_inputs`` that are not
    inputs are ignored, so one setting serves every axis set.
    """
    if config.mlp_inputs is None or not config.linear_path:
        return ()
    return tuple(i for i, n in enumerate(input_names) if n not in config.mlp_inputs)


def _hide_inputs(net: EnsembleMLP, hidden: Sequence[int], *, grad: bool) -> None:
    """Zero the MLP's first-layer weights (or their gradients) from the ``hidden`` inputs."""
    if not hidden:
        return
    w = net.weights[0]
    with torch.no_grad():
        if grad:
            if w.grad is not None:
                w.grad[:, :, list(hidden)] = 0.0
        else:
            w[:, :, list(hidden)] = 0.0


def _elementwise(r: torch.Tensor, delta: Optional[torch.Tensor]) -> torch.Tensor:
    if delta is None:
        return r * r
    a = r.abs()
    return torch.where(a <= delta, r * r, 2.0 * delta * a - delta * delta)


def _weighted_sum(pred: torch.Tensor, y: torch.Tensor, w: torch.Tensor,
                  delta: Optional[torch.Tensor]) -> torch.Tensor:
    """Weighted sum of the loss per member, (K,), for predictions (K, N, n_out)."""
    return (_elementwise(pred - y, delta).mean(dim=2) * w).sum(dim=1)


def _member_loss(pred: torch.Tensor, y: torch.Tensor, w: torch.Tensor,
                 delta: Optional[torch.Tensor]) -> torch.Tensor:
    """Weighted mean loss per member, (K,), for predictions (K, N, n_out)."""
    return _weighted_sum(pred, y, w, delta) / w.sum()


def _chunks(n: int) -> Iterator[slice]:
    """Slices of at most CHUNK_ROWS covering n rows (one empty slice for none)."""
    return (slice(s, min(n, s + CHUNK_ROWS)) for s in range(0, max(n, 1), CHUNK_ROWS))


def _loss_backward(net: EnsembleMLP, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor,
                   delta: Optional[torch.Tensor],
                   penalty: Callable[[], torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Accumulate the gradient of the members' summed mean loss over rows x, plus ``penalty()``.

    Chunk by chunk (:data:`CHUNK_ROWS`), into the parameters' ``.grad``: the gradient of one
    pass over all rows up to rounding, and exactly that for one chunk (the penalty joins the
    last chunk's graph as it joined the single pass's). Returns the weighted mean loss per
    member, (K,), detached, and the penalty's value.
    """
    total_w = w.sum()
    loss = torch.zeros(net.members, dtype=torch.float64)
    chunks = list(_chunks(len(x)))
    for c in chunks[:-1]:
        part = _weighted_sum(net(x[c]), y[c], w[c], delta) / total_w
        part.sum().backward()
        loss += part.detach()
    part = _weighted_sum(net(x[chunks[-1]]), y[chunks[-1]], w[chunks[-1]], delta) / total_w
    extra = penalty()
    (part.sum() + extra).backward()
    return loss + part.detach(), extra.detach()


def _evaluate_loss(net: EnsembleMLP, x: torch.Tensor, y: torch.Tensor, w: torch.Tensor,
                   delta: Optional[torch.Tensor]) -> torch.Tensor:
    """Weighted mean loss per member, (K,), over rows x, chunk by chunk, without gradients."""
    with torch.no_grad():
        total = torch.zeros(net.members, dtype=torch.float64)
        for c in _chunks(len(x)):
            total += _weighted_sum(net(x[c]), y[c], w[c], delta)
        return total / w.sum()


def _mean_prediction(net: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """The members' mean prediction (N, n_out) at rows x, chunk by chunk, without gradients."""
    with torch.no_grad():
        return torch.cat([net(x[c]).mean(dim=0) for c in _chunks(len(x))])


def _penalty(net: EnsembleMLP, config: TrainingConfig, slope: torch.Tensor) -> torch.Tensor:
    total = torch.zeros((), dtype=torch.float64)
    for wt in net.mlp_weights():
        total = total + config.weight_decay * (wt * wt).sum()
    if net.linear_path and config.linear_decay > 0:
        d = net.linear - slope
        total = total + config.linear_decay * (d * d).sum()
    return total


@dataclass
class _Run:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0
    stopped_early: bool = False
    member_best: Optional[torch.Tensor] = None   # (K,) epoch of each member's kept weights
    polished: Optional[torch.Tensor] = None      # (K,) bool, L-BFGS result kept


def _train(net: EnsembleMLP, prob: _Problem, config: TrainingConfig, *,
           deadline: Optional[float], progress: Optional[Progress],
           generator: torch.Generator, stop_at: Optional[torch.Tensor] = None,
           polish: Optional[torch.Tensor] = None) -> _Run:
    """Adam with per-member early stopping, then optional L-BFGS; leaves the best weights.

    With ``stop_at`` (K,) epochs (the refit on all samples) there is no validation: member k
    keeps its weights from epoch ``stop_at[k]`` (0 = as initialised), and the L-BFGS result
    only where ``polish`` (K,) is True.
    """
    run = _Run()
    _hide_inputs(net, prob.linear_inputs, grad=False)
    params = list(net.parameters())
    xt, yt, wt = prob.x[prob.train], prob.y[prob.train], prob.w[prob.train]
    xv, yv, wv = prob.x[prob.val], prob.y[prob.val], prob.w[prob.val]
    has_val = len(prob.val) > 0 and stop_at is None
    k = net.members
    best = [p.detach().clone() for p in params]
    best_val = torch.full((k,), math.inf, dtype=torch.float64)
    member_best = torch.zeros(k, dtype=torch.long)
    stale = torch.zeros(k, dtype=torch.long)
    opt = Adam(params, lr=config.learning_rate)
    n = len(xt)
    batch = n if config.batch_size is None else min(config.batch_size, n)
    epochs = config.max_epochs if stop_at is None else int(stop_at.max())

    def step(xb: torch.Tensor, yb: torch.Tensor, wb: torch.Tensor) -> float:
        """One Adam step on rows xb; their mean training loss over the members."""
        opt.zero_grad()
        loss, _ = _loss_backward(net, xb, yb, wb, prob.delta,
                                 lambda: _penalty(net, config, prob.slope))
        _hide_inputs(net, prob.linear_inputs, grad=True)
        opt.step()
        return float(loss.mean())

    def keep(members: torch.Tensor, epoch: int) -> None:
        for b, p in zip(best, params):
            b[members] = p.detach()[members]
        member_best[members] = epoch

    def validate(epoch: int) -> torch.Tensor:
        val = _evaluate_loss(net, xv, yv, wv, prob.delta)
        with torch.no_grad():
            better = val < best_val
            if bool(better.any()):
                keep(better, epoch)
                best_val[better] = val[better]
                run.best_epoch = epoch
            stale[better] = 0
            stale[~better] += 1
        return val

    if has_val:
        validate(0)                    # the initial (OLS or warm-start) weights may be best
    for epoch in range(1, epochs + 1):
        if batch == n:
            train_loss = step(xt, yt, wt)
        else:
            perm = torch.randperm(n, generator=generator)
            losses = []
            for s in range(0, n, batch):
                i = perm[s:s + batch]
                losses.append(step(xt[i], yt[i], wt[i]) * len(i))
            train_loss = sum(losses) / n
        val_loss = float(validate(epoch).mean()) if has_val else math.nan
        if stop_at is not None:
            keep(stop_at == epoch, epoch)
        run.train_loss.append(train_loss)
        run.val_loss.append(val_loss)
        if progress is not None:
            progress(epoch, train_loss, val_loss)
        if has_val and config.patience is not None and bool((stale >= config.patience).all()):
            run.stopped_early = True
            break
        if deadline is not None and time.perf_counter() > deadline:
            break
    if has_val or stop_at is not None:
        _restore(params, best)
    else:
        member_best[:] = len(run.train_loss)
        run.best_epoch = len(run.train_loss)
    run.member_best = member_best
    run.polished = torch.zeros(k, dtype=torch.bool)
    wanted = config.lbfgs_polish > 0 and (polish is None or bool(polish.any()))
    if wanted and (deadline is None or time.perf_counter() < deadline):
        _polish(net, prob, config, params)
        if has_val:
            run.polished = _evaluate_loss(net, xv, yv, wv, prob.delta) < best_val
        else:
            run.polished = (torch.ones(k, dtype=torch.bool) if polish is None
                            else polish.clone())
        with torch.no_grad():
            for p, b in zip(params, best):
                p[~run.polished] = b[~run.polished]
    return run


def _restore(params: list[torch.nn.Parameter], values: list[torch.Tensor]) -> None:
    with torch.no_grad():
        for p, v in zip(params, values):
            p.copy_(v)


def _polish(net: EnsembleMLP, prob: _Problem, config: TrainingConfig,
            params: list[torch.nn.Parameter]) -> None:
    """L-BFGS on the full training objective (undone if it diverges)."""
    xt, yt, wt = prob.x[prob.train], prob.y[prob.train], prob.w[prob.train]
    opt = torch.optim.LBFGS(params, max_iter=config.lbfgs_polish, history_size=20,
                            tolerance_grad=1e-12, tolerance_change=1e-15,
                            line_search_fn='strong_wolfe')

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss, penalty = _loss_backward(net, xt, yt, wt, prob.delta,
                                       lambda: _penalty(net, config, prob.slope))
        _hide_inputs(net, prob.linear_inputs, grad=True)
        return loss.sum() + penalty
    start = [p.detach().clone() for p in params]
    opt.step(closure)
    if not all(bool(torch.isfinite(p).all()) for p in params):
        _restore(params, start)


def _guard(net: EnsembleMLP, prob: _Problem, out_scaler: Standardiser,
           names: Sequence[str], config: TrainingConfig) -> tuple[dict, dict, list[int]]:
    """The OLS guard: validation RMSE of network and OLS, and the outputs that go to OLS.

    An output goes back to OLS unless the network's validation loss is lower than the OLS
    model's (fitted to the same training rows) by more than ``guard_z`` standard errors of the
    noise in that difference (:func:`_noise_standard_error`; correlated turbulence is accounted
    for). The returned network RMSE is after the fallback.
    """
    if len(prob.val) == 0:
        return {}, {}, []
    xv, yv, wv = prob.x[prob.val], prob.y[prob.val], prob.w[prob.val]
    pred = _mean_prediction(net, xv)                                  # (N, n_out)
    with torch.no_grad():
        ols = prob.intercept + xv @ prob.slope.T
        diff = (_elementwise(pred - yv, prob.delta)
                - _elementwise(ols - yv, prob.delta)) * wv[:, None]  # (N, n_out)
        mean = (diff.sum(dim=0) / wv.sum()).numpy()
        a = ((pred - ols) * wv[:, None] / wv.sum()).numpy()
        se = [_noise_standard_error(a[:, j], (yv - pred)[:, j].numpy())
              for j in range(len(names))]
    # Without a linear path the network cannot represent OLS exactly: report only.
    guard = config.guard_ols and net.linear_path
    lose = [j for j in range(len(names)) if guard and not mean[j] < -config.guard_z * se[j]]
    pred = pred.clone()
    pred[:, lose] = ols[:, lose]

    def rmse(p: torch.Tensor) -> dict[str, float]:
        e = ((p - yv) ** 2 * wv[:, None]).sum(dim=0) / wv.sum()
        return {n: float(v) for n, v in zip(names, e.sqrt().numpy() * out_scaler.scale)}
    return rmse(pred), rmse(ols), lose


def slope_roughness(model: AeroModel, inputs: np.ndarray, noise_std: np.ndarray,
                    linear: Sequence[int], *, slopes: Optional[np.ndarray] = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """How much each slope changes across ± one input-noise std, and how large it is.

    For ``model``'s members' mean and σ_j = ``noise_std[j]`` (the inputs' units), returns
    ``roughness`` (n_out, n_in): the median over the rows ``inputs`` (N, n_in) of
    |∂f_k/∂x_j(x + σ_j e_j) − ∂f_k/∂x_j(x − σ_j e_j)| over the RMS of ∂f_k/∂x_j at the rows,
    and that RMS in output standard deviations per input standard deviation (the model's
    scalers), ``size`` (n_out, n_in). The slopes are the model's forward-mode Jacobians.
    Inputs the MLP does not see (``linear``) or without measured noise, and slopes that are
    zero at every row, have roughness 0. A slope that varies on the scale of its input's noise
    is one the data cannot resolve: the noise blurs every feature narrower than σ, and what a
    flexible fit puts there is the shape of the posterior mean of a noisy input (flat where the
    flight sat at trim, steep in its tails), not the aerodynamics. ``slopes``: the model's
    Jacobians (N, n_out, n_in) at ``inputs`` where the caller has them (None: evaluated here).
    """
    x = np.asarray(inputs, dtype=float)
    n_in, n_out = x.shape[1], len(model.output_names)
    roughness, size = np.zeros((n_out, n_in)), np.zeros((n_out, n_in))
    if slopes is None:
        slopes = model.evaluate(x)[1]                                 # (N, n_out, n_in)
    scale = (model.config.input_scaler.scale[None, :]
             / model.config.output_scaler.scale[:, None])             # (n_out, n_in)
    for j in range(n_in):
        if j in linear or not noise_std[j] > 0:
            continue
        shift = np.zeros(n_in)
        shift[j] = noise_std[j]
        change = np.median(np.abs(model.evaluate(x + shift)[1][:, :, j]
                                  - model.evaluate(x - shift)[1][:, :, j]), axis=0)
        rms = np.sqrt(np.mean(slopes[:, :, j] ** 2, axis=0))
        roughness[:, j] = np.where(rms > 0, change / np.where(rms > 0, rms, 1.0), 0.0)
        size[:, j] = rms * scale[:, j]
    return roughness, size


def trim_dip(slopes: np.ndarray, inputs: np.ndarray, noise_std: np.ndarray,
             linear: Sequence[int]) -> np.ndarray:
    """How much shallower each slope is where the flight sat than in its manoeuvres.

    ``slopes`` (N, n_out, n_in): ∂f_k/∂x_j at the rows ``inputs`` (N, n_in); ``noise_std``
    (n_in,) in the inputs' units. Returns (n_out, n_in): for an input whose central half
    (inter-quartile range) spans fewer than :data:`NARROW_SPREAD` noise stds, 1 − m_c / m_t,
    with m_c the median slope over the rows in the central half and m_t the median over the
    rows beyond Tukey's fences (1.5 inter-quartile ranges outside the quartiles; the
    manoeuvres), on the side where it is smaller in magnitude. It is 0 for wider inputs,
    inputs in ``linear`` or without measured noise, with fewer than :data:`TAIL_ROWS` rows
    beyond either fence (a slope that grows toward one side only, like drag's with lift, is
    not a dip), and where the central and the sides' slopes differ in sign (errors in
    variables shrink a slope; they do not turn it round).

    A flexible fit to a noisy input that sat at trim learns the posterior mean
    E[f | measured x], whose slope is the true one times 1 + σ² (log p)″ (Tweedie's formula, p
    the measured density): shallowest where the data are densest, right in the manoeuvres. A
    real change of slope does not know where the flight trimmed.
    """
    s = np.asarray(slopes, dtype=float)
    x = np.asarray(inputs, dtype=float)
    dip = np.zeros(s.shape[1:])
    for j in range(x.shape[1]):
        q1, q3 = np.percentile(x[:, j], [25, 75])
        if j in linear or not noise_std[j] > 0 or q3 - q1 >= NARROW_SPREAD * noise_std[j]:
            continue
        low, high = x[:, j] < q1 - 1.5 * (q3 - q1), x[:, j] > q3 + 1.5 * (q3 - q1)
        if min(np.count_nonzero(low), np.count_nonzero(high)) < TAIL_ROWS:
            continue
        t_lo, t_hi = (np.median(s[rows, :, j], axis=0) for rows in (low, high))
        m_t = np.where(np.abs(t_lo) < np.abs(t_hi), t_lo, t_hi)
        m_c = np.median(s[(x[:, j] >= q1) & (x[:, j] <= q3), :, j], axis=0)
        same = (np.sign(m_c) == np.sign(t_lo)) & (np.sign(m_c) == np.sign(t_hi)) & (m_t != 0)
        dip[:, j] = np.where(same, 1.0 - m_c / np.where(same, m_t, 1.0), 0.0)
    return dip


def _slope_guard(net: EnsembleMLP, prob: _Problem, noise_std: np.ndarray,
                 samples: SampleSet, scalers: tuple[Standardiser, Standardiser],
                 config: TrainingConfig, lose: Sequence[int], *,
                 rows: Optional[int]) -> tuple[dict[str, dict[str, dict[str, float]]],
                                               list[int]]:
    """The slopes' roughness and trim dip, and the kept outputs whose slopes are unresolved.

    An output the OLS guard kept is unresolved when a slope of size at least
    :data:`SLOPE_SIZE` has roughness above ``config.roughness_limit`` (:func:`slope_roughness`)
    or a dip above ``config.dip_limit`` (:func:`trim_dip`), of a state input only: a
    control's excursions are steps flown at other speeds, not brief pulls at the trim
    condition (the RPV's throttle slope depends on speed through the propwash, dip up to 0.71
    on its stall flights); ``noise_std`` in the inputs' units.
    Returns ``{'roughness' | 'dip': {coefficient: {input: value}}}`` (the inputs the MLP sees)
    and those outputs. Off with the OLS guard and without a linear path. ``rows``: measure on
    at most this many evenly spaced training rows (None: all).
    """
    train = prob.train.numpy()
    if rows is not None and len(train) > rows:
        train = train[::-(-len(train) // rows)]
    model = _build(net, samples, *scalers, config, 0, {})
    x = samples.inputs[train]
    slopes = model.evaluate(x)[1]
    rough, size = slope_roughness(model, x, noise_std, prob.linear_inputs, slopes=slopes)
    controls = [j for j, n in enumerate(samples.input_names) if n in CONTROL_INPUTS]
    dip = trim_dip(slopes, x, noise_std, [*prob.linear_inputs, *controls])
    measured = {name: {c: {n: float(v[k, j]) for j, n in enumerate(samples.input_names)
                           if j not in prob.linear_inputs}
                       for k, c in enumerate(samples.coefficient_names)}
                for name, v in (('roughness', rough), ('dip', dip))}
    if not (config.guard_ols and net.linear_path):
        return measured, []
    judged = size >= SLOPE_SIZE
    over = ((np.where(judged, rough, 0.0) > config.roughness_limit)
            | (np.where(judged, dip, 0.0) > config.dip_limit))
    return measured, [k for k in range(net.n_outputs) if k not in lose and bool(over[k].any())]


def _fall_back(net: EnsembleMLP, outputs: Sequence[int], slope: torch.Tensor,
               intercept: torch.Tensor) -> None:
    """Make the network exactly the linear model (slope, intercept) for these outputs.

    Without a linear path only the intercept is set (the guard never hands such outputs back).
    """
    with torch.no_grad():
        for j in outputs:
            net.weights[-1][:, j, :] = 0.0
            net.biases[-1][:, j] = intercept[j]
            if net.linear_path:
                net.linear[:, j, :] = slope[j]


def _noise_standard_error(a: np.ndarray, noise: np.ndarray) -> float:
    """Standard error of Σ_i 2 a_i ε_i for noise ε with the autocorrelation of ``noise``.

    With y = f + ε, the loss difference of two models is Σ w_i (m_i² − o_i²) − 2 Σ a_i ε_i
    (a = weighted difference of their predictions): the first sum is the real difference in
    accuracy, the second is noise. Its variance, 4 Σ_ij a_i a_j R_ε(i − j), is summed over
    lags up to twice the noise correlation length, the coloured-noise formula of the OLS
    standard errors.
    """
    n = len(a)
    lag = int(min(n // 4, 2 * correlation_length(noise[:, None])[0]))
    e = noise - noise.mean()
    var = 0.0
    for k in range(lag + 1):
        r = float(e[:n - k] @ e[k:]) / n
        s = float(a[:n - k] @ a[k:])
        var += (1.0 if k == 0 else 2.0) * r * s
    return 2.0 * math.sqrt(max(var, 0.0))


def _ensemble_val_loss(net: EnsembleMLP, prob: _Problem) -> float:
    """Validation loss of the members' mean prediction."""
    pred = _mean_prediction(net, prob.x[prob.val]).unsqueeze(0)
    return float(_member_loss(pred, prob.y[prob.val], prob.w[prob.val], prob.delta)[0])


def _build(net: EnsembleMLP, samples: SampleSet, in_scaler: Standardiser,
           out_scaler: Standardiser, config: TrainingConfig, version: int,
           metadata: dict[str, Any]) -> AeroModel:
    cfg = ModelConfig(input_names=samples.input_names, output_names=samples.coefficient_names,
                      hidden=config.hidden, activation=config.activation,
                      linear_path=config.linear_path, members=config.ensemble,
                      input_scaler=in_scaler, output_scaler=out_scaler,
                      envelope=Envelope.from_inputs(samples.inputs, samples.input_names),
                      version=version, metadata=metadata)
    return AeroModel(cfg, {k: v.detach().clone() for k, v in net.state_dict().items()})


def _new_network(n_in: int, n_out: int, config: TrainingConfig,
                 generator: torch.Generator) -> EnsembleMLP:
    """A new ensemble whose MLP outputs start at zero (so it is its linear path)."""
    return EnsembleMLP(n_in, n_out, config.hidden, activation=config.activation,
                       linear_path=config.linear_path, members=config.ensemble,
                       generator=generator, output_init_scale=0.0)


def _linear_only(net: EnsembleMLP) -> list[int]:
    """Outputs whose MLP output weights are all zero in every member."""
    w = net.weights[-1].detach()                                      # (K, n_out, h_L)
    return [j for j in range(net.n_outputs) if not bool(w[:, j, :].any())]


@dataclass
class _Fit:
    net: EnsembleMLP
    run: _Run
    val_rmse: dict[str, float]
    ols_rmse: dict[str, float]
    fallback: tuple[str, ...]
    val_loss: float              # members' mean prediction, after the guard (NaN: no val)
    refitted: bool
    slopes: dict[str, dict[str, dict[str, float]]]    # _slope_guard's measures
    rough: tuple[str, ...]
    structured: tuple[str, ...]    # unresolved slopes, kept: validates below structure_ratio


def _fit(samples: SampleSet, prob: _Problem, in_scaler: Standardiser,
         out_scaler: Standardiser, config: TrainingConfig, *, noise: np.ndarray,
         warm: Optional[Mapping[str, torch.Tensor]], generator: torch.Generator,
         deadline: Optional[float], progress: Optional[Progress]) -> _Fit:
    """Select (train with validation, guard), then refit on all samples.

    ``warm``: weights to start from (standardised for these scalers); None: a new network at
    the OLS solution. The refit restarts from the same initial weights on every sample and
    stops each member at its selected epoch; outputs the guard handed back are set to the OLS
    fit on all samples.
    """
    n_in, n_out = len(samples.input_names), len(samples.coefficient_names)
    if warm is None:
        net = _new_network(n_in, n_out, config, generator)
    else:
        net = _network(n_in, n_out, config, warm)
    # Outputs that are purely linear (all of a new network; those the guard handed to OLS in
    # a warm start) start from this data's OLS solution.
    linear_only = _linear_only(net)
    _fall_back(net, linear_only, prob.slope, prob.intercept)
    initial = {k: v.detach().clone() for k, v in net.state_dict().items()}
    run = _train(net, prob, config, deadline=deadline, progress=progress, generator=generator)
    val_rmse, ols_rmse, lose = _guard(net, prob, out_scaler, samples.coefficient_names, config)
    slopes, unresolved = _slope_guard(net, prob, np.sqrt(noise), samples,
                                      (in_scaler, out_scaler), config, lose,
                                      rows=None if deadline is None else ONLINE_ROUGHNESS_ROWS)
    names = samples.coefficient_names
    structured = [k for k in unresolved if names[k] in val_rmse
                  and val_rmse[names[k]] < config.structure_ratio * ols_rmse[names[k]]]
    rough = [k for k in unresolved if k not in structured]
    val_rmse.update({names[k]: ols_rmse[names[k]] for k in rough if names[k] in ols_rmse})
    lose = sorted(set(lose) | set(rough))
    _fall_back(net, lose, prob.slope_all, prob.intercept_all)
    val_loss = _ensemble_val_loss(net, prob) if len(prob.val) else math.nan
    refit = (config.refit and len(prob.val) > 0
             and (deadline is None or time.perf_counter() < deadline))
    if refit:
        every = np.arange(len(samples))
        prob_all = _problem(samples, every, every[:0], in_scaler, out_scaler, config)
        selected = net
        net = _network(n_in, n_out, config, initial)
        _fall_back(net, linear_only, prob_all.slope, prob_all.intercept)
        _train(net, prob_all, config, deadline=None, progress=None, generator=generator,
               stop_at=run.member_best, polish=run.polished)
        _fall_back(net, lose, prob_all.slope, prob_all.intercept)
        if config.guard_ols and net.linear_path and _refit_drifted(selected, net, prob):
            net, refit = selected, False
    return _Fit(net, run, val_rmse, ols_rmse, tuple(names[j] for j in lose), val_loss, refit,
                slopes, tuple(names[k] for k in rough), tuple(names[k] for k in structured))


def _refit_drifted(selected: EnsembleMLP, refitted: EnsembleMLP, prob: _Problem) -> bool:
    """True when the refit is not the network the guard validated, for some output.

    The refit retrains from the same initial weights on more rows; with few members its Adam
    path can end at another function, which no held-out row has checked (measured: CL 3.6x
    worse than OLS on the validation flight after a refit whose selected network beat OLS 2x).
    An output's refit counts as validated while its weighted RMS change over all rows stays
    below :data:`REFIT_DRIFT` × the selected network's RMS departure from OLS (training-row
    fit) there; outputs that are OLS in both networks never drift.
    """
    before, after = _mean_prediction(selected, prob.x), _mean_prediction(refitted, prob.x)
    with torch.no_grad():
        ols = prob.intercept + prob.x @ prob.slope.T
        w = prob.w[:, None] / prob.w.sum()
        moved = ((after - before) ** 2 * w).sum(dim=0).sqrt()
        departure = ((before - ols) ** 2 * w).sum(dim=0).sqrt()
    return bool((moved > REFIT_DRIFT * departure).any())


def _network(n_in: int, n_out: int, config: TrainingConfig,
             state: Mapping[str, torch.Tensor]) -> EnsembleMLP:
    net = EnsembleMLP(n_in, n_out, config.hidden, activation=config.activation,
                      linear_path=config.linear_path, members=config.ensemble,
                      generator=torch.Generator().manual_seed(0))
    net.load_state_dict(dict(state), strict=True)
    return net


def _check_samples(samples: SampleSet, minimum: int) -> SampleSet:
    clean = _finite(samples)
    if len(clean) < minimum:
        raise TrainingError(f'training needs at least {minimum} finite samples, got '
                             f'{len(clean)} (of {len(samples)})')
    if clean.weights is not None and not np.sum(clean.weights) > 0:
        raise TrainingError('training samples have no positive weight')
    return clean


def _prepare(samples: SampleSet, config: TrainingConfig,
             split: tuple[np.ndarray, np.ndarray]) -> tuple[_Problem, Standardiser,
                                                           Standardiser]:
    train, val = split
    w = _weights(samples)
    in_scaler = Standardiser.fit(samples.inputs[train], w[train])
    # With the Huber loss (spiky labels) the output scale is robust: spikes must not shrink
    # the signal in standard units below what the weight decay lets the MLP fit.
    out_scaler = Standardiser.fit(samples.coefficients[train], w[train],
                                  robust=config.loss == 'huber')
    return _problem(samples, train, val, in_scaler, out_scaler, config), in_scaler, out_scaler


def _report(fit: _Fit, prob: _Problem, n_samples: int, start: float) -> TrainingReport:
    run = fit.run
    return TrainingReport(tuple(run.train_loss), tuple(run.val_loss), run.best_epoch,
                          len(run.train_loss), run.stopped_early, time.perf_counter() - start,
                          n_samples, len(prob.train), len(prob.val), fit.val_rmse,
                          fit.ols_rmse, fit.fallback, fit.refitted,
                          fit.slopes['roughness'], fit.slopes['dip'], fit.rough,
                          fit.structured)


def _metadata(config: TrainingConfig, report: TrainingReport) -> dict[str, Any]:
    """The deterministic part of the report, stored in the model (no wall time)."""
    return {'training': config.to_dict(), 'n_samples': report.n_samples,
            'n_train': report.n_train, 'n_val': report.n_val, 'epochs': report.epochs,
            'best_epoch': report.best_epoch, 'refitted': report.refitted,
            'validation_rmse': report.validation_rmse,
            'ols_validation_rmse': report.ols_validation_rmse,
            'fallback_outputs': list(report.fallback_outputs),
            'slope_roughness': report.slope_roughness,
            'slope_dip': report.slope_dip,
            'rough_outputs': list(report.rough_outputs),
            'structured_outputs': list(report.structured_outputs)}


def fit_model(samples: SampleSet, config: TrainingConfig, *,
              progress: Optional[Progress] = None,
              validation: Optional[SampleSet] = None) -> tuple[AeroModel, TrainingReport]:
    """Train a model on all inputs and coefficients of ``samples`` (time-ordered).

    ``progress(epoch, train_loss, val_loss)`` is called after every epoch of the selection run
    (val_loss NaN without validation). Rows with a non-finite value are dropped.

    ``validation``: a separate record (e.g. another flight; its inputs and coefficients are
    selected by name) that replaces the validation blocks: every sample of ``samples`` is
    trained on, early stopping and the OLS guard judge on ``validation``, the guard falls back
    to the OLS fit of ``samples`` alone, and there is no refit (``config.validation_blocks``,
    ``validation_fraction`` and ``refit`` are then unused).

    Raises:
        TrainingError: fewer finite samples than the model has linear parameters + 2.

    """
    start = time.perf_counter()
    samples = _check_samples(samples, len(samples.input_names) + 3)
    with torch_threads(1):
        generator = torch.Generator().manual_seed(config.seed)
        if validation is None:
            prob, in_scaler, out_scaler = _prepare(samples, config, _split(samples, config))
            fit = _fit(samples, prob, in_scaler, out_scaler, config,
                       noise=samples.noise_variance(), warm=None,
                       generator=generator, deadline=None, progress=progress)
        else:
            held = _check_samples(validation.select(samples.input_names,
                                                    samples.coefficient_names), 1)
            joined = SampleSet.concatenate([samples, held])
            index = np.arange(len(joined))
            prob, in_scaler, out_scaler = _prepare(joined, config, (index[:len(samples)],
                                                                    index[len(samples):]))
            prob.slope_all, prob.intercept_all = prob.slope, prob.intercept
            fit = _fit(joined, prob, in_scaler, out_scaler, replace(config, refit=False),
                       noise=samples.noise_variance(), warm=None, generator=generator,
                       deadline=None, progress=progress)
    report = _report(fit, prob, len(samples), start)
    model = _build(fit.net, samples, in_scaler, out_scaler, config, 0,
                   _metadata(config, report))
    return model, report


def online_config(config: TrainingConfig) -> TrainingConfig:
    """``config`` as the on-line trainer runs it: no refit, no L-BFGS.

    No refit: validation samples must stay unseen by every later warm start. No L-BFGS:
    ``torch.optim`` imports ``torch._dynamo`` (about 70 MiB) into the trainer node.

    Raises:
        ConfigError: ``lbfgs_polish`` is not 0.
    """
    if config.lbfgs_polish:
        raise ConfigError('training.lbfgs_polish: the on-line trainer does not polish with '
                          'L-BFGS (its import costs ~70 MiB); use aero-sysid fit')
    return replace(config, refit=False)


class IncrementalTrainer:
    """On-line training for the trainer node: buffer samples, retrain within a time budget.

    ``add`` stores samples in a :class:`~aero_sysid.identification.sample_buffer.CoverageBuffer` of
    ``buffer_size`` (bounded; thins crowded envelope cells first). ``update(budget)`` retrains,
    warm-started from the current model (re-expressed for the buffer's new scalers, so the warm
    start is exact), for at most ``time_budget_s`` seconds of optimisation, and returns the new
    model — version one above the current — if it validates better than the current model on the
    same held-out blocks, else None. Validation blocks are ``validation_block`` samples of
    arrival order (:func:`stable_validation_split`), so a sample is validation data for life
    and no warm start has seen it; hence also no refit on-line (``config.refit`` is ignored).
    """

    def __init__(self, config: TrainingConfig, input_names: Sequence[str],
                 output_names: Sequence[str], buffer_size: int = 20000, *,
                 validation_block: int = 250) -> None:
        if validation_block < 2:
            raise ConfigError(f'validation_block must be >= 2 samples, got {validation_block}')
        self.config = config
        self.validation_block = int(validation_block)
        self.input_names = tuple(input_names)
        self.output_names = tuple(output_names)
        self.buffer = CoverageBuffer(buffer_size, len(self.input_names), len(self.output_names))
        self._noise = NoiseMeter(len(self.input_names), buffer_size)
        self._model: Optional[AeroModel] = None
        self._generator = torch.Generator().manual_seed(config.seed)
        self.last_report: Optional[TrainingReport] = None

    @property
    def config(self) -> TrainingConfig:
        """The training settings of the next update (``refit`` always False)."""
        return self._config

    @config.setter
    def config(self, config: TrainingConfig) -> None:
        self._config = online_config(config)

    @property
    def model(self) -> Optional[AeroModel]:
        """The current model (None before the first successful update or load)."""
        return self._model

    def load(self, model: AeroModel) -> None:
        """Resume from ``model`` (e.g. a checkpoint); its architecture must match the config.

        Raises:
            CheckpointError: other inputs, outputs or architecture than this trainer's.

        """
        cfg, mine = model.config, self.config
        if cfg.input_names != self.input_names or cfg.output_names != self.output_names:
            raise CheckpointError(
                f'model maps {", ".join(cfg.input_names)} -> {", ".join(cfg.output_names)}; '
                f'the trainer expects {", ".join(self.input_names)} -> '
                f'{", ".join(self.output_names)}')
        theirs = (cfg.hidden, cfg.activation, cfg.linear_path, cfg.members)
        ours = (mine.hidden, mine.activation, mine.linear_path, mine.ensemble)
        if theirs != ours:
            raise CheckpointError(f'model architecture (hidden, activation, linear path, '
                                  f'members) {theirs} differs from the trainer config {ours}')
        self._model = model

    def add(self, samples: SampleSet) -> int:
        """Buffer the finite rows of ``samples`` (selected by name); returns how many."""
        s = _finite(samples.select(self.input_names, self.output_names))
        if len(s):
            self.buffer.add(s.stamps, s.inputs, s.coefficients, s.weights)
            self._noise.add(s.inputs)
        return len(s)

    def ready(self, min_samples: int) -> bool:
        """True when at least ``min_samples`` samples are buffered."""
        return len(self.buffer) >= max(int(min_samples), len(self.input_names) + 3)

    def samples(self) -> SampleSet:
        """The buffered samples, in arrival order, with the noise measured on their stream."""
        stamps, x, y, w, _ = self.buffer.arrays()
        return SampleSet(stamps, x, y, self.input_names, self.output_names, w,
                         input_noise=self._noise.variance())

    def update(self, time_budget_s: float) -> Optional[AeroModel]:
        """Retrain for at most ``time_budget_s`` s; the improved model, or None.

        None when fewer than n_in + 3 samples are buffered or the retrained network does not
        validate better than the current model.
        """
        if not self.ready(0):
            return None
        start = time.perf_counter()
        config = self.config
        stamps, x, y, w, sequence = self.buffer.arrays()
        samples = SampleSet(stamps, x, y, self.input_names, self.output_names, w,
                            input_noise=self._noise.variance())
        current = self._model
        with torch_threads(1):
            gap = min(_residual_lag(samples), self.validation_block // 2)
            split = stable_validation_split(sequence, config.validation_fraction,
                                            self.validation_block, gap)
            prob, in_scaler, out_scaler = _prepare(samples, config, split)
            warm = (None if current is None
                    else current.rescaled_state(in_scaler, out_scaler))
            fit = _fit(samples, prob, in_scaler, out_scaler, config,
                       noise=samples.noise_variance(), warm=warm,
                       generator=self._generator, deadline=start + time_budget_s,
                       progress=None)
            if warm is not None and len(prob.val):
                before = _ensemble_val_loss(_network(len(self.input_names),
                                                     len(self.output_names), config, warm),
                                            prob)
                if not fit.val_loss < before:
                    return None
        self.last_report = _report(fit, prob, len(samples), start)
        version = 1 if current is None else current.version + 1
        self._model = _build(fit.net, samples, in_scaler, out_scaler, config, version,
                             _metadata(config, self.last_report))
        return self._model
