"""The paper's RPV study (section 4.2): the network against OLS against the simulator's truth.

Variants (``clean``, ``noisy``, ``turbulent``): the network
(:func:`~aero_sysid.identification.training.fit_model`) and OLS
(:class:`~aero_sysid.identification.baselines.OlsModel`) are fitted to the same samples of the
baseline flight and validated on the separate validation flight of the same variant. Both are
evaluated at the true state of every validation sample (``truth/inputs``) against
``truth/coefficients``: the identification error. At the measured inputs the error also holds the
sensor noise on those inputs, which no model removes (reported as well).

Reference derivatives. The model inputs (default α, q̂, V, δe, δt) have no α̇. In calm air α̇ is
then not an independent input: α̇ = q − γ̇ with γ̇ fixed by the lift, so the samples determine
only the quasi-steady equivalents C_x + C_α̇̂ ∂α̇̂/∂x (for Cm_q: Cm_q + Cm_α̇ ∂α̇̂/∂q̂, the
damping derivative a flight test identifies), and those are the reference
(:func:`quasi_steady_derivatives`); the recorded ``truth/derivatives`` column is reported beside
it. With α̇ among the inputs the recorded column is the reference. In turbulence the gusts make
part of α̇ independent of the inputs: the reference is approximate there, and the Cm error has
a floor from the α̇ term that no α̇-free model can see. The elimination carries the thrust's
normal component (the bag's ``thrust`` topic): on the clean flights it is 0.1 % of Cm_α.

Stall (:func:`run_stall`): the shipped stall flight is a slow quasi-steady pull in which α, δe, V
and δt move together along the trim curve, so it cannot separate their partials (trained on it
alone the network puts the lift break on the elevator). The stall comparison therefore trains on
the baseline and shipped stall flights plus two simulated stall flights with an elevator/throttle
multisine over the pull (:data:`STALL_TRAINING_FLIGHTS`), and is validated on a simulated stall
flight none of them contains (:data:`STALL_CHECK`, a slower pull), and on the shipped stall
flight (seen in training: coefficient errors there are in-sample, derivative errors are not,
since no derivative is ever a label).
"""

from dataclasses import dataclass, field, replace
import math
from pathlib import Path
import tempfile
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from aero_sysid.errors import BagError, ConfigError, InvalidMessage
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.training import fit_model, TrainingConfig, TrainingReport
from aero_sysid.identification.uncertainty import UncertainModel, with_uncertainty
from aero_sysid.messages.bagio import read_messages
from aero_sysid.messages.records import parse
from aero_sysid.sampling.sampler import sample_bag, SamplerConfig
from aero_sysid.sampling.samples import SampleSet
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.sim.aerodynamics import RpvAerodynamics
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.excitation import hold, Manoeuvre, multisine, stall
from aero_sysid.sim.flight import simulate
from aero_sysid.studies.truth import read_truth, TruthSeries

Progress = Callable[[str], None]

VARIANTS = ('clean', 'noisy', 'turbulent')
METHODS = ('network', 'ols')
LINEAR_ALPHA = RpvAerodynamics().alpha_linear_end   # rad (10 deg): the lift-curve break
STALL_ALPHA = math.radians(12.0)                   # near- and post-stall samples lie above
# The derivatives assessed: (coefficient, input) → key 'CL_alpha', 'Cm_q_hat', ...
ASSESSED = (('CL', 'alpha'), ('Cm', 'alpha'), ('Cm', 'q_hat'), ('Cm', 'elevator'))
STALL_ASSESSED = (('CL', 'alpha'), ('Cm', 'alpha'))
# Inputs whose α̇ dependence the lift equation gives exactly (see quasi_steady_derivatives).
QUASI_STEADY_INPUTS = ('alpha', 'q_hat', 'elevator')
ALPHA_DOT = 'alpha_dot_hat'

