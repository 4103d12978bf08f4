"""Outside flight models: the network against OLS on JSBSim aircraft nobody here wrote.

Per development aircraft (:data:`~aero_sysid.sim.jsbsim_model.DEVELOPMENT_AIRCRAFT`; the others
are held back) three flights of the standard card (:func:`~aero_sysid.sim.jsbsim_flight.fly`,
:data:`FLIGHTS`): ``train`` (realistic sensor noise, moderate turbulence) is what both models are
fitted to, sampled from the bag with the vehicle file alone and the package's offline sampler
settings (:func:`~aero_sysid.commands.samples.offline_settings`: centred differentiator over
0.08 s); ``validation`` (the same conditions, another seed) is what the network's early stopping
and OLS guard judge on when ``StudyConfig.guard`` is 'flight' (with 'blocks': time blocks of
``train``, the package default); ``calm`` (another card, calm air, noise-free) is where both are
scored against JSBSim's own truth at the true state.

Two groups (:data:`GROUPS`) are fitted separately: longitudinal (CL, CD, Cm over α, q̂, V, δe,
δt, optionally α̇̂) and lateral (CY, Cl, Cn over β, p̂, r̂, δa, δr, and α: the lateral
derivatives change with α, and the linear region is where α < 10°), each with the inputs its
MLP sees (:attr:`Group.mlp_inputs`; the others enter linearly). On turbulent training
flights both groups also get the rotational-gust input of the measured wind beside their
damping rate (:data:`GUST_BESIDE`; its true value is 0, the truth's rates being relative to the
air). Figures: coefficient NRMS
on ``calm``, and per linear-region derivative (α < 10°) the median absolute and relative error
against the reference (longitudinal without α̇̂: the quasi-steady reference of
:func:`~aero_sysid.studies.rpv_study.quasi_steady_derivatives`; otherwise the recorded
``truth/derivatives``). The perfect-label limit is the same network trained on JSBSim's exact
coefficients at the true inputs of the ``train`` samples: what the network reaches when the
labels carry no sensor noise and no differentiation error. Each figure is reported per training
seed; network − OLS standard errors are those of :mod:`~aero_sysid.studies.seed_spread`.

With ``StudyConfig.calibration`` each network, given the noise model of its ``train`` samples,
also has its σ scored (:func:`~aero_sysid.studies.calibration.calibrate_flight`: coverage of
±1.645σ and half-width / median error per derivative, against the same reference and on the same
α < 10° samples as the derivative errors) on the :data:`CALIBRATION_CHECKS`: ``calm`` (clean)
and ``turbulent`` (:data:`TURBULENT`: the ``train`` conditions on another card).

With ``StudyConfig.roll_gust_correction`` both models' slopes are moved by the roll gust's
predicted bias where the flight allows it (:mod:`~aero_sysid.identification.roll_gust`; the
network through ``with_uncertainty(..., correct_roll_gust=True)``, OLS by the same shift), and
the calibration scores the corrected network with its correction's σ. With
``StudyConfig.input_noise_correction`` both are moved by the errors-in-variables correction of
the inputs whose measured noise is white
(:mod:`~aero_sysid.identification.errors_in_variables`; ``correct_input_noise=True``).

Per-sample coverage on one flight is 0 or 1 wherever the error is steady, which flight-test
errors mostly are. With ``StudyConfig.repeats`` the training pair is flown that many more
times (:data:`REPEAT_SEEDS`: new noise and turbulence, the same card), a network fitted to each
(training seed = repeat) and scored on the same checks (:func:`format_repeats_table`):
coverage over flights, and the σ against the scatter of the flights' errors
(:attr:`AcrossFlights.scale`: the RMS of error / σ with its χ² interval). OLS is fitted to
each repeated pair too, and both are scored on the calm flight as the study's fits are: the
network − OLS difference of each figure, with
its standard error over the flights (:func:`format_paired_table`), is the comparison whose
error includes what another flight would change, which the per-flight standard error (the
scoring samples' bootstrap, the models fixed) does not. The table ends with how many of its
losses chance alone would give and which losses and wins survive Holm's correction
(:func:`significance_summary`, :mod:`~aero_sysid.studies.significance`).
"""

from dataclasses import dataclass, field, replace
from functools import cached_property
import io
import math
from pathlib import Path
import statistics
import time
from typing import Any, Callable, Optional, Sequence

from matplotlib.figure import Figure
import numpy as np

from aero_sysid.atomic_file import atomic_write_bytes
from aero_sysid.commands.samples import offline_settings, OfflineSettings
from aero_sysid.errors import BagError, ConfigError
from aero_sysid.identification.baselines import OlsModel
from aero_sysid.identification.errors_in_variables import input_noise_correction
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.roll_gust import roll_gust_bias
from aero_sysid.identification.training import fit_model, linear_inputs, TrainingConfig
from aero_sysid.identification.uncertainty import with_uncertainty
from aero_sysid.sampling.sampler import sample_bag
from aero_sysid.sampling.samples import GUST_OF, KINEMATIC_INPUTS, SampleSet
from aero_sysid.studies.calibration import (
    calibrate_flight,
    COVERAGE_TARGET,
    DerivativeCalibration,
    SHARPNESS_TARGET,
    sigma_scale,
    Z90,
)
from aero_sysid.studies.rpv_study import (
    ALPHA_DOT,
    evaluate,
    Evaluation,
    Fit,
    Flight,
    key,
    LINEAR_ALPHA,
    load_flight,
    QUASI_STEADY_INPUTS,
)
from aero_sysid.studies.seed_spread import (
    linear_difference_standard_error,
    nrms_difference_standard_error,
    SAME_MODEL,
)
from aero_sysid.studies.significance import holm_adjusted, student_t_sf
from aero_sysid.studies.truth import read_truth

Progress = Callable[[str], None]
VEHICLE_FILE = 'vehicle.yaml'
METHODS = ('network', 'ols', 'perfect')


@dataclass(frozen=True)
class FlightSpec:
    """One flight of the study: sensor noise level, turbulence level, seed, truth derivatives."""

    noise: str
    turbulence: str
    seed: int
    derivatives: bool


FLIGHTS = {'train': FlightSpec('realistic', 'moderate', 1, False),
           'validation': FlightSpec('realistic', 'moderate', 3, False),
           'calm': FlightSpec('none', 'none', 2, True)}
