"""The ``estimator`` node: state topics in; ``coefficients``, ``derivatives`` and status out.

For every state sample the sampler completes it publishes, in this order:

- ``derivatives`` (std_msgs/Float64MultiArray, 2-D, rows = coefficients, columns = inputs; first,
  as the controllers' input) and ``coefficients`` (1-D labelled), as docs/interface.md says, once
  a model is loaded;
- ``derivatives_std`` and ``coefficients_std`` (the same layouts and labels): one standard
  deviation per entry (:mod:`aero_sysid.identification.uncertainty`; NaN for a model without a
  noise model), published with the estimate;
- ``estimate_status`` (diagnostic_msgs/DiagnosticStatus): level OK for a valid estimate, WARN
  when the sample lies outside the training envelope (the numbers above are still published)
  or a checked derivative is not identifiable (message ``not identifiable: Cm/elevator``),
  ERROR when no model is loaded yet or the estimate is not finite (nothing is published on the
  estimate topics); the message says why, and ``values`` carry ``stamp`` (s, the state
  sample's stamp), ``valid`` and ``model_version``.

All are published as CDR bytes written straight from the numbers (the layout of the two
arrays is serialised once per model), not as messages built per estimate; the state topics are
taken as bytes too (:mod:`aero_sysid.nodes.state_input`), and the node spins on rclpy's
EventsExecutor (:mod:`aero_sysid.nodes.startup`).

A state topic silent for more than ``source_timeout`` s is stale: the estimator publishes one
``estimate_status`` at level STALE (``valid`` false, the latest sample's stamp) naming it, says
so in ``/diagnostics`` until it resumes, and, since samples are aligned by stamp, publishes no
estimate that would need it. Estimates resume with the topic's data.

The model comes from the ``model`` parameter (a checkpoint file, loaded at start-up and again
whenever the parameter is set; a regular file of bounded size only, so a FIFO or device is
refused at once with the reason and the node keeps serving) and, unless ``use_model_topic`` is
false, from the trainer's latched ``model`` topic. A new version is swapped in between two
samples, so no state message is dropped; a corrupt or mismatched model is refused and the last
good one kept. A model that records other vehicle constants than this node's ``vehicle.*`` is
used, with a warning.
"""