# Offline samples: centred differentiator (11 samples, cubic) and cubic interpolation. Evidence
# on the shipped baseline flights: noise-free Cm labels are 0.0035 NRMS from the truth (15
# samples: 0.010, 21: 0.030); with realistic noise longer windows give quieter labels (15: 0.034
# against 0.051) but their smoothing bias makes the fitted model worse on the validation flight
# (OLS Cm NRMS 0.0497 at 15 samples, 0.0505 at 17, against 0.0488 at 11).
SAMPLER = SamplerConfig(differentiator='centred', interpolation='cubic')
# Evidence (network Cm NRMS on the validation flights; OLS 0.030 / 0.047 / 0.193): weight decay
# 1e-5 lets the MLP fit the small throttle-airspeed (propwash) interaction of noise-free data
# (0.008; at 1e-4 and 1e-3 the OLS guard keeps OLS, 0.030). Three validation blocks of about 3 s
# make the guard a test on manoeuvres the fit has not seen: with ten short blocks it accepted
# networks that lost to OLS on the validation flight at 2x and 4x noise (CL 0.077 against
# 0.044 at 2x), because input noise (errors in variables) is invisible to held-out samples
# between seen neighbours; with three it keeps OLS there. No sample weights: weights ∝ q̄²
# (inverse label variance under force noise) leave the slow stall samples so little weight
# that the stall fit's CL_α error above 12° is 5.6/rad against 1.9 unweighted.
TRAINING = TrainingConfig(hidden=(32, 32), weight_decay=1e-5, ensemble=3, max_epochs=2000,
                          validation_blocks=3, seed=0)


@dataclass(frozen=True)
class StudyConfig:
    """Sampler and training settings, ``stride`` and ``stall_validation_blocks``.

    ``stride``: train on every stride-th sample. Stride 2 keeps 50 Hz of the 100 Hz IMU rate
    (the paper's data was 20 Hz); neighbouring labels share most of a differentiator window, and
    on the baseline flights the validation errors are those of stride 1 for half the time.
    ``stall_validation_blocks`` replaces ``training.validation_blocks`` for the four-flight
    stall set: with ten, no flight's stall is held out whole (with three the quick fit's guard
    refuses CL and keeps OLS's constant slope).
    """

    sampler: SamplerConfig = SAMPLER
    training: TrainingConfig = TRAINING
    stride: int = 2
    stall_validation_blocks: int = 10

    def __post_init__(self) -> None:
        for name in ('stride', 'stall_validation_blocks'):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(f'{name} must be an integer >= 1, got {value!r}')


DEFAULT = StudyConfig()
# Seconds per fit: one member, 600 epochs without early stopping (the best validation epoch is
# kept), 25 Hz. Early stopping at this size stops the stall fit at its OLS start (epoch 200).
QUICK = StudyConfig(training=replace(TRAINING, ensemble=1, max_epochs=600, patience=None),
                    stride=4)


def key(coefficient: str, name: str) -> str:
    """The name of a derivative: ``key('Cm', 'q_hat')`` is 'Cm_q_hat'."""
    return f'{coefficient}_{name}'


@dataclass(frozen=True)
class Flight:
    """One flight's samples with the simulator's truth at the sample stamps.

    ``samples``: measured inputs and coefficients (the sampler's); ``true_inputs`` (N, n_in) and
    ``true_coefficients`` (N, n_out) in the samples' name order; ``reference`` and ``recorded``:
    derivative key → (N,), the reference derivatives (see the module docstring) and the
    ``truth/derivatives`` columns as recorded, for the (coefficient, input) ``pairs``.
    """

    name: str
    samples: SampleSet
    true_inputs: np.ndarray
    true_coefficients: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    reference: dict[str, np.ndarray]
    recorded: dict[str, np.ndarray]

    @property
    def alpha(self) -> np.ndarray:
        """True angle of attack (N,), rad."""
        return self.true_inputs[:, self.samples.input_names.index('alpha')]

    @property
    def time(self) -> np.ndarray:
        """Seconds since the first sample (N,)."""
        return self.samples.stamps - self.samples.stamps[0]