# The calibration's turbulent check flight, flown only with ``StudyConfig.calibration``.
TURBULENT = FlightSpec('realistic', 'moderate', 4, True)
TRAINING_FLIGHTS = ('train', 'validation')    # flown at StudyConfig.training_turbulence
# The seeds of repeat r's training pair (``StudyConfig.repeats``): these plus r.
REPEAT_SEEDS = {'train': 100, 'validation': 200}
CALIBRATION_CHECKS = {'clean': 'calm', 'turbulent': 'turbulent'}    # check → flight


@dataclass(frozen=True)
class Group:
    """Model inputs, coefficients and the assessed (coefficient, input) derivatives.

    ``mlp_inputs``: the inputs the network's MLP sees in this group (the others enter through
    its linear path only, see ``TrainingConfig.mlp_inputs``); None: the study's training
    setting.
    """

    inputs: tuple[str, ...]
    coefficients: tuple[str, ...]
    pairs: tuple[tuple[str, str], ...]
    mlp_inputs: Optional[tuple[str, ...]] = None

    def training(self, config: TrainingConfig) -> TrainingConfig:
        """``config`` with this group's MLP inputs, where it sets them."""
        if self.mlp_inputs is None:
            return config
        return replace(config, mlp_inputs=self.mlp_inputs)

    def mlp_names(self, config: TrainingConfig) -> list[str]:
        """The inputs of this group the MLP sees under ``config``."""
        hidden = linear_inputs(self.inputs, self.training(config))
        return [n for i, n in enumerate(self.inputs) if i not in hidden]


GROUPS = {
    'longitudinal': Group(('alpha', 'q_hat', 'airspeed', 'elevator', 'throttle'),
                          ('CL', 'CD', 'Cm'),
                          (('CL', 'alpha'), ('Cm', 'alpha'), ('Cm', 'q_hat'), ('Cm', 'elevator'))),
    # The lateral MLP sees α and β only: p̂ and r̂ enter linearly too. With them in the MLP
    # (seeds 0-2, network / OLS error where two or more seeds lose by more than the standard
    # error) 8 lateral figures lost, up to c310 Cn_r̂ 1.32x and pa28 Cl_p̂ 1.16x; with them
    # linear 7, none beyond 1.04x, and c310 Cn_r̂ 0.95x. The same choice on the longitudinal
    # group (MLP α, V) lost 3 figures there that the kinematic set does not (c310 CL 1.08x,
    # 737 Cm 1.03x, Cm_q̂ 1.00x), so q̂ stays in its MLP.
    'lateral': Group(('alpha', 'beta', 'p_hat', 'r_hat', 'aileron', 'rudder'), ('CY', 'Cl', 'Cn'),
                     (('Cl', 'p_hat'), ('Cl', 'beta'), ('Cl', 'aileron'), ('Cn', 'r_hat'),
                      ('Cn', 'beta'), ('Cn', 'rudder')), mlp_inputs=('alpha', 'beta')),
}
# The rate of each group its rotational-gust input (GUST_OF) goes beside (the air's rotation
# the gyro's rate misses). Measured (moderate turbulence, seeds 0-2, against the same study
# without them): both methods' errors 0.59x and 0.60x (geometric means over 75 figures), OLS
# T37 Cm_α 0.84 -> 0.11, c310 Cm_α 0.87 -> 0.13, 737 Cn_β 0.14 -> 0.008; worse: pa28 Cm_q̂
# 0.08 -> 0.13 (its damping acts on the inertial rate), A4 Cn_δr 0.05 -> 0.10.
GUST_BESIDE = {'longitudinal': 'q_hat', 'lateral': 'r_hat'}

# The network of the RPV study (32x32, weight decay 1e-5, three members); early stopping after
# 100 stale epochs keeps a 100 s, 50 Hz flight's fit well inside a minute on one core.
# Controls (elevator, aileron, rudder, throttle) enter through the linear path only: with them
# in the MLP it traded control slopes against rates along the card's correlated directions
# (seed 0, network / OLS error: 737 Cn_δr 27x, Cm_δe 2.0x, pa28 Cl_p̂ 4.4x, Cl_δa 4.3x; with
# them linear 1.00x, 0.97x, 1.10x, 1.05x).
TRAINING = TrainingConfig(hidden=(32, 32), weight_decay=1e-5, ensemble=3, max_epochs=1500,
                          patience=100, validation_blocks=3, mlp_inputs=KINEMATIC_INPUTS,
                          seed=0)