from collections import Counter
from functools import partial
from typing import Any, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from aero_sysid.errors import CheckpointError, ConfigError
from aero_sysid.estimation.estimator import Estimate, Estimator
from aero_sysid.health import ERROR, Health, Rates, STALE, Status, summarise
from aero_sysid.identification.checkpoint import (
    load_model,
    model_from_bytes,
    vehicle_mismatch,
)
from aero_sysid.identification.model import AeroModel
from aero_sysid.messages import cdr
from aero_sysid.messages.arrays import ArraySerialiser
from aero_sysid.messages.bagio import array_serialiser
from aero_sysid.nodes.diagnostics import DiagnosticsPublisher
from aero_sysid.nodes.parameters import NodeParameters
from aero_sysid.nodes.qos import MODEL_QOS, OUTPUT_QOS
from aero_sysid.nodes.startup import run_node
from aero_sysid.nodes.state_input import StateInput
from aero_sysid.parameters import (
    geometry_from,
    GEOMETRY_SPECS,
    ParameterSpec,
    sampler_config_from,
    SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.samples import Sample

STALE_AFTER_S = 1.0
ESTIMATOR_SPECS = (
    ParameterSpec('model', '', 'model checkpoint file, loaded at start-up and whenever this is '
                  "set; '' = none (wait for the model topic)"),
    ParameterSpec('use_model_topic', True,
                  "follow the trainer's latched model topic, swapping in each new version",
                  read_only=True),
    ParameterSpec('source_timeout', 0.5, 'a state topic silent for longer than this (s) is '
                  'stale: flagged on estimate_status and /diagnostics', minimum=0.01,
                  read_only=True),
)


class EstimatorNode(Node):
    """Coefficient and derivative estimates for every state sample (see the module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('estimator', **kwargs)
        self._estimator: Optional[Estimator] = None
        self._model_file = ''         # the file the current model came from ('' = topic/none)
        self._loaded: Optional[AeroModel] = None   # checked by the parameter callback
        self._sampler_config = partial(sampler_config_from, with_coefficients=False)
        self._params = NodeParameters(
            self, VEHICLE_SPECS + GEOMETRY_SPECS + SAMPLER_SPECS + ESTIMATOR_SPECS,
            checks=(vehicle_from, geometry_from, self._sampler_config, self._check_model),
            on_change=self._on_parameters)
        values = self._params.values()
        self._names = (tuple(values['sampler.inputs']), tuple(values['sampler.coefficients']))
        self._health = Health()
        self._rates = Rates()
        self._counts: Counter[str] = Counter()
        # Output writers, rebuilt for each model's names (its input order may differ).
        self._serialisers = self._array_serialisers(self._names[1], self._names[0])
        self._last_stamp: Optional[float] = None   # s, the latest sample estimated
        self._pub_coefficients = self.create_publisher(Float64MultiArray, 'coefficients',
                                                       OUTPUT_QOS)
        self._pub_derivatives = self.create_publisher(Float64MultiArray, 'derivatives',
                                                      OUTPUT_QOS)
        self._pub_derivatives_std = self.create_publisher(Float64MultiArray, 'derivatives_std',
                                                          OUTPUT_QOS)
        self._pub_coefficients_std = self.create_publisher(Float64MultiArray,
                                                           'coefficients_std', OUTPUT_QOS)
        self._pub_status = self.create_publisher(DiagnosticStatus, 'estimate_status', OUTPUT_QOS)
        self._install_loaded()
        timeout = values['source_timeout']
        self._input = StateInput(self, vehicle_from(values), self._sampler_config(values),
                                 self._on_samples, self._health, stale_timeout_s=timeout,
                                 geometry=geometry_from(values))
        self._stale_timer = self.create_timer(min(timeout / 2.0, 0.1), self._check_sources)
        if values['use_model_topic']:
            self._model_sub = self.create_subscription(UInt8MultiArray, 'model', self._on_model,
                                                       MODEL_QOS)
        self._diagnostics = DiagnosticsPublisher(self, self._statuses)

    # --- model -------------------------------------------------------------------------------

    def _check_model(self, values: Mapping[str, Any]) -> None:
        """Parameter check: load ``model`` when it names a new file (refused if it is bad)."""
        path = values['model']
        if not path or path == self._model_file:
            return
        try:
            self._loaded = load_model(path, input_names=values['sampler.inputs'],
                                      output_names=values['sampler.coefficients'])
        except CheckpointError as exc:
            raise ConfigError(f'model: {exc}') from None
        self._model_file = path

    def _install_loaded(self) -> None:
        if self._loaded is not None:
            self._install(self._loaded, self._model_file)
            self._loaded = None

    def _on_model(self, msg: UInt8MultiArray) -> None:
        inputs, outputs = self._names
        try:
            model = model_from_bytes(bytes(msg.data), input_names=inputs, output_names=outputs,
                                     source='from the model topic')
        except CheckpointError as exc:
            self._warn('bad_model', f'{exc}; keeping the current model')
            return
        if self._estimator is not None and model.version == self._estimator.model.version:
            return
        self._model_file = ''
        self._install(model, 'the model topic')

    def _install(self, model: AeroModel, source: str) -> None:
        self._estimator = Estimator(model, self._names[0])
        self._serialisers = self._array_serialisers(model.output_names, model.input_names)
        self._counts['models'] += 1
        self.get_logger().info(f'model version {model.version} from {source}: '
                               f'{",".join(model.output_names)} of {",".join(model.input_names)}')
        mismatch = vehicle_mismatch(model, vehicle_from(self._params.values()).to_parameters())
        if mismatch:
            self.get_logger().warning(f'{mismatch} (this node has the vehicle.* parameters)')

    # --- estimates ---------------------------------------------------------------------------

    @staticmethod
    def _array_serialisers(rows: tuple[str, ...], cols: tuple[str, ...]
                           ) -> tuple[ArraySerialiser, ArraySerialiser]:
        """CDR writers of ``coefficients`` (``rows``) and ``derivatives`` (rows × cols)."""
        return array_serialiser(rows), array_serialiser(rows, cols)

    def _on_samples(self, samples: list[Sample]) -> None:
        for sample in samples:
            self._last_stamp = sample.stamp
            if self._estimator is None:
                self._counts['no_model'] += 1
                self._publish_status(ERROR, 'no model loaded', {
                    'stamp': f'{sample.stamp:.9f}', 'valid': 'false', 'model_version': ''})
                continue
            estimate = self._estimator.estimate(sample)
            self._publish(estimate)

    def _publish(self, estimate: Estimate) -> None:
        self._counts['estimates'] += 1
        if estimate.finite:
            coefficients, derivatives = self._serialisers
            self._pub_derivatives.publish(derivatives(estimate.jacobian))
            self._pub_coefficients.publish(coefficients(estimate.coefficients))
            self._pub_derivatives_std.publish(derivatives(estimate.jacobian_std))
            self._pub_coefficients_std.publish(coefficients(estimate.coefficients_std))
        else:
            self._warn('non_finite_estimate', f'at {estimate.stamp:.3f} s: not published')
        if not estimate.valid:
            self._counts['invalid'] += 1
        self._publish_status(*estimate.status())

    def _check_sources(self) -> None:
        """Timer: flag topics that went silent (once) and log those that resumed."""
        went, back = self._input.sources.update()
        if went:
            timeout = self._input.sources.timeout_s
            text = f'stale: {", ".join(went)} silent for more than {timeout:g} s'
            self._warn('stale_source', text)
            if self._last_stamp is not None:
                version = '' if self._estimator is None else str(self._estimator.model.version)
                self._publish_status(STALE, text, {
                    'stamp': f'{self._last_stamp:.9f}', 'valid': 'false',
                    'model_version': version})
        if back:
            self.get_logger().info(f'{", ".join(back)} resumed')

    def _publish_status(self, level: int, message: str, values: Mapping[str, str]) -> None:
        self._pub_status.publish(cdr.diagnostic_status(level, 'estimate', message,
                                                       self.get_name(), values))

    # --- parameters, health ------------------------------------------------------------------

    def _on_parameters(self, names: set[str]) -> None:
        self._install_loaded()
        if names - {'model'}:
            values = self._params.values()
            self._input.rebuild(vehicle_from(values), self._sampler_config(values))

    def _warn(self, reason: str, detail: str) -> None:
        warning = self._health.count(reason, detail)
        if warning:
            self.get_logger().warning(warning)

    def _statuses(self) -> list[Status]:
        version = None if self._estimator is None else self._estimator.model.version
        estimates = self._counts['estimates']
        invalid = f'{self._counts["invalid"] / estimates:.3f}' if estimates else 'n/a'
        return summarise(
            self.get_name(), counters=self._health.counts,
            new_faults=self._health.new_since_last_report(),
            rates=self._rates.update({**self._input.traffic, **self._counts}),
            input_age_s=self._input.input_age(), stale_after_s=STALE_AFTER_S,
            model_version=version, needs_model=True,
            extra={'invalid fraction': invalid, 'model file': self._model_file or '-'},
        ) + self._input.statuses(self.get_name())


def main(args: Optional[list[str]] = None) -> int:
    """Run the estimator node until shutdown; 1 if its parameters or model are refused."""
    return run_node(EstimatorNode, 'estimator', args, low_latency=True)