def quasi_steady_derivatives(derivatives: TruthSeries, index: np.ndarray, airspeed: np.ndarray,
                             density: np.ndarray, vehicle: Vehicle,
                             pairs: Sequence[tuple[str, str]], *,
                             alpha: Optional[np.ndarray] = None,
                             thrust: Optional[np.ndarray] = None) -> dict[str, np.ndarray]:
    """Truth derivatives with α̇ eliminated: what a model without an α̇ input can identify.

    Wings level in calm air α̇ = q − γ̇ and m V γ̇ = q̄ S C_L + T_n − m g cos γ, where T_n =
    X_T sin α − Z_T cos α is the thrust's component along the lift (body FRD thrust X_T, Z_T,
    fixed in the body). With C_L = C_L,s + C_Lα̇̂ α̇̂, α̇̂ = k α̇, k = c̄/(2V) and Z = q̄S/(mV) =
    ρVS/(2m): α̇ (1 + Z k C_Lα̇̂) = q − Z C_L,s − T_n/(mV) + g cos γ / V, so with D = 1 + Z k C_Lα̇̂

        ∂α̇̂/∂q̂ = (1 − Z k C_Lq̂) / D,   ∂α̇̂/∂δe = −Z k C_Lδe / D,
        ∂α̇̂/∂α = −k (Z C_Lα + (X_T cos α + Z_T sin α)/(mV)) / D

    and each coefficient's equivalent derivative is C_x + C_α̇̂ ∂α̇̂/∂x. The thrust term is about
    1 % of Z C_Lα on the shipped RPV flights and moves their Cm_α reference by 0.1 %.

    ``derivatives``: the ``truth/derivatives`` series; ``index`` (N,) its rows at the samples;
    ``airspeed`` (N,) m/s; ``density`` (N,) kg/m³; ``alpha`` (N,) rad and ``thrust`` (N, 3) N,
    body FRD, at the samples (None: no thrust term); ``pairs``: (coefficient, input) with the
    input in :data:`QUASI_STEADY_INPUTS`, or of a coefficient without an α̇ term (CY, Cl, Cn:
    its reference is the recorded column). Returns derivative key → (N,).

    Raises:
        ValueError: an input outside :data:`QUASI_STEADY_INPUTS` of a coefficient with an α̇
            term (the thrust and the airspeed's own equation would enter), or ``thrust``
            without ``alpha``.
    """
    def d(row: str, col: str) -> np.ndarray:
        return derivatives.get(row, col)[index]

    if thrust is not None and alpha is None:
        raise ValueError('the thrust term needs alpha')
    z = density * airspeed * vehicle.wing_area / (2.0 * vehicle.mass)     # (N,) 1/s
    k = vehicle.chord / (2.0 * airspeed)                                  # (N,) s
    denominator = 1.0 + z * k * d('CL', ALPHA_DOT)
    thrust_slope = (np.zeros_like(z) if thrust is None or alpha is None else
                    (thrust[:, 0] * np.cos(alpha) + thrust[:, 2] * np.sin(alpha))
                    / (vehicle.mass * airspeed))                          # (N,) 1/s
    out = {}
    for coefficient, name in pairs:
        if not np.any(d(coefficient, ALPHA_DOT)):
            out[key(coefficient, name)] = d(coefficient, name)
            continue
        if name not in QUASI_STEADY_INPUTS:
            raise ValueError(f'no quasi-steady reference for d{coefficient}/d{name} (inputs: '
                             f'{", ".join(QUASI_STEADY_INPUTS)})')
        direct = 1.0 if name == 'q_hat' else 0.0
        d_alpha_dot = (direct - z * k * d('CL', name)
                       - (k * thrust_slope if name == 'alpha' else 0.0)) / denominator
        out[key(coefficient, name)] = (d(coefficient, name)
                                       + d(coefficient, ALPHA_DOT) * d_alpha_dot)
    return out