@dataclass(frozen=True)
class StudyConfig:
    """Aircraft, training seeds, flight length (s) and rate (Hz), training and guard settings.

    ``guard``: 'flight' (validate on the separate ``validation`` flight) or 'blocks' (time
    blocks of the training flight). ``alpha_dot``: add α̇̂ to the longitudinal inputs.
    ``calibration``: also fly :data:`TURBULENT` and score the networks' σ (module docstring).
    ``training_turbulence``: the turbulence of the ``train`` and ``validation`` flights (a
    level of :data:`~aero_sysid.sim.jsbsim_flight.TURBULENCE`; 'none' is a calm-air flight
    test). Flights other than 'moderate' are kept as ``train_<level>`` and
    ``validation_<level>``, so one flight folder serves every level. ``gust_inputs``: add the
    rotational-gust inputs of the measured wind (:data:`GUST_BESIDE`,
    :mod:`~aero_sysid.sampling.gusts`) to the groups; None: when the training flights are
    flown in turbulence, as a flight-test engineer would (in calm air they are sensor noise
    only, measured: calm-air losses to OLS 4 → 5 with them, figures 0.93x).
    ``roll_gust_correction``: move both models' slopes by the roll gust's predicted bias
    (module docstring). ``input_noise_correction``: move both models' slopes by the
    errors-in-variables correction of the inputs' measured noise (module docstring).
    ``repeats``: fly the training pair this many more times and score the σ across flights
    (needs ``calibration``).
    """

    aircraft: tuple[str, ...] = ('pa28', 'c310', '737', 'T37', 'A4', 'DHC6', 'J3Cub')
    seeds: tuple[int, ...] = (0, 1, 2)
    duration: float = 100.0
    rate: float = 50.0
    training: TrainingConfig = TRAINING
    guard: str = 'flight'
    alpha_dot: bool = False
    calibration: bool = False
    training_turbulence: str = 'moderate'
    gust_inputs: Optional[bool] = None
    roll_gust_correction: bool = False
    input_noise_correction: bool = False
    repeats: int = 0

    def __post_init__(self) -> None:
        if self.guard not in ('flight', 'blocks'):
            raise ConfigError(f"guard must be 'flight' or 'blocks', got {self.guard!r}")
        if not self.seeds or not self.aircraft:
            raise ConfigError('the study needs at least one aircraft and one seed')
        if self.repeats < 0 or (self.repeats and not self.calibration):
            raise ConfigError(f'repeats must be >= 0 and need the calibration, got '
                              f'{self.repeats} (calibration {self.calibration})')

    @property
    def uses_gust_inputs(self) -> bool:
        """Whether the groups carry the rotational-gust inputs (``gust_inputs``)."""
        if self.gust_inputs is None:
            return self.training_turbulence != 'none'
        return self.gust_inputs

    def group(self, name: str) -> Group:
        """The group ``name`` with α̇̂ (longitudinal) and the gust inputs added when asked."""
        g = GROUPS[name]
        inputs = list(g.inputs)
        if self.uses_gust_inputs:
            rate = GUST_BESIDE[name]
            inputs.insert(inputs.index(rate) + 1, GUST_OF[rate])
        if self.alpha_dot and name == 'longitudinal':
            inputs.append(ALPHA_DOT)
        return replace(g, inputs=tuple(inputs))

    @property
    def flights(self) -> dict[str, FlightSpec]:
        """The flights to fly: :data:`FLIGHTS`, and :data:`TURBULENT` with ``calibration``.

        The training pair (:data:`TRAINING_FLIGHTS`) is flown at ``training_turbulence``.
        """
        flights = {name: (replace(spec, turbulence=self.training_turbulence)
                          if name in TRAINING_FLIGHTS else spec)
                   for name, spec in FLIGHTS.items()}
        return {**flights, 'turbulent': TURBULENT} if self.calibration else flights

    def flight_file(self, name: str) -> str:
        """The bag name of flight ``name`` in an aircraft's flight folder."""
        if name in TRAINING_FLIGHTS and self.training_turbulence != 'moderate':
            return f'{name}_{self.training_turbulence}'
        return name

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return {'aircraft': list(self.aircraft), 'seeds': list(self.seeds),
                'duration_s': self.duration, 'rate_hz': self.rate,
                'training': self.training.to_dict(), 'guard': self.guard,
                'alpha_dot': self.alpha_dot, 'calibration': self.calibration,
                'training_turbulence': self.training_turbulence,
                'gust_inputs': self.uses_gust_inputs,
                'roll_gust_correction': self.roll_gust_correction,
                'input_noise_correction': self.input_noise_correction, 'repeats': self.repeats,
                'mlp_inputs': {n: self.group(n).mlp_names(self.training) for n in GROUPS},
                'flights': {n: vars(s) for n, s in self.flights.items()}}


def _fly(aircraft: str, spec: FlightSpec, path: Path, config: StudyConfig,
         progress: Optional[Progress], label: str) -> None:
    """Fly ``spec`` into the bag ``path`` unless it exists (jsbsim only when flying)."""
    from aero_sysid.sim import jsbsim_flight, jsbsim_model

    if path.exists():
        return
    start = time.perf_counter()
    flight = jsbsim_flight.fly(aircraft, duration=config.duration, rate=config.rate,
                               noise=spec.noise, turbulence=spec.turbulence, seed=spec.seed,
                               derivatives=spec.derivatives)
    path.parent.mkdir(parents=True, exist_ok=True)
    jsbsim_flight.write_flight_bag(flight, path)
    jsbsim_model.write_vehicle_yaml(flight.vehicle, path.parent / VEHICLE_FILE, aircraft)
    if progress is not None:
        progress(f'{aircraft}: flew {label} in {time.perf_counter() - start:.0f} s')


def fly_flights(aircraft: str, folder: Path, config: StudyConfig, *,
                progress: Optional[Progress] = None) -> dict[str, Path]:
    """The bags of ``config.flights`` and the vehicle file in ``folder`` (flown when absent)."""
    from aero_sysid.sim import jsbsim_flight, jsbsim_model  # jsbsim only when flying

    jsbsim_model.check_aircraft(aircraft)
    if config.training_turbulence not in jsbsim_flight.TURBULENCE:
        raise ConfigError(f'training turbulence {config.training_turbulence!r} unknown '
                          f'(choose from {", ".join(jsbsim_flight.TURBULENCE)})')
    paths = {}
    for name, spec in config.flights.items():
        paths[name] = folder / config.flight_file(name)
        _fly(aircraft, spec, paths[name], config, progress, name)
    return paths


def repeat_flights(aircraft: str, folder: Path, config: StudyConfig, *,
                   progress: Optional[Progress] = None) -> list[dict[str, Path]]:
    """The bags of each repeated training pair, ``folder/repeat<r>/`` (flown when absent)."""
    out = []
    for r in range(config.repeats):
        pair = {}
        for name in TRAINING_FLIGHTS:
            spec = replace(FLIGHTS[name], seed=REPEAT_SEEDS[name] + r,
                           turbulence=config.training_turbulence)
            pair[name] = folder / f'repeat{r}' / config.flight_file(name)
            _fly(aircraft, spec, pair[name], config, progress, f'repeat {r} {name}')
        out.append(pair)
    return out


def training_samples(path: Path, settings: OfflineSettings,
                     group: Group) -> tuple[SampleSet, SampleSet]:
    """The measured samples of a bag and the perfect-label set (truth inputs and coefficients).

    Raises:
        BagError: the bag lacks a truth row at a sample stamp.
    """
    sampler = replace(settings.sampler, inputs=group.inputs, coefficients=group.coefficients)
    samples = sample_bag(path, settings.vehicle, sampler, geometry=settings.geometry)
    truth = read_truth(path, ('truth/inputs', 'truth/coefficients'))
    index = {}
    for topic in ('truth/inputs', 'truth/coefficients'):
        index[topic] = truth[topic].index_at(samples.stamps)
        if np.any(index[topic] < 0):
            raise BagError(f'{path}: {topic} has no message at {np.sum(index[topic] < 0)} '
                           'sample stamps')
    coefficients = truth['truth/coefficients']
    columns = [truth['truth/inputs'].inputs_at(group.inputs, index['truth/inputs']),
               np.stack([coefficients.get(n)[index['truth/coefficients']]
                         for n in group.coefficients], axis=1)]
    # The truth inputs carry none of the measured inputs' noise: it is measured from them.
    return samples, replace(samples, inputs=columns[0], coefficients=columns[1], input_noise=None,
                            noise_growth=None)


