"""The ``trainer`` node: ``samples`` in, each improved model out on the latched ``model`` topic.

Samples (see :mod:`aero_sysid.messages.sample_arrays`) are queued by the subscription and handed to
an :class:`~aero_sysid.identification.training.IncrementalTrainer` on a timer every
``update_period`` s, which also retrains for at most ``time_budget`` s once ``min_samples`` are
buffered — never inside the subscription callback. The queue holds at most ``buffer_size`` samples
(when updates cannot keep up, the oldest are dropped and counted 'queue_overflow'). A new model
version is published as the checkpoint bytes (std_msgs/UInt8MultiArray,
:func:`~aero_sysid.identification.checkpoint.model_to_bytes`) on ``model`` (transient local, depth
1: a late estimator gets the current one) and, when ``checkpoint`` is set, written there
atomically. With ``resume`` the trainer starts from that checkpoint.
"""

from collections import Counter, deque
from pathlib import Path
import time
from typing import Any, Optional

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from aero_sysid.errors import CheckpointError, ConfigError, InvalidMessage
from aero_sysid.health import Health, Rates, Status, summarise
from aero_sysid.identification.checkpoint import load_model, model_to_bytes, save_model
from aero_sysid.identification.model import AeroModel
from aero_sysid.identification.training import IncrementalTrainer, online_config
from aero_sysid.identification.training_parameters import training_config_from, TRAINING_SPECS
from aero_sysid.identification.uncertainty import with_uncertainty
from aero_sysid.messages.arrays import decode
from aero_sysid.messages.sample_arrays import sample_from_array
from aero_sysid.nodes.diagnostics import DiagnosticsPublisher
from aero_sysid.nodes.parameters import NodeParameters
from aero_sysid.nodes.qos import MODEL_QOS, SAMPLES_QOS
from aero_sysid.nodes.startup import run_node
from aero_sysid.parameters import ParameterSpec, SAMPLER_SPECS
from aero_sysid.sampling.samples import SampleSet

STALE_AFTER_S = 5.0
_NAMES = {s.name: s for s in SAMPLER_SPECS}
TRAINER_SPECS = (
    _NAMES['sampler.axes'], _NAMES['sampler.inputs'], _NAMES['sampler.coefficients'],
    ParameterSpec('buffer_size', 20000, 'samples kept for training (crowded envelope cells '
                  'are thinned first)', minimum=10, read_only=True),
    ParameterSpec('update_period', 1.0, 'seconds between two training updates', minimum=0.05),
    ParameterSpec('time_budget', 0.5, 'optimisation time per update, s', minimum=0.01),
    ParameterSpec('min_samples', 500, 'samples buffered before the first model', minimum=1),
    ParameterSpec('checkpoint', '', "file each new model is written to; '' = none",
                  read_only=True),
    ParameterSpec('resume', False, 'start from the checkpoint file when it exists',
                  read_only=True),
)