def _altitude_and_thrust(path: Path,
                         stamps: np.ndarray) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """Odometry altitude (N,) m MSL and the ``thrust`` force (N, 3) N, body FRD, at ``stamps``.

    One pass over both topics; the thrust is None without the topic. The recorded thrust carries
    the recorder's noise (0.3 N on the noisy RPV flights, about 2 % of cruise thrust): about
    2e-5 of the Cm_α reference, far below every figure's error. Messages the sampler would
    reject are skipped.
    """
    times: dict[str, list[float]] = {'odom': [], 'thrust': []}
    values: dict[str, list[np.ndarray]] = {'odom': [], 'thrust': []}
    for topic, log_time, msg in read_messages(path, topics=list(times), require=['odom']):
        try:
            record = parse(topic, msg)
        except InvalidMessage:
            continue
        times[topic].append(log_time * 1e-9)
        values[topic].append(record.values[:1] if topic == 'odom' else record.values[:3])

    def at(topic: str) -> np.ndarray:
        v = np.asarray(values[topic])
        return np.stack([np.interp(stamps, times[topic], v[:, i]) for i in range(v.shape[1])],
                        axis=1)
    thrust = at('thrust') if len(times['thrust']) >= 2 else None
    return at('odom')[:, 0], thrust


def load_flight(path: 'str | Path', vehicle: Vehicle, sampler: SamplerConfig = SAMPLER, *,
                pairs: Sequence[tuple[str, str]] = ASSESSED,
                name: Optional[str] = None) -> Flight:
    """Sample a simulator bag and join its truth topics at the sample stamps.

    Raises:
        BagError: the bag cannot be read, lacks a truth topic, or has no truth at a sample.
    """
    path = Path(path)
    samples = sample_bag(path, vehicle, sampler)
    truth = read_truth(path)
    index = {}
    for topic, series in truth.items():
        index[topic] = series.index_at(samples.stamps)
        if np.any(index[topic] < 0):
            raise BagError(f'{path}: {topic} has no message at {np.sum(index[topic] < 0)} '
                           'sample stamps')
    inputs, coefficients = truth['truth/inputs'], truth['truth/coefficients']
    true_inputs = inputs.inputs_at(samples.input_names, index['truth/inputs'])
    true_coefficients = np.stack([coefficients.get(n)[index['truth/coefficients']]
                                  for n in samples.coefficient_names], axis=1)
    derivatives, j = truth['truth/derivatives'], index['truth/derivatives']
    recorded = {key(c, n): derivatives.get(c, n)[j] for c, n in pairs}
    if ALPHA_DOT in samples.input_names:
        reference = dict(recorded)
    else:
        airspeed = inputs.get('airspeed')[index['truth/inputs']]
        altitude, thrust = _altitude_and_thrust(path, samples.stamps)
        density = np.asarray(vehicle.density(altitude), dtype=float)
        density = np.broadcast_to(density, airspeed.shape)
        reference = quasi_steady_derivatives(
            derivatives, j, airspeed, density, vehicle, pairs,
            alpha=inputs.get('alpha')[index['truth/inputs']], thrust=thrust)
    return Flight(name or path.name, samples, true_inputs, true_coefficients, tuple(pairs),
                  reference, recorded)


@dataclass(frozen=True)
class Fit:
    """The two models fitted to the same samples, and the network's training report.

    ``uncertain``: ``network`` with the noise model of every training sample at the sampler's
    rate in its metadata (:func:`~aero_sysid.identification.uncertainty.with_uncertainty`),
    for the derivatives' σ; None: σ from ``network``'s own noise model, NaN without one. Kept
    apart from ``network`` so that the model saved and flown stays the one trained.
    """

    network: AeroModel
    ols: OlsModel
    report: TrainingReport
    n_samples: int
    uncertain: Optional[AeroModel] = None