def check_flight(path: Path, settings: OfflineSettings, group: Group) -> Flight:
    """The scoring flight with its reference derivatives (see the module docstring)."""
    sampler = replace(settings.sampler, inputs=group.inputs, coefficients=group.coefficients)
    quasi_steady = ALPHA_DOT not in group.inputs and all(n in QUASI_STEADY_INPUTS
                                                         for _, n in group.pairs)
    flight = load_flight(path, settings.vehicle, sampler,
                         pairs=group.pairs if quasi_steady else ())
    if quasi_steady:
        return flight
    derivatives = read_truth(path, ('truth/derivatives',))['truth/derivatives']
    index = derivatives.index_at(flight.samples.stamps)
    recorded = {key(c, n): derivatives.get(c, n)[index] for c, n in group.pairs}
    return replace(flight, pairs=group.pairs, reference=recorded, recorded=recorded)


@dataclass(frozen=True)
class Score:
    """One figure (coefficient NRMS or derivative error) of one aircraft and seed."""

    aircraft: str
    group: str
    figure: str            # 'nrms_CL', ... or a derivative key 'Cm_q_hat', ...
    seed: int
    values: dict[str, float]            # method → figure (relative error for derivatives)
    absolute: dict[str, float] = field(default_factory=dict)   # derivatives: median |error|
    standard_error: float = math.nan    # of network − OLS

    @property
    def loses(self) -> bool:
        """The network is worse than OLS by more than the standard error (see seed_spread)."""
        net, ols = self.values['network'], self.values['ols']
        return net > ols + self.standard_error + SAME_MODEL * abs(ols)


def _median_absolute(evaluation: Evaluation, method: str, name: str) -> float:
    """Median |error| of derivative ``name`` of ``method`` over the samples with α < 10°."""
    mask = evaluation.flight.alpha < LINEAR_ALPHA
    if not mask.any():
        return math.nan
    truth = evaluation.flight.reference[name][mask]
    return float(np.median(np.abs(evaluation.derivatives[method][name][mask] - truth)))


def figures(aircraft: str, group: str, seed: int, main: Evaluation,
            perfect: Optional[Evaluation]) -> list[Score]:
    """Every figure of one fit: NRMS per coefficient, linear-region error per derivative.

    ``perfect``: the perfect-label network's evaluation; None (the repeated flights, which fit
    none): its figures are NaN.
    """
    def limit(pick: Callable[[Evaluation], float]) -> float:
        return pick(perfect) if perfect is not None else math.nan
    out = []
    for c in main.flight.samples.coefficient_names:
        out.append(Score(aircraft, group, f'nrms_{c}', seed,
                           {'network': main.scores['network'].nrms[c],
                            'ols': main.scores['ols'].nrms[c],
                            'perfect': limit(lambda e: e.scores['network'].nrms[c])},
                           standard_error=nrms_difference_standard_error(main, c)))
    for k in main.flight.reference:
        out.append(Score(aircraft, group, k, seed,
                           {'network': main.scores['network'].linear[k],
                            'ols': main.scores['ols'].linear[k],
                            'perfect': limit(lambda e: e.scores['network'].linear[k])},
                           {'network': _median_absolute(main, 'network', k),
                            'ols': _median_absolute(main, 'ols', k),
                            'perfect': limit(lambda e: _median_absolute(e, 'network', k))},
                           linear_difference_standard_error(main, k)))
    return out


@dataclass(frozen=True)
class Calibration:
    """The σ figures of one network (aircraft, group, training seed) on one check flight.

    ``check``: a key of :data:`CALIBRATION_CHECKS`; ``n_samples``: its samples with α < 10°.
    """

    aircraft: str
    group: str
    seed: int
    check: str
    n_samples: int
    derivatives: tuple[DerivativeCalibration, ...]


def calibration_figures(aircraft: str, group: str, seed: int, model: AeroModel,
                        checks: dict[str, Flight]) -> list[Calibration]:
    """Score ``model``, carrying the noise model of its training samples, on each check."""
    return [Calibration(aircraft, group, seed, name, *calibrate_flight(model, flight))
            for name, flight in checks.items()]


@dataclass
class AircraftRun:
    """What :func:`run_aircraft` measured on one aircraft.

    ``figures``: the study's fits on the calm flight; ``calibration``: their σ on the
    checks (empty without ``StudyConfig.calibration``); ``repeats`` and ``repeat_figures``: the
    same for the network and OLS of each repeated training pair (``seed`` the repeat; empty
    without ``StudyConfig.repeats``); ``timing``: s per fit, samples per fit.
    """

    figures: list[Score] = field(default_factory=list)
    calibration: list[Calibration] = field(default_factory=list)
    repeats: list[Calibration] = field(default_factory=list)
    repeat_figures: list[Score] = field(default_factory=list)
    timing: dict[str, Any] = field(default_factory=dict)


