"""``aero-sysid fit BAG [BAG ...] --vehicle FILE --model OUT``: sample bags, train, save.

The parameter file is read as the nodes read it: the vehicle block, the ``sampler`` node's
section for the sampler settings with the offline defaults for what it leaves unset (centred
differentiator, window and largest gap from the measured rates: :mod:`~.samples`), and
the ``trainer`` node's ``training.*`` settings, which the options below override. ``--axes``
(like the ``sampler.axes`` parameter, which it overrides) picks the model's inputs and
coefficients from :data:`~aero_sysid.sampling.samples.AXES`: longitudinal, lateral or full.
The model is written atomically; an existing ``OUT`` is kept unless ``--overwrite``. Where a
bag's measured wind rotates the air beyond :data:`~.samples.GUST_HINT` of the body rate and
the inputs lack that rate's gust input, ``fit`` says to list it (docs/interface.md).
``--correct-roll-gust`` moves the slopes by the roll gust's predicted bias
(:mod:`~aero_sysid.identification.roll_gust`) where the flight allows a correction;
``--correct-input-noise`` by the errors-in-variables correction of the inputs whose measured
noise is white (:mod:`~aero_sysid.identification.errors_in_variables`).
"""

import argparse
from dataclasses import replace
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from aero_sysid.commands.samples import (
    add_window_arguments,
    GUST_HINT,
    gust_rotation,
    gust_rotation_text,
    measured_note,
    measured_samples,
    offline_settings,
    propulsion_note,
)
from aero_sysid.errors import ConfigError
from aero_sysid.estimation.estimator import derivative_verdicts
from aero_sysid.identification.checkpoint import check_model_output, save_model
from aero_sysid.identification.errors_in_variables import why_uncorrected
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.roll_gust import MAX_ROLL_GUST_SHARE
from aero_sysid.identification.training import fit_model, TrainingConfig
from aero_sysid.identification.training_parameters import training_config_from, TRAINING_SPECS
from aero_sysid.identification.uncertainty import (
    input_noise_correction_of,
    NoiseModel,
    slope_disagreements,
    with_uncertainty,
)
from aero_sysid.messages.topics import add_topic_arguments, topic_names
from aero_sysid.parameters import node_values
from aero_sysid.sampling.samples import AXES, MODEL_INPUTS, SampleSet

