"""Offline replay: the estimator node's code over a recorded bag, written as a new bag.

Runs the estimator node's code over a recorded bag: the parameter file is read as the node called
``estimator`` would read it (``/**`` then its own section), the state messages go through the same
:class:`~aero_sysid.sampling.sampler.CoefficientSampler` (inputs only) in log-time order and each
sample through the same :class:`~aero_sysid.estimation.estimator.Estimator`, so the output carries
the numbers the live node would have published. For speed the messages are read from their CDR
bytes and taken in chunks (:meth:`~aero_sysid.sampling.sampler.CoefficientSampler.add_many`, which
gives the samples of adding them one by one) and the network is evaluated over each chunk's samples
at once. Like the node, it does not flush the sampler at the end (a centred differentiator's last
samples are never estimated live either). The output bag holds ``coefficients``, ``derivatives``,
their standard deviations ``coefficients_std`` and ``derivatives_std`` (same layouts) and
``estimate_status`` per sample, with the log time = the state sample's stamp; it is written
atomically, so a failure leaves no output.
"""

from dataclasses import dataclass
import itertools
from pathlib import Path
from typing import Callable, Collection, Mapping, Sequence

import numpy as np

from aero_sysid.errors import BagError
from aero_sysid.estimation.estimator import Estimate, Estimator
from aero_sysid.identification.checkpoint import load_model, model_names, vehicle_mismatch
from aero_sysid.identification.model import AeroModel
from aero_sysid.messages.bagio import array_serialiser, BagWriter, read_messages
from aero_sysid.messages.cdr import diagnostic_status
from aero_sysid.messages.records import KINDS
from aero_sysid.messages.topics import state_topics, TopicNames
from aero_sysid.parameters import (
    geometry_from,
    GEOMETRY_SPECS,
    node_values,
    sampler_config_from,
    SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
    with_model_names,
)
from aero_sysid.sampling.quality import bag_span, check_windows, in_windows
from aero_sysid.sampling.sampler import bag_samples, CoefficientSampler

NODE_NAME = 'estimator'
ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
STATUS_TYPE = 'diagnostic_msgs/msg/DiagnosticStatus'
OUTPUT_TOPICS = ('coefficients', 'derivatives', 'coefficients_std', 'derivatives_std',
                 'estimate_status')


@dataclass(frozen=True)
class ReplayResult:
    """What a replay wrote: estimates, those outside the training envelope, the model version."""

    estimates: int
    outside_envelope: int
    model_version: int


def replay_bag(bag: Path, vehicle_file: Path, model_file: Path, out: Path, *,
               storage: str = 'mcap', overwrite: bool = False,
               names: TopicNames = TopicNames(),
               windows: Sequence[tuple[float, float]] = (),
               warn: Callable[[str], None] = lambda text: None) -> ReplayResult:
    """Replay the estimator over ``bag`` into the new bag ``out`` (module docstring).

    The parameter file is read as the node ``estimator`` reads it (sensor positions included);
    the model's own input and output names serve where the file states none. ``windows`` (s from
    the bag's start) keep the estimates stamped within them (the sampler still runs over the
    whole bag, as live). ``warn`` receives a one-line warning (a model trained for another
    vehicle). The output and the windows are checked before any work.

    Raises:
        ConfigError, CheckpointError, BagError: a bad parameter file, model, bag or output,
            or no state sample to estimate; nothing is written then.
    """
    values = node_values(vehicle_file, NODE_NAME, VEHICLE_SPECS + GEOMETRY_SPECS + SAMPLER_SPECS)
    vehicle = vehicle_from(values)
    span = bag_span(bag)
    check_windows(windows, span, bag)
    config = sampler_config_from(with_model_names(values, vehicle_file, NODE_NAME,
                                                  *model_names(model_file)),
                                 with_coefficients=False)
    model = load_model(model_file, input_names=config.inputs, output_names=config.coefficients)
    mismatch = vehicle_mismatch(model, vehicle.to_parameters())
    if mismatch:
        warn(mismatch)
    # The output is checked before any work (exists, writable, replaceable, not the input).
    bag_writer = BagWriter(out, storage, overwrite=overwrite, protect=[bag])
    estimator = Estimator(model, config.inputs)
    sampler = CoefficientSampler(vehicle, config, geometry_from(values))
    kinds: dict[str, str] = {}   # topic -> kind

    def choose(present: Mapping[str, str]) -> Collection[str]:
        required = ({'imu', 'odom'} | ({'controls'} if config.control_names else set())
                    | ({'air_velocity'} if config.needs_air_velocity else set()))
        kinds.update(state_topics(bag, present, names,
                                  {k: k for k in KINDS if k in sampler.kinds}, required))
        return list(kinds)

    messages = read_messages(bag, topics=choose, serialised=True)
    chunks = bag_samples(bag, sampler, messages, kinds)
    first = next(chunks, [])        # the bag is open and its topics checked before writing
    output = _Output(model)
    written = invalid = 0
    with bag_writer as writer:
        for samples in itertools.chain([first], chunks):
            if windows:
                keep = in_windows(np.array([s.stamp for s in samples]), windows, span)
                samples = [s for s, k in zip(samples, keep) if k]
            for estimate in estimator.estimate_many(samples):
                output.write(writer, estimate)
                written += 1
                invalid += not estimate.valid
        if not written:
            raise BagError(f'{bag}: no state sample to estimate'
                           f'{" in the windows" if windows else ""} '
                           f'(sampler counters: {dict(sampler.counters)})')
    return ReplayResult(written, invalid, model.version)


class _Output:
    """Writes one estimate as the node publishes it: the arrays serialised from a template."""

    def __init__(self, model: AeroModel) -> None:
        self._coefficients = array_serialiser(model.output_names)
        self._derivatives = array_serialiser(model.output_names, model.input_names)

    def write(self, writer: BagWriter, estimate: Estimate) -> None:
        t_ns = estimate.stamp_ns
        if estimate.finite:   # as the node: a non-finite estimate gets only its status
            writer.write_serialised('coefficients', ARRAY_TYPE, t_ns,
                                    self._coefficients(estimate.coefficients))
            writer.write_serialised('derivatives', ARRAY_TYPE, t_ns,
                                    self._derivatives(estimate.jacobian))
            writer.write_serialised('coefficients_std', ARRAY_TYPE, t_ns,
                                    self._coefficients(estimate.coefficients_std))
            writer.write_serialised('derivatives_std', ARRAY_TYPE, t_ns,
                                    self._derivatives(estimate.jacobian_std))
        level, message, values = estimate.status()
        writer.write_serialised('estimate_status', STATUS_TYPE, t_ns, diagnostic_status(
            level, 'estimate', message, NODE_NAME, values))