def run_aircraft(aircraft: str, folder: Path, config: StudyConfig, *,
                 progress: Optional[Progress] = None) -> AircraftRun:
    """Fly (or reuse) the flights of ``aircraft`` in ``folder``; fit and score every group/seed."""
    paths = fly_flights(aircraft, folder, config, progress=progress)
    pairs = repeat_flights(aircraft, folder, config, progress=progress)
    settings = offline_settings(folder / VEHICLE_FILE)
    run = AircraftRun()
    for name in GROUPS:
        group = config.group(name)
        samples, perfect = training_samples(paths['train'], settings, group)
        validation = (training_samples(paths['validation'], settings, group)[0]
                      if config.guard == 'flight' else None)
        check = check_flight(paths['calm'], settings, group)
        checks = ({c: check_flight(paths[f], settings, group)
                   for c, f in CALIBRATION_CHECKS.items()} if config.calibration else {})
        ols = _ols(samples, config)
        for seed in config.seeds:
            training = replace(group.training(config.training), seed=seed)
            start = time.perf_counter()
            network, report = fit_model(samples, training, validation=validation)
            seconds = time.perf_counter() - start
            best, _ = fit_model(perfect, training)
            network = with_uncertainty(network, samples,
                                       correct_roll_gust=config.roll_gust_correction,
                                       correct_input_noise=config.input_noise_correction)
            main = evaluate(Fit(network, ols, report, len(samples)), check)
            ideal = evaluate(Fit(best, ols, report, len(perfect)), check)
            run.figures += figures(aircraft, name, seed, main, ideal)
            run.calibration += calibration_figures(aircraft, name, seed, network, checks)
            run.timing.setdefault(name, []).append(
                {'seed': seed, 'fit_s': seconds, 'samples': len(samples),
                 'epochs': report.epochs, 'ols_kept': list(report.fallback_outputs)})
            if progress is not None:
                kept = ', '.join(report.fallback_outputs) or 'none'
                progress(f'{aircraft} {name} seed {seed}: fit {seconds:.1f} s, '
                         f'{report.epochs} epochs, OLS kept for {kept}')
        for r, pair in enumerate(pairs):
            fit = _repeat_fit(pair, settings, group, config, r)
            run.repeats += calibration_figures(aircraft, name, r, fit.network, checks)
            run.repeat_figures += figures(aircraft, name, r, evaluate(fit, check), None)
            if progress is not None:
                progress(f'{aircraft} {name} repeat {r}: fitted and scored')
    return run


def _ols(samples: SampleSet, config: StudyConfig) -> OlsModel:
    """OLS on ``samples``, its slopes moved by the corrections the config asks for.

    The roll gust's bias and the inputs' noise: the same shifts ``with_uncertainty`` gives the
    network.
    """
    ols = OlsModel.fit(samples)
    shifted = ols
    gust = roll_gust_bias(samples) if config.roll_gust_correction else None
    if gust is not None and gust.correctable:
        shifted = shifted.shifted(gust.shift, gust.centre)
    if config.input_noise_correction:      # samples OLS could fit are finite
        denoise = input_noise_correction(samples, ols)
        if denoise.correctable:
            shifted = shifted.shifted(denoise.shift, denoise.centre)
    return shifted


def _repeat_fit(pair: dict[str, Path], settings: OfflineSettings, group: Group,
                config: StudyConfig, repeat: int) -> Fit:
    """Both models of one repeated training pair (training seed: repeat).

    The network carries the noise model of its samples, as the study's networks do.
    """
    samples = training_samples(pair['train'], settings, group)[0]
    validation = (training_samples(pair['validation'], settings, group)[0]
                  if config.guard == 'flight' else None)
    training = replace(group.training(config.training), seed=repeat)
    network, report = fit_model(samples, training, validation=validation)
    network = with_uncertainty(network, samples, correct_roll_gust=config.roll_gust_correction,
                               correct_input_noise=config.input_noise_correction)
    return Fit(network, _ols(samples, config), report, len(samples))


def run_study(folder: Path, config: StudyConfig = StudyConfig(), *,
              progress: Optional[Progress] = None) -> dict[str, Any]:
    """The whole study; flights are kept in ``folder/<aircraft>/`` and reused when present."""
    runs = {a: run_aircraft(a, folder / a, config, progress=progress) for a in config.aircraft}
    return {'config': config, 'figures': [f for r in runs.values() for f in r.figures],
            'calibration': [c for r in runs.values() for c in r.calibration],
            'repeats': [c for r in runs.values() for c in r.repeats],
            'repeat_figures': [f for r in runs.values() for f in r.repeat_figures],
            'timing': {a: r.timing for a, r in runs.items()}}


def summary(rows: Sequence[Score]) -> list[dict[str, Any]]:
    """Per aircraft and figure: median and range over seeds of each method, SE, seeds losing."""
    groups: dict[tuple[str, str, str], list[Score]] = {}
    for r in rows:
        groups.setdefault((r.aircraft, r.group, r.figure), []).append(r)
    out = []
    for (aircraft, group, figure), rs in groups.items():
        entry: dict[str, Any] = {'aircraft': aircraft, 'group': group, 'figure': figure}
        for m in METHODS:
            v = [r.values[m] for r in rs]
            entry[m] = {'median': statistics.median(v), 'min': min(v), 'max': max(v)}
            if rs[0].absolute:
                entry[m]['median_absolute'] = statistics.median(r.absolute[m] for r in rs)
        entry['standard_error'] = statistics.median(r.standard_error for r in rs)
        entry['seeds_losing'] = sum(r.loses for r in rs)
        entry['seeds'] = len(rs)
        entry['network_over_ols'] = entry['network']['median'] / entry['ols']['median'] \
            if entry['ols']['median'] > 0 else math.nan
        out.append(entry)
    return out


def to_json(result: dict[str, Any]) -> dict[str, Any]:
    """JSON-able form of :func:`run_study`'s result (NaN as None)."""
    def clean(value: Any) -> Any:
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value
    def calibrated(rows: Sequence[Calibration]) -> list[dict[str, Any]]:
        return [{**vars(c), 'derivatives': [{**vars(d), 'sharpness': d.sharpness}
                                            for d in c.derivatives]} for c in rows]
    return clean({'config': result['config'].to_dict(), 'summary': summary(result['figures']),
                  'per_seed': [vars(f) for f in result['figures']],
                  'calibration': calibrated(result['calibration']),
                  'repeats': calibrated(result['repeats']),
                  'repeat_figures': [vars(f) for f in result['repeat_figures']],
                  'timing': result['timing']})


def format_table(rows: Sequence[Score]) -> str:
    """Markdown: per aircraft and figure, OLS, the network over seeds, the perfect-label limit.

    Coefficients: NRMS on the calm flight; derivatives: median relative error for α < 10°.
    """
    lines = ['| aircraft | figure | OLS | network median | network min–max | perfect-label '
             'limit | network / OLS | median SE | seeds losing > SE |',
             '|---|---|---|---|---|---|---|---|---|']
    for e in summary(rows):
        n = e['network']
        lines.append(f'| {e["aircraft"]} | {e["figure"]} | {e["ols"]["median"]:.4f} | '
                     f'{n["median"]:.4f} | {n["min"]:.4f}–{n["max"]:.4f} | '
                     f'{e["perfect"]["median"]:.4f} | {e["network_over_ols"]:.2f} | '
                     f'{e["standard_error"]:.4f} | {e["seeds_losing"]}/{e["seeds"]} |')
    return '\n'.join(lines)