# Option → TrainingConfig field.
_OVERRIDES = {'hidden': 'hidden', 'ensemble': 'ensemble', 'epochs': 'max_epochs',
              'learning_rate': 'learning_rate', 'loss': 'loss', 'seed': 'seed',
              'mlp_inputs': 'mlp_inputs'}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid fit``."""
    parser.add_argument('bags', nargs='+', type=Path, metavar='BAG', help='rosbag2 directories')
    parser.add_argument('--vehicle', type=Path, required=True,
                        help='ROS 2 parameter file (vehicle block, sampler/trainer sections)')
    parser.add_argument('--model', type=Path, required=True, help='output checkpoint file')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing model')
    parser.add_argument('--correct-roll-gust', action='store_true',
                        help='move the slopes by the bias the roll gust predicted from the '
                             'measured vertical gust puts on them, where it is below the cap '
                             '(otherwise the σ carries it; docs/results.md)')
    parser.add_argument('--correct-input-noise', action='store_true',
                        help="move the slopes by the errors-in-variables correction of the "
                             "inputs' measured noise, for the inputs whose noise measurement is "
                             'white (calm air; otherwise the σ carries the bias; '
                             'docs/results.md)')
    parser.add_argument('--axes', choices=tuple(AXES),
                        help='axis set of inputs and coefficients (default: the sampler '
                        'section, i.e. sampler.axes or sampler.inputs/coefficients)')
    add_topic_arguments(parser)
    add_window_arguments(parser)
    group = parser.add_argument_group('training options (override the parameter file)')
    group.add_argument('--hidden', type=int, nargs='+', metavar='W', help='hidden widths')
    group.add_argument('--ensemble', type=int, metavar='K', help='ensemble members')
    group.add_argument('--epochs', type=int, metavar='N', help='maximum epochs')
    group.add_argument('--learning-rate', type=float, metavar='LR', help='Adam learning rate')
    group.add_argument('--loss', choices=('mse', 'huber'), help='training loss')
    group.add_argument('--seed', type=int, help='random seed')
    group.add_argument('--mlp-inputs', nargs='+', metavar='NAME', type=_input_name,
                       help='the inputs the MLP sees; the others enter linearly, one slope '
                            'each (e.g. the kinematic inputs: controls linear)')


def _input_name(name: str) -> str:
    """An input name the sampler knows (argparse type of ``--mlp-inputs``)."""
    if name not in MODEL_INPUTS:
        raise argparse.ArgumentTypeError(
            f'unknown input {name!r}; one of {", ".join(MODEL_INPUTS)}')
    return name


def _moved_slopes(before: AeroModel, after: AeroModel, samples: SampleSet,
                  inputs: Sequence[str] = ('p_hat',)) -> str:
    """The slopes over ``inputs`` of ``before`` → ``after`` at the samples' median inputs."""
    median = np.median(samples.select(before.input_names).inputs, axis=0)
    was, now = before.evaluate_one(median)[1], after.evaluate_one(median)[1]
    moved = []
    for name in inputs:
        j = before.input_names.index(name)
        moved += [f'{c}/{name} {a:+.4g} → {b:+.4g}'
                  for c, a, b in zip(before.output_names, was[:, j], now[:, j]) if a != b]
    return ', '.join(moved)


def _why_uncorrected(noise: Optional[NoiseModel]) -> str:
    """Why ``--correct-roll-gust`` moved nothing, from the noise model it left."""
    if noise is None or noise.roll_gust is None:
        return ('the samples carry no roll-gust exposure (sampler.roll_gust false, or p_hat or '
                'Cl not in the model)')
    if noise.roll_gust_share >= MAX_ROLL_GUST_SHARE:
        return 'the predicted gust hides the roll damping beyond the cap, which flags it instead'
    return ('this flight predicts no roll gust (no measured wind, calm air, or a roll rate '
            'that does not follow the gust)')


def training_config(args: argparse.Namespace) -> TrainingConfig:
    """The parameter file's training settings with the command-line options applied."""
    config = training_config_from(node_values(args.vehicle, 'trainer', TRAINING_SPECS))
    given = {field: getattr(args, option) for option, field in _OVERRIDES.items()
             if getattr(args, option) is not None}
    return replace(config, **given) if given else config