def _epoch_progress(progress: Optional[Progress], label: str,
                    every: int = 500) -> Optional[Callable[[int, float, float], None]]:
    if progress is None:
        return None

    def report(epoch: int, train: float, val: float) -> None:
        if epoch % every == 0:
            progress(f'{label}: epoch {epoch}, training loss {train:.4g}, validation {val:.4g}')
    return report


def fit_methods(flights: Sequence[Flight], config: StudyConfig = DEFAULT, *,
                progress: Optional[Progress] = None, label: str = 'training') -> Fit:
    """Fit the network and OLS to every ``config.stride``-th sample of the flights, in order."""
    samples = SampleSet.concatenate([f.samples.subset(np.arange(0, len(f.samples),
                                                                config.stride))
                                     for f in flights])
    t = config.training
    if progress is not None:
        progress(f'{label}: {len(samples)} samples from {", ".join(f.name for f in flights)}; '
                 f'network {"x".join(map(str, t.hidden))} x{t.ensemble}, up to {t.max_epochs} '
                 'epochs')
    network, report = fit_model(samples, t, progress=_epoch_progress(progress, label))
    if progress is not None:
        kept = f'; OLS kept for {", ".join(report.fallback_outputs)}' \
            if report.fallback_outputs else ''
        progress(f'{label}: {report.epochs} epochs in {report.wall_time_s:.1f} s{kept}')
    # The noise model from every training sample, at the sampler's rate (its input-noise
    # differences are tuned to it), as the calibration study has it.
    uncertain = with_uncertainty(network, SampleSet.concatenate([f.samples for f in flights]))
    return Fit(network, OlsModel.fit(samples), report, len(samples), uncertain)