def format_calibration_table(rows: Sequence[Calibration]) -> str:
    """Markdown: per aircraft, seed and derivative, each check's truth, σ, coverage, sharpness.

    Figures outside the targets (coverage 0.80-0.98, half-width / median error ≤ 4) are in
    bold and listed below the table.
    """
    checks = list(dict.fromkeys(r.check for r in rows))
    cells: dict[tuple[str, int, str], dict[str, DerivativeCalibration]] = {}
    for r in rows:
        for d in r.derivatives:
            cells.setdefault((r.aircraft, r.seed, d.name), {})[r.check] = d
    lines = ['| aircraft | seed | derivative | '
             + ' | '.join(f'{c}: truth | {c}: median σ | {c}: coverage | {c}: half-width / error'
                          for c in checks) + ' |',
             '|---|---|---|' + '---|' * 4 * len(checks)]
    misses = []
    for (aircraft, seed, name), by_check in cells.items():
        line = f'| {aircraft} | {seed} | {name} |'
        for c in checks:
            d = by_check[c]
            covered = COVERAGE_TARGET[0] <= d.coverage <= COVERAGE_TARGET[1]
            sharp = d.sharpness <= SHARPNESS_TARGET
            coverage, sharpness = f'{d.coverage:.3f}', f'{d.sharpness:.2f}'
            line += (f' {d.truth:.4g} | {d.median_std:.3g} | '
                     f'{coverage if covered else f"**{coverage}**"} | '
                     f'{sharpness if sharp else f"**{sharpness}**"} |')
            if not covered:
                misses.append(f'{aircraft} {name} {c} coverage {coverage}')
            if not sharp:
                misses.append(f'{aircraft} {name} {c} half-width/error {sharpness}')
        lines.append(line)
    lines += ['', f'Outside the targets: {"; ".join(misses) or "none"}.']
    return '\n'.join(lines)


@dataclass(frozen=True)
class AcrossFlights:
    """One derivative on one check, scored over the repeated training flights.

    ``coverage``: the mean over flights of each flight's coverage; ``reaching``: the flights
    whose coverage reaches 0.80; ``sharpness``: 1.645 × the median σ over the median error
    (medians over flights of each flight's medians); ``relative``: each flight's median |error|
    / |truth|; ``standardized``: each flight's median |error| / median σ (:attr:`scale`).
    """

    aircraft: str
    name: str
    check: str
    coverage: float
    reaching: int
    sharpness: float
    relative: tuple[float, ...]
    standardized: tuple[float, ...]

    @property
    def covered(self) -> bool:
        """Coverage inside the target band."""
        return COVERAGE_TARGET[0] <= self.coverage <= COVERAGE_TARGET[1]

    @property
    def sharp(self) -> bool:
        """Half-width / error at most the target."""
        return self.sharpness <= SHARPNESS_TARGET

    @cached_property
    def scale(self) -> tuple[float, tuple[float, float]]:
        """The factor the σ needs over the flights and its 90 % interval (:func:`sigma_scale`).

        The errors are steady along a flight, so each flight's coverage is about 0 or 1 and
        the band 0.80-0.98 is met on six flights only by five covering (a calibrated σ: 35 %
        of the time); the standardized errors test the σ against the flights' scatter.
        """
        return sigma_scale(self.standardized)

    @property
    def verdict(self) -> str:
        """'consistent' (the scale's interval holds 1), 'too wide' or 'too narrow'."""
        low, high = self.scale[1]
        return 'too wide' if high < 1.0 else 'too narrow' if low > 1.0 else 'consistent'


def across_flights(rows: Sequence[Calibration]) -> list[AcrossFlights]:
    """Per aircraft, derivative and check, the σ of the repeated flights ``rows`` scored."""
    cells: dict[tuple[str, str, str], list[DerivativeCalibration]] = {}
    for r in rows:
        for d in r.derivatives:
            cells.setdefault((r.aircraft, d.name, r.check), []).append(d)
    out = []
    for (aircraft, name, check), ds in cells.items():
        error = statistics.median(d.median_error for d in ds)
        sharpness = (Z90 * statistics.median(d.median_std for d in ds) / error if error > 0
                     else math.inf)
        out.append(AcrossFlights(
            aircraft, name, check, statistics.mean(d.coverage for d in ds),
            sum(d.coverage >= COVERAGE_TARGET[0] for d in ds), sharpness,
            tuple(d.median_error / abs(d.truth) if d.truth else math.nan for d in ds),
            tuple(d.median_error / d.median_std if d.median_std > 0 else math.inf for d in ds)))
    return out


def format_repeats_table(rows: Sequence[Calibration]) -> str:
    """Markdown: :func:`across_flights` per aircraft, derivative and check, then the counts.

    Figures outside the targets (coverage 0.80-0.98, half-width / error ≤ 4) are in bold, as
    are σ scales whose 90 % interval excludes 1 (:attr:`AcrossFlights.scale`).
    """
    lines = ['| aircraft | derivative | check | flights | coverage | flights ≥ 0.80 | '
             'half-width / error | σ scale [90 % interval] | relative error: median | largest |',
             '|---|---|---|---|---|---|---|---|---|---|']
    figures = across_flights(rows)
    for f in figures:
        cov, hw = f'{f.coverage:.2f}', f'{f.sharpness:.2f}'
        scale, (low, high) = f.scale
        sc = f'{scale:.2f} [{low:.2f}, {high:.2f}]'
        lines.append(f'| {f.aircraft} | {f.name} | {f.check} | {len(f.relative)} | '
                     f'{cov if f.covered else f"**{cov}**"} | {f.reaching} | '
                     f'{hw if f.sharp else f"**{hw}**"} | '
                     f'{sc if f.verdict == "consistent" else f"**{sc}** {f.verdict}"} | '
                     f'{statistics.median(f.relative):.3f} | {max(f.relative):.3f} |')
    meet = sum(f.covered and f.sharp for f in figures)
    saturated = sum(f.coverage > COVERAGE_TARGET[1] for f in figures)
    below = sum(f.coverage < COVERAGE_TARGET[0] for f in figures)
    wide = sum(not f.sharp for f in figures)
    lines += ['', f'{len(figures)} figures: {meet} meet the target, {saturated} saturated '
              f'(> {COVERAGE_TARGET[1]}), {below} below {COVERAGE_TARGET[0]:.2f}, {wide} '
              f'wider than {SHARPNESS_TARGET:g}.',
              '', "Against the scatter over the flights (the σ scale's 90 % interval): "
              + ', '.join(f'{sum(f.verdict == v for f in figures)} {v}'
                          for v in ('consistent', 'too wide', 'too narrow'))
              + ". Each flight's interval holding its median truth (a calibrated σ: 0.90): "
              + ', '.join(f'{check} {pooled:.2f} of {n}'
                          for check, (pooled, n) in pooled_coverage(figures).items()) + '.']
    return '\n'.join(lines)


