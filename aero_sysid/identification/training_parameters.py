"""The trainer's ``training.*`` parameters, shared by the trainer node and ``aero-sysid fit``.

Kept apart from :mod:`aero_sysid.nodes.parameters` because it imports the training code (and
so torch), which the sampler and estimator nodes do not need.
"""

from typing import Any, Mapping

from aero_sysid.identification.network import ACTIVATIONS
from aero_sysid.identification.training import LOSSES, TrainingConfig
from aero_sysid.parameters import ParameterSpec
from aero_sysid.sampling.samples import MODEL_INPUTS

_DEFAULT_TRAINING = TrainingConfig()
_INPUT_NAMES = MODEL_INPUTS
# Architecture and seed are fixed for a trainer's life (a checkpoint must match them); the
# optimisation settings may change between two updates.
TRAINING_SPECS = (
    ParameterSpec('training.hidden', list(_DEFAULT_TRAINING.hidden), 'hidden-layer widths',
                  read_only=True),
    ParameterSpec('training.activation', _DEFAULT_TRAINING.activation, 'hidden activation',
                  choices=tuple(sorted(ACTIVATIONS)), read_only=True),
    ParameterSpec('training.linear_path', _DEFAULT_TRAINING.linear_path,
                  'add a linear input-to-output path (started at least squares)',
                  read_only=True),
    ParameterSpec('training.ensemble', _DEFAULT_TRAINING.ensemble,
                  'ensemble members, each from its own seed', minimum=1, read_only=True),
    ParameterSpec('training.seed', _DEFAULT_TRAINING.seed, 'random seed', read_only=True),
    ParameterSpec('training.learning_rate', _DEFAULT_TRAINING.learning_rate,
                  'Adam learning rate', minimum=0.0),
    ParameterSpec('training.weight_decay', _DEFAULT_TRAINING.weight_decay,
                  'L2 weight on the MLP weight matrices', minimum=0.0),
    ParameterSpec('training.linear_decay', _DEFAULT_TRAINING.linear_decay,
                  'L2 pull of the linear path toward least squares', minimum=0.0),
    ParameterSpec('training.max_epochs', _DEFAULT_TRAINING.max_epochs,
                  'optimiser epochs per training run (the time budget may stop it sooner)',
                  minimum=0),
    ParameterSpec('training.batch_size', _DEFAULT_TRAINING.batch_size or 0,
                  'minibatch size; 0 = full batch', minimum=0),
    ParameterSpec('training.lbfgs_polish', _DEFAULT_TRAINING.lbfgs_polish,
                  'L-BFGS iterations after Adam (0 = none)', minimum=0),
    ParameterSpec('training.validation_fraction', _DEFAULT_TRAINING.validation_fraction,
                  'share of samples held out for validation', minimum=0.0, maximum=0.5),
    ParameterSpec('training.validation_blocks', _DEFAULT_TRAINING.validation_blocks,
                  'contiguous held-out blocks', minimum=1),
    ParameterSpec('training.patience', _DEFAULT_TRAINING.patience or 0,
                  'epochs without validation improvement before stopping; 0 = never',
                  minimum=0),
    ParameterSpec('training.loss', _DEFAULT_TRAINING.loss, 'training loss', choices=LOSSES),
    ParameterSpec('training.huber_delta', _DEFAULT_TRAINING.huber_delta,
                  'Huber threshold, robust residual standard deviations', minimum=0.0),
    ParameterSpec('training.mlp_inputs', list(_INPUT_NAMES),
                  'inputs the MLP may see (default: all); the others enter linearly, one slope '
                  'each', choices=_INPUT_NAMES, read_only=True),
    ParameterSpec('training.guard_ols', _DEFAULT_TRAINING.guard_ols,
                  'fall back to least squares per coefficient where the network validates '
                  'worse'),
    ParameterSpec('training.roughness_limit', _DEFAULT_TRAINING.roughness_limit,
                  'hand a coefficient to least squares when one of its slopes changes by more '
                  'than this share of its size across one input-noise std (inf: never)',
                  minimum=0.0),
    ParameterSpec('training.dip_limit', _DEFAULT_TRAINING.dip_limit,
                  'hand a coefficient to least squares when one of its slopes is shallower by '
                  'more than this share where the flight sat (an input whose central half spans '
                  'a few noise stds) than in its tails (inf: never)', minimum=0.0),
    ParameterSpec('training.structure_ratio', _DEFAULT_TRAINING.structure_ratio,
                  'keep the network for a rough or dipping coefficient when its validation '
                  "RMSE is below this fraction of least squares' (0: never)", minimum=0.0,
                  maximum=1.0),
)


def training_config_from(values: Mapping[str, Any]) -> TrainingConfig:
    """Build the TrainingConfig from the ``training.*`` parameters (its validation names them).

    ``batch_size`` and ``patience`` 0 mean None (full batch, no early stopping); ``mlp_inputs``
    naming every input means None (the MLP sees all).
    """
    prefix = 'training.'
    fields_ = {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)}
    fields_['hidden'] = tuple(fields_['hidden'])
    for name in ('batch_size', 'patience'):
        fields_[name] = fields_[name] or None
    if 'mlp_inputs' in fields_ and set(_INPUT_NAMES) <= set(fields_['mlp_inputs']):
        fields_['mlp_inputs'] = None                    # every input: the default
    return TrainingConfig.from_mapping(fields_)