class TrainerNode(Node):
    """On-line training on the ``samples`` topic (see the module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('trainer', **kwargs)
        self._params = NodeParameters(self, TRAINER_SPECS + TRAINING_SPECS,
                                      checks=(lambda v: online_config(training_config_from(v)),),
                                      on_change=self._on_parameters)
        values = self._params.values()
        self._names = (tuple(values['sampler.inputs']), tuple(values['sampler.coefficients']))
        self._trainer = IncrementalTrainer(training_config_from(values), *self._names,
                                           buffer_size=values['buffer_size'])
        self._checkpoint = Path(values['checkpoint']) if values['checkpoint'] else None
        self._health = Health()
        self._rates = Rates()
        self._counts: Counter[str] = Counter()
        self._pending: deque[SampleSet] = deque(maxlen=values['buffer_size'])
        self._last_input: Optional[float] = None
        self._model_pub = self.create_publisher(UInt8MultiArray, 'model', MODEL_QOS)
        if values['resume']:
            self._resume()
        self._sub = self.create_subscription(Float64MultiArray, 'samples', self._on_sample,
                                             SAMPLES_QOS)
        self._timer = self.create_timer(values['update_period'], self._update)
        self._diagnostics = DiagnosticsPublisher(self, self._statuses)

    def _resume(self) -> None:
        """Load the checkpoint (ConfigError naming ``checkpoint`` if it is unusable)."""
        if self._checkpoint is None:
            raise ConfigError('resume: needs the checkpoint parameter set')
        if not self._checkpoint.exists():
            self.get_logger().info(f'resume: no checkpoint at {self._checkpoint} yet')
            return
        try:
            model = load_model(self._checkpoint, input_names=self._names[0],
                               output_names=self._names[1])
            self._trainer.load(model)
        except CheckpointError as exc:
            raise ConfigError(f'checkpoint: {exc}') from None
        self.get_logger().info(f'resumed from {self._checkpoint} (version {model.version})')
        self._publish(model)

    def _on_sample(self, msg: Float64MultiArray) -> None:
        self._last_input = time.monotonic()
        try:
            sample = sample_from_array(decode(msg))
        except InvalidMessage as exc:
            self._warn(exc.reason, exc.detail)
            return
        if (sample.input_names, sample.coefficient_names) != self._names:
            self._warn('mismatch', f'sample of {",".join(sample.coefficient_names)} over '
                       f'{",".join(sample.input_names)}; expected {",".join(self._names[1])} '
                       f'over {",".join(self._names[0])}')
            return
        if len(self._pending) == self._pending.maxlen:
            self._warn('queue_overflow', f'more than {self._pending.maxlen} samples queued '
                       'between two updates; the oldest is dropped')
        self._pending.append(sample)
        self._counts['samples'] += 1

    def _update(self) -> None:
        """Timer: buffer the queued samples and, once enough, retrain within the budget."""
        if self._pending:
            self._trainer.add(SampleSet.concatenate(list(self._pending)))
            self._pending.clear()
        if not self._trainer.ready(self._params['min_samples']):
            return
        model = self._trainer.update(self._params['time_budget'])
        self._counts['updates'] += 1
        if model is None:
            return
        try:   # the per-sample σ of the estimates (aero_sysid.identification.uncertainty)
            model = with_uncertainty(model, self._trainer.samples())
        except ValueError as exc:   # a degenerate buffer (LinAlgError is one)
            self._warn('no_uncertainty', f'model version {model.version} has no noise model '
                                         f'({exc}): its σ are NaN')
        self._publish(model)
        rmse = ', '.join(f'{k} {v:.3g}' for k, v in model.config.metadata.get(
            'validation_rmse', {}).items())
        self.get_logger().info(f'model version {model.version} from {len(self._trainer.buffer)} '
                               f'samples (validation RMSE {rmse or "n/a"})')
        if self._checkpoint is not None:
            try:
                save_model(model, self._checkpoint)
            except CheckpointError as exc:
                self._warn('checkpoint_write', str(exc))

    def _publish(self, model: AeroModel) -> None:
        msg = UInt8MultiArray()
        msg.data = model_to_bytes(model)
        self._model_pub.publish(msg)
        self._counts['models'] += 1

    def _on_parameters(self, names: set[str]) -> None:
        if 'update_period' in names:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(self._params['update_period'], self._update)
        if any(n.startswith('training.') for n in names):
            self._trainer.config = training_config_from(self._params.values())

    def _warn(self, reason: str, detail: str) -> None:
        warning = self._health.count(reason, detail)
        if warning:
            self.get_logger().warning(warning)

    def _statuses(self) -> list[Status]:
        model = self._trainer.model
        age = None if self._last_input is None else time.monotonic() - self._last_input
        return summarise(
            self.get_name(), counters=self._health.counts,
            new_faults=self._health.new_since_last_report(), rates=self._rates.update(
                self._counts), input_age_s=age, stale_after_s=STALE_AFTER_S,
            extra={'model version': '-' if model is None else str(model.version),
                   'buffered': str(len(self._trainer.buffer)),
                   'queued': str(len(self._pending))})


def main(args: Optional[list[str]] = None) -> int:
    """Run the trainer node until shutdown; 1 if its parameters or checkpoint are refused."""
    return run_node(TrainerNode, 'trainer', args)