def pooled_coverage(figures: Sequence[AcrossFlights]) -> dict[str, tuple[float, int]]:
    """Per check, the fraction of (figure, flight) whose median error is within 1.645σ, and N."""
    out = {}
    for check in dict.fromkeys(f.check for f in figures):
        z = [v for f in figures if f.check == check for v in f.standardized]
        out[check] = (sum(v <= Z90 for v in z) / len(z), len(z))
    return out


@dataclass(frozen=True)
class PairedAcrossFlights:
    """One figure of one aircraft, network against OLS over the repeated training flights.

    ``difference``: each flight's network − OLS figure (both fitted to that flight's samples,
    scored on the calm flight); ``flights_losing``: flights where the network loses by more
    than that flight's own standard error (:attr:`Score.loses`).
    """

    aircraft: str
    figure: str
    network: tuple[float, ...]
    ols: tuple[float, ...]
    flights_losing: int

    @property
    def difference(self) -> np.ndarray:
        """Network − OLS per flight."""
        return np.subtract(self.network, self.ols)

    @property
    def standard_error(self) -> float:
        """Of the mean difference: the flights' spread / √n (NaN for one flight)."""
        n = len(self.network)
        return float(np.std(self.difference, ddof=1) / math.sqrt(n)) if n > 1 else math.nan

    @property
    def loses(self) -> bool:
        """The mean difference exceeds its standard error (plus :data:`SAME_MODEL` × OLS)."""
        return bool(np.mean(self.difference)
                    > self.standard_error + SAME_MODEL * abs(float(np.mean(self.ols))))

    @property
    def differs(self) -> bool:
        """The network is not OLS on some flight (a difference beyond :data:`SAME_MODEL`)."""
        return bool(np.any(np.abs(self.difference) > SAME_MODEL * np.abs(self.ols)))

    @property
    def chance_of_losing(self) -> float:
        """P(:attr:`loses`) were the network exactly as good as OLS, P(t_{n−1} > 1).

        0 where it is OLS on every flight; NaN for one flight.
        """
        n = len(self.network)
        if n < 2:
            return math.nan
        return student_t_sf(1.0, n - 1) if self.differs else 0.0

    @property
    def p_value(self) -> float:
        """One-sided paired t-test of "the network is worse": P(t_{n−1} > mean / SE).

        NaN where it is OLS on every flight or for one flight. The differences are not
        Gaussian where the guard keeps the network on some flights only: read it as approximate.
        """
        n = len(self.network)
        if not self.differs or n < 2:
            return math.nan
        mean, se = float(np.mean(self.difference)), self.standard_error
        if se == 0.0:
            return 0.0 if mean > 0 else 1.0
        return student_t_sf(mean / se, n - 1)


def paired_across_flights(rows: Sequence[Score]) -> list[PairedAcrossFlights]:
    """Per aircraft and figure, the repeated flights' network and OLS figures (``rows``)."""
    cells: dict[tuple[str, str], list[Score]] = {}
    for r in rows:
        cells.setdefault((r.aircraft, r.figure), []).append(r)
    return [PairedAcrossFlights(a, f, tuple(r.values['network'] for r in rs),
                                tuple(r.values['ols'] for r in rs), sum(r.loses for r in rs))
            for (a, f), rs in cells.items()]


def format_paired_table(rows: Sequence[Score]) -> str:
    """Markdown: :func:`paired_across_flights` per aircraft and figure, then the losses.

    A mean difference beyond its standard error over the flights is in bold; the one-sided p
    is :attr:`PairedAcrossFlights.p_value`, and :func:`significance_summary` closes the table.
    """
    lines = ['| aircraft | figure | flights | OLS median | network median | network / OLS | '
             'mean network − OLS | its SE over flights | one-sided p | flights losing > own SE |',
             '|---|---|---|---|---|---|---|---|---|---|']
    paired = paired_across_flights(rows)
    for f in paired:
        ols, net = statistics.median(f.ols), statistics.median(f.network)
        mean = f'{np.mean(f.difference):+.4f}'
        lines.append(f'| {f.aircraft} | {f.figure} | {len(f.network)} | {ols:.4f} | '
                     f'{net:.4f} | {net / ols if ols > 0 else math.nan:.2f} | '
                     f'{f"**{mean}**" if f.loses else mean} | {f.standard_error:.4f} | '
                     f'{"–" if math.isnan(f.p_value) else f"{f.p_value:.3f}"} | '
                     f'{f.flights_losing}/{len(f.network)} |')
    losing = [f'{f.aircraft} {f.figure}' for f in paired if f.loses]
    lines += ['', f'{len(paired)} figures: {len(losing)} where the network loses to OLS by more '
              f'than the standard error over the flights ({", ".join(losing) or "none"}).',
              '', significance_summary(paired)]
    return '\n'.join(lines)