@dataclass(frozen=True)
class Scores:
    """One model's errors on one flight.

    ``nrms``: coefficient → RMS error / standard deviation of the truth, at the true state;
    ``nrms_measured``: the same at the measured inputs; ``linear``: derivative key → median
    relative error against the reference over samples with α < :data:`LINEAR_ALPHA` (NaN when
    there are none), ``linear_recorded`` against the recorded truth column; ``stall``: derivative
    key → RMS error (in the derivative's units) over samples with α > :data:`STALL_ALPHA` (empty
    when there are none).
    """

    nrms: dict[str, float]
    nrms_measured: dict[str, float]
    linear: dict[str, float]
    linear_recorded: dict[str, float]
    stall: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (NaN as None)."""
        def clean(d: dict[str, float]) -> dict[str, Optional[float]]:
            return {k: (None if not math.isfinite(v) else v) for k, v in d.items()}
        return {'nrms': clean(self.nrms), 'nrms_measured': clean(self.nrms_measured),
                'linear_median_relative_error': clean(self.linear),
                'linear_median_relative_error_vs_recorded': clean(self.linear_recorded),
                'stall_rms_error': clean(self.stall)}


@dataclass(frozen=True)
class Evaluation:
    """Both models on one flight, each mapping method → value.

    ``coefficients`` (N, n_out) at the true state, ``measured_coefficients`` at the measured
    inputs, ``derivatives`` (key → (N,)) at the true state, ``scores``, and
    ``derivative_std`` (key → (N,), the derivatives' units): the standard deviation of each
    derivative, the network's from its noise model and ensemble
    (:class:`~aero_sysid.identification.uncertainty.UncertainModel`; NaN without a noise model),
    OLS's its coloured-residual Cramér–Rao standard error (constant).
    """

    flight: Flight
    coefficients: dict[str, np.ndarray]
    measured_coefficients: dict[str, np.ndarray]
    derivatives: dict[str, dict[str, np.ndarray]]
    scores: dict[str, Scores]
    derivative_std: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)


def _nrms(estimate: np.ndarray, truth: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    err = np.sqrt(np.mean((estimate - truth) ** 2, axis=0)) / np.std(truth, axis=0)
    return dict(zip(names, map(float, err)))


def _median_relative(estimate: dict[str, np.ndarray], truth: dict[str, np.ndarray],
                     mask: np.ndarray) -> dict[str, float]:
    if not mask.any():
        return {k: math.nan for k in truth}
    return {k: float(np.median(np.abs(estimate[k][mask] - v[mask]) / np.abs(v[mask])))
            for k, v in truth.items()}


def _score(flight: Flight, coefficients: np.ndarray, measured: np.ndarray,
           derivatives: dict[str, np.ndarray]) -> Scores:
    names = flight.samples.coefficient_names
    alpha = flight.alpha
    linear, high = alpha < LINEAR_ALPHA, alpha > STALL_ALPHA
    stall_keys = [key(c, n) for c, n in STALL_ASSESSED if key(c, n) in flight.reference]
    return Scores(
        _nrms(coefficients, flight.true_coefficients, names),
        _nrms(measured, flight.true_coefficients, names),
        _median_relative(derivatives, flight.reference, linear),
        _median_relative(derivatives, flight.recorded, linear),
        {k: float(np.sqrt(np.mean((derivatives[k][high] - flight.reference[k][high]) ** 2)))
         for k in stall_keys} if high.any() else {})


def evaluate(fit: Fit, flight: Flight) -> Evaluation:
    """Both models' coefficients, derivatives and scores on ``flight``.

    Raises:
        ConfigError: the models take other inputs or give other coefficients than the flight's.
    """
    s = flight.samples
    if fit.network.input_names != s.input_names or fit.network.output_names != \
            s.coefficient_names:
        raise ConfigError(f'{flight.name}: the models map {", ".join(fit.network.input_names)} '
                          f'-> {", ".join(fit.network.output_names)}, the flight has '
                          f'{", ".join(s.input_names)} -> {", ".join(s.coefficient_names)}')
    columns = {key(c, n): (s.coefficient_names.index(c), s.input_names.index(n))
               for c, n in flight.pairs}
    net_y, net_jac = fit.network.evaluate(flight.true_inputs)
    _, _, _, net_std = UncertainModel(fit.network if fit.uncertain is None
                                      else fit.uncertain).evaluate(flight.true_inputs)
    ols_std = np.sqrt(np.diagonal(fit.ols.covariance, axis1=1, axis2=2)[:, 1:])  # (n_out, n_in)
    models = {'network': (net_y, net_jac, fit.network.predict(s.inputs), net_std),
              'ols': (fit.ols.predict(flight.true_inputs), fit.ols.jacobian(flight.true_inputs),
                      fit.ols.predict(s.inputs), np.broadcast_to(ols_std, net_jac.shape))}
    coefficients, measured, derivatives, scores, std = {}, {}, {}, {}, {}
    for method, (y, jac, y_measured, jac_std) in models.items():
        coefficients[method], measured[method] = y, y_measured
        derivatives[method] = {k: jac[:, i, j] for k, (i, j) in columns.items()}
        std[method] = {k: np.array(jac_std[:, i, j]) for k, (i, j) in columns.items()}
        scores[method] = _score(flight, y, y_measured, derivatives[method])
    return Evaluation(flight, coefficients, measured, derivatives, scores, std)


@dataclass(frozen=True)
class StudyResult:
    """One comparison: what was trained on, the fit, and the evaluations (flight name → ...)."""

    name: str
    training: tuple[str, ...]
    fit: Fit
    evaluations: dict[str, Evaluation]
    wall_time_s: float

    @property
    def validation(self) -> Evaluation:
        """The first evaluation: the held-out validation flight."""
        return next(iter(self.evaluations.values()))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (numbers only, no arrays)."""
        r = self.fit.report
        return {'training_flights': list(self.training), 'training_samples': self.fit.n_samples,
                'epochs': r.epochs, 'best_epoch': r.best_epoch, 'stopped_early': r.stopped_early,
                'training_time_s': r.wall_time_s, 'wall_time_s': self.wall_time_s,
                'ols_guard_kept': list(r.fallback_outputs),
                'evaluations': {name: {m: e.scores[m].to_dict() for m in METHODS}
                                for name, e in self.evaluations.items()}}


def compare(name: str, training: Sequence['str | Path'], validation: Sequence['str | Path'],
            vehicle: Vehicle, config: StudyConfig = DEFAULT, *,
            progress: Optional[Progress] = None,
            pairs: Sequence[tuple[str, str]] = ASSESSED) -> StudyResult:
    """Fit both models to the ``training`` bags; evaluate them on each ``validation`` bag.

    ``pairs``: the (coefficient, input) derivatives assessed (coefficients of
    ``config.sampler``).

    Raises:
        BagError: a bag is missing or unreadable, or has no truth topics.
    """
    start = time.perf_counter()
    train = [load_flight(p, vehicle, config.sampler, pairs=pairs) for p in training]
    checks = [load_flight(p, vehicle, config.sampler, pairs=pairs) for p in validation]
    fit = fit_methods(train, config, progress=progress, label=name)
    return StudyResult(name, tuple(f.name for f in train), fit,
                       {f.name: evaluate(fit, f) for f in checks}, time.perf_counter() - start)


def run_variant(bags: 'str | Path', variant: str, vehicle: Vehicle,
                config: StudyConfig = DEFAULT, *,
                progress: Optional[Progress] = None) -> StudyResult:
    """Train on ``baseline_<variant>``, validate on ``validation_<variant>`` (both in ``bags``).

    Raises:
        ConfigError: an unknown variant.
        BagError: a bag is missing or unreadable.
    """
    if variant not in VARIANTS:
        raise ConfigError(f'variant {variant!r} unknown (choose from {", ".join(VARIANTS)})')
    bags = Path(bags)
    return compare(variant, [bags / f'baseline_{variant}'], [bags / f'validation_{variant}'],
                   vehicle, config, progress=progress)


@dataclass(frozen=True)
class SimulatedFlight:
    """A flight the stall comparison simulates (realistic noise, calm air, 23 m/s, 150 m)."""

    name: str
    description: str
    manoeuvres: Callable[[], tuple[Manoeuvre, ...]]
    seed: int

    def write(self, vehicle: Vehicle, folder: Path) -> Path:
        """Simulate and write the bag ``folder/<name>``; returns its path."""
        record = simulate(vehicle, self.manoeuvres(), noise='realistic', seed=self.seed)
        return write_bag(record, folder / self.name)


def excited_stall(approach: float, power: float, seed: int, *, elevator: float = 0.05,
                  throttle: float = 0.12) -> Manoeuvre:
    """The stall manoeuvre with an elevator/throttle multisine (0.3–2 Hz) over pull and hold.

    ``elevator`` (rad) and ``throttle`` are the multisine peaks; ``power`` (throttle increment
    during the pull) should leave the throttle above zero so the multisine is not clipped.
    """
    base = stall(approach=approach, power=power)
    held = approach + 1.5                   # the stall manoeuvre's default hold
    excitation = multisine(axes=('elevator', 'throttle'), amplitude=(elevator, throttle),
                           duration=held, f_min=0.3, f_max=2.0,
                           rng=np.random.default_rng(seed))

    def increments(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        out = base.increments(t)
        inside = t < held
        out[inside] += excitation.increments(t[inside])
        return out
    return Manoeuvre('excited_stall', base.duration, increments)


def _trimmed(*middle: Manoeuvre) -> tuple[Manoeuvre, ...]:
    return (hold(1.5), *middle, hold(1.5))


STALL_TRAINING_FLIGHTS = (
    SimulatedFlight('stall_excited_a',
                    'stall, 11 s pull at reduced power with an elevator/throttle multisine',
                    lambda: _trimmed(excited_stall(11.0, -0.15, 5)), 5),
    SimulatedFlight('stall_excited_b',
                    'stall, 9 s pull with added power and an elevator/throttle multisine',
                    lambda: _trimmed(excited_stall(9.0, 0.1, 6)), 6),
)
STALL_CHECK = SimulatedFlight('stall_check', 'stall, slower 14 s power-off pull to 17.7 deg',
                              lambda: _trimmed(stall(approach=14.0)), 4)


def run_stall(bags: 'str | Path', vehicle: Vehicle, config: StudyConfig = DEFAULT, *,
              progress: Optional[Progress] = None) -> StudyResult:
    """The stall comparison (module docstring): evaluations on stall_check, then stall_noisy.

    The simulated flights are written to a temporary folder and removed afterwards.
    """
    start = time.perf_counter()
    bags = Path(bags)
    flights = [load_flight(bags / name, vehicle, config.sampler)
               for name in ('baseline_noisy', 'stall_noisy')]
    with tempfile.TemporaryDirectory(prefix='aero_sysid_stall_') as folder:
        for simulated in STALL_TRAINING_FLIGHTS + (STALL_CHECK,):
            if progress is not None:
                progress(f'stall: simulating {simulated.name} ({simulated.description})')
            flights.append(load_flight(simulated.write(vehicle, Path(folder)), vehicle,
                                       config.sampler))
    check = flights.pop()
    stall_config = replace(config, training=replace(
        config.training, validation_blocks=config.stall_validation_blocks))
    fit = fit_methods(flights, stall_config, progress=progress, label='stall')
    evaluations = {f.name: evaluate(fit, f) for f in (check, flights[1])}
    return StudyResult('stall', tuple(f.name for f in flights), fit, evaluations,
                       time.perf_counter() - start)


def stall_ratios(result: StudyResult) -> dict[str, dict[str, float]]:
    """Flight → derivative key → OLS error / network error over the α > 12° samples."""
    out = {}
    for name, e in result.evaluations.items():
        net, ols = e.scores['network'].stall, e.scores['ols'].stall
        out[name] = {k: ols[k] / net[k] for k in net}
    return out


def format_table(results: Sequence[StudyResult], *,
                 coefficients: Sequence[str] = ('CL', 'CD', 'Cm'),
                 assessed: Sequence[tuple[str, str]] = ASSESSED) -> str:
    """The comparison as fixed-width text: NRMS, linear-region and stall derivative errors."""
    derivative_keys = [key(c, n) for c, n in assessed]
    head = (f'{"study / flight":<30} {"method":<8}' + ''.join(f' {c:>7}' for c in coefficients)
            + ''.join(f' {k:>11}' for k in derivative_keys))
    lines = ['Coefficient NRMS at the true state; derivatives: median relative error, '
             f'alpha < {math.degrees(LINEAR_ALPHA):g} deg', head]
    for r in results:
        for name, e in r.evaluations.items():
            for m in METHODS:
                s = e.scores[m]
                lines.append(f'{r.name + " / " + name:<30} {m:<8}'
                             + ''.join(f' {s.nrms[c]:7.4f}' for c in coefficients)
                             + ''.join(f' {s.linear.get(k, math.nan):11.4f}'
                                       for k in derivative_keys))
    stalls = [r for r in results if any(e.scores['network'].stall for e in r.evaluations.values())]
    for r in stalls:
        lines.append(f'Derivative RMS error at alpha > {math.degrees(STALL_ALPHA):g} deg '
                     '(1/rad): network, OLS, OLS/network')
        for name, ratios in stall_ratios(r).items():
            e = r.evaluations[name]
            for k, ratio in ratios.items():
                lines.append(f'  {r.name + " / " + name:<28} {k:<10} '
                             f'{e.scores["network"].stall[k]:8.3f} {e.scores["ols"].stall[k]:8.3f}'
                             f' {ratio:7.2f}x')
    return '\n'.join(lines)