def run(args: argparse.Namespace) -> int:
    """Train on the bags and write the model; returns 0."""
    check_model_output(args.model, args.overwrite)
    settings = offline_settings(args.vehicle)
    if args.axes:
        inputs, coefficients = AXES[args.axes]
        settings = replace(settings, sampler=replace(settings.sampler, inputs=inputs,
                                                     coefficients=coefficients))
    vehicle = settings.vehicle
    print(f'aero-sysid fit: sampler settings: {settings.describe()}')
    config = training_config(args)
    for option in ('correct_roll_gust', 'correct_input_noise'):
        if getattr(args, option) and not config.linear_path:
            raise ConfigError(f'--{option.replace("_", "-")} moves the slopes through the '
                              'linear path: it needs training.linear_path true')
    names = topic_names(args)
    sets = [measured_samples(bag, settings, args, names=names) for bag in args.bags]
    samples = SampleSet.concatenate(sets)
    for bag in args.bags:     # the air's rotation the gyro misses, where an input could take it
        large = {g: v for g, v in gust_rotation(bag, settings, args, names)[0].items()
                 if v > GUST_HINT}
        if large:
            print(f'aero-sysid fit: {bag}: {gust_rotation_text(large)}: the damping '
                  f'derivatives come out biased unless sampler.inputs lists '
                  f'{", ".join(large)} beside the rates (docs/interface.md)')
    print(f'aero-sysid fit: {propulsion_note(samples)}; {measured_note(samples)}')
    print(f'aero-sysid fit: {len(samples)} samples from {len(sets)} bag(s); training '
          f'{"x".join(map(str, config.hidden))} x{config.ensemble} on '
          f'{", ".join(samples.coefficient_names)} over {", ".join(samples.input_names)}')
    model, report = fit_model(samples, config)
    fitted = model
    try:   # the noise model behind every estimate's σ (see identification/uncertainty.py)
        model = with_uncertainty(model, samples, correct_roll_gust=args.correct_roll_gust,
                                 correct_input_noise=args.correct_input_noise)
    except ValueError as exc:
        print(f'aero-sysid fit: no uncertainty model ({exc}); estimates will carry σ = NaN')
    noise = NoiseModel.from_model(model)
    if noise is not None and noise.roll_gust_note():
        print(f'aero-sysid fit: {noise.roll_gust_note()}')
    if noise is not None and noise.roll_gust_corrected:
        both = ' (with the input-noise correction)' if noise.input_noise_corrected else ''
        print(f'aero-sysid fit: roll-gust correction at the median condition{both}: '
              f'{_moved_slopes(fitted, model, samples)}')
    elif args.correct_roll_gust:
        print(f'aero-sysid fit: no roll-gust correction: {_why_uncorrected(noise)}')
    if noise is not None and noise.input_noise_corrected:
        rough = [n for n in model.input_names if n not in noise.input_noise_corrected]
        print(f'aero-sysid fit: slopes corrected for the measured noise of '
              f'{", ".join(noise.input_noise_corrected)}'
              + (f' (not {", ".join(rough)}: a noise measurement that grows with the lag, or '
                 'noise above half the variance the flight gives them; the σ carries their '
                 'bias)' if rough else '')
              + f'; at the median condition: '
              f'{_moved_slopes(fitted, model, samples, noise.input_noise_corrected)}')
    elif args.correct_input_noise and noise is not None:
        print(f'aero-sysid fit: no input-noise correction: '
              f'{why_uncorrected(input_noise_correction_of(fitted, samples))}')
    # Recorded for replay and the estimator, which warn when their vehicle differs; save_model
    # refuses (writes nothing) a model that would not load.
    save_model(model.with_metadata(vehicle=vehicle.to_parameters()), args.model)
    rmse = ', '.join(f'{k} {v:.3g}' for k, v in report.validation_rmse.items()) or 'n/a'
    fallback = f'; OLS kept for {", ".join(report.fallback_outputs)}' \
        if report.fallback_outputs else ''
    if report.rough_outputs:
        fallback += (f' ({", ".join(report.rough_outputs)}: the network\'s slopes are not '
                     'resolved by this flight: they vary on the scale of the input noise or '
                     'flatten where the flight sat at trim)')
    if report.structured_outputs:
        fallback += (f'; network kept for {", ".join(report.structured_outputs)} although its '
                     'slopes vary on the scale of the input noise: it predicts the held-out '
                     f'data far better than least squares (below {config.structure_ratio:g} of '
                     'its error), structure least squares lacks, such as a kink')
    print(f'aero-sysid fit: {report.epochs} epochs in {report.wall_time_s:.1f} s, validation '
          f'RMSE {rmse}{fallback}; wrote {args.model}')
    print('aero-sysid fit: derivatives at the median condition, ±2σ:')
    for line in derivative_verdicts(model, samples.select(model.input_names).inputs):
        print(f'  {line}')
    try:   # the fit against least squares on the same data, before any correction of both
        disagreements = slope_disagreements(fitted, samples)
    except ValueError as exc:
        disagreements = []
        print(f'aero-sysid fit: no slope check against least squares ({exc})')
    for d in disagreements:
        print(f'aero-sysid fit: WARNING {d.describe()}')
    return 0