def significance_summary(paired: Sequence[PairedAcrossFlights], alpha: float = 0.05) -> str:
    """How many of ``paired``'s losses chance alone would give, and which differences are real.

    An estimator exactly as good as OLS would lose beyond one standard error on about
    Σ :attr:`~PairedAcrossFlights.chance_of_losing` of the figures where it is not OLS. A
    loss (a win) is significant at ``alpha`` when its one-sided p-value
    (:attr:`~PairedAcrossFlights.p_value`, or 1 − it), Holm-adjusted over every such figure,
    is below it.
    """
    tested = [f for f in paired if f.differs]
    expected = sum(f.chance_of_losing for f in tested)
    parts = []
    for word, p_values in (('worse', [f.p_value for f in tested]),
                           ('better', [1.0 - f.p_value for f in tested])):
        adjusted = holm_adjusted(p_values)
        named = [f'{f.aircraft} {f.figure} (Holm p {q:.3f})'
                 for f, q in zip(tested, adjusted) if q < alpha]
        least = min(zip(adjusted, tested), key=lambda x: x[0], default=None)
        smallest = ('' if least is None or least[0] < alpha else
                    f'; smallest Holm p {least[0]:.3f}, {least[1].aircraft} {least[1].figure}')
        raw = sum(p < alpha for p in p_values)
        parts.append(f'{word} on {len(named)} ({", ".join(named) or "none"}{smallest}; '
                     f'{raw} before the correction)')
    return (f'The network is not OLS on some flight in {len(tested)} figures. Were it exactly '
            f'as good as OLS it would lose beyond one standard error on about {expected:.1f} '
            f'of them by chance, and at p < {alpha:g} on about {alpha * len(tested):.1f}. '
            f'Significant at {alpha:g} after Holm’s correction over those {len(tested)} '
            f'(one-sided paired t-tests over the flights): the network {parts[0]}; '
            f'{parts[1]}.')


def repeats_figure(rows: Sequence[Calibration], path: 'str | Path') -> None:
    """Every :func:`across_flights` figure's coverage and σ scale (PNG).

    Left: coverage against half-width / error; right: the σ scale with its 90 % interval
    against the median relative error.
    """
    figures = across_flights(rows)
    fig = Figure(figsize=(14.0, 5.5))
    ax, right = fig.subplots(1, 2)
    ax.axhspan(*COVERAGE_TARGET, xmax=1.0, color='0.9', zorder=0)
    ax.axvline(SHARPNESS_TARGET, color='k', lw=0.8, ls='--')
    for aircraft in dict.fromkeys(f.aircraft for f in figures):
        mine = [f for f in figures if f.aircraft == aircraft]
        ax.scatter([min(f.sharpness, 1e3) for f in mine], [f.coverage for f in mine],
                   label=aircraft, s=18)
        scales = np.array([[f.scale[0], *f.scale[1]] for f in mine]).clip(1e-3, 1e3)
        right.errorbar([max(statistics.median(f.relative), 1e-4) for f in mine], scales[:, 0],
                       yerr=[scales[:, 0] - scales[:, 1], scales[:, 2] - scales[:, 0]],
                       fmt='o', ms=4, lw=0.8, label=aircraft)
    ax.set_xscale('log')
    ax.set_xlabel('half-width of the 90 % interval / median error (target ≤ 4)')
    ax.set_ylabel('coverage, mean over flights (target band shaded)')
    ax.set_title(f'σ across {max(len(f.relative) for f in figures) if figures else 0} '
                 'training flights per aircraft: every derivative and check')
    ax.legend(fontsize='small')
    right.axhline(1.0, color='k', lw=0.8, ls='--')
    right.set_xscale('log')
    right.set_yscale('log')
    right.set_xlabel('relative error, median over flights')
    right.set_ylabel('σ scale: RMS of error / σ over flights, 90 % interval')
    right.set_title('the σ against the scatter of the errors')
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    atomic_write_bytes(path, buf.getvalue())


def figure(rows: Sequence[Score], path: 'str | Path') -> None:
    """Network / OLS and perfect-label / OLS (median over seeds) per figure and aircraft (PNG)."""
    entries = summary(rows)
    names = list(dict.fromkeys(e['figure'] for e in entries))
    aircraft = list(dict.fromkeys(e['aircraft'] for e in entries))
    fig = Figure(figsize=(max(8.0, 0.6 * len(names)), 7.0))
    axes = fig.subplots(2, 1, sharex=True)
    width = 0.8 / max(len(aircraft), 1)
    for ax, method in zip(axes, ('network', 'perfect')):
        for i, a in enumerate(aircraft):
            ratio = {e['figure']: e[method]['median'] / e['ols']['median']
                     for e in entries if e['aircraft'] == a and e['ols']['median'] > 0}
            ax.bar(np.arange(len(names)) + (i - (len(aircraft) - 1) / 2) * width,
                   [ratio.get(n, math.nan) for n in names], width, label=a)
        ax.axhline(1.0, color='k', lw=0.8)
        ax.set_yscale('log')
        ax.set_ylabel(f'{"network" if method == "network" else "perfect-label limit"} / OLS')
    axes[0].legend(ncol=len(aircraft), fontsize='small')
    axes[0].set_title('JSBSim calm flight: error relative to OLS (median over seeds; < 1 is '
                      'better)')
    axes[1].set_xticks(np.arange(len(names)), names, rotation=60, ha='right')
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    atomic_write_bytes(path, buf.getvalue())


def paired_figure(rows: Sequence[Score], path: 'str | Path') -> None:
    """The mean network − OLS difference over the repeated flights, ±1 SE, relative to OLS (PNG).

    One marker per aircraft and figure; a bar wholly right of 0 is a loss beyond its standard
    error (:attr:`PairedAcrossFlights.loses`).
    """
    paired = [f for f in paired_across_flights(rows) if np.mean(f.ols) > 0]
    names = list(dict.fromkeys(f.figure for f in paired))
    aircraft = list(dict.fromkeys(f.aircraft for f in paired))
    fig = Figure(figsize=(8.0, max(5.0, 0.3 * len(names) * max(len(aircraft), 1) ** 0.5)))
    ax = fig.subplots()
    step = 0.8 / max(len(aircraft), 1)
    for i, a in enumerate(aircraft):
        mine = [(j, f) for j, n in enumerate(names) for f in paired
                if (f.aircraft, f.figure) == (a, n)]
        scale = np.array([np.mean(f.ols) for _, f in mine])
        ax.errorbar(np.array([np.mean(f.difference) for _, f in mine]) / scale,
                    [j + (i - (len(aircraft) - 1) / 2) * step for j, _ in mine],
                    xerr=np.array([f.standard_error for _, f in mine]) / scale,
                    fmt='o', ms=3, capsize=2, label=a)
    ax.axvline(0.0, color='k', lw=0.8)
    ax.set_xscale('symlog', linthresh=0.01)
    ax.set_yticks(np.arange(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlabel('(network − OLS) / OLS, mean over the repeated flights ± its standard error '
                  '(> 0: network worse)')
    ax.set_title('JSBSim calm flight: network against OLS, each fitted to the same flight')
    ax.legend(fontsize='small')
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format='png')
    atomic_write_bytes(path, buf.getvalue())
