"""``aero-sysid replay BAG --vehicle FILE --model MODEL --out OUT_BAG``: the estimator, offline.

Runs the estimator node's code over a recorded bag: the parameter file is read as the node called
``estimator`` would read it (``/**`` then its own section), the state messages go through the same
:class:`~aero_sysid.sampling.sampler.CoefficientSampler` (inputs only) in log-time order and each
sample through the same :class:`~aero_sysid.estimation.estimator.Estimator`, so the output carries
the numbers the live node would have published. For speed the messages are read from their CDR
bytes and taken in chunks (:meth:`~aero_sysid.sampling.sampler.CoefficientSampler.add_many`, which
gives the samples of adding them one by one) and the network is evaluated over each chunk's samples
at once. Like the node, it does not flush the sampler at the end (a centred differentiator's last
samples are never estimated live either). The output bag holds ``coefficients``, ``derivatives``
and ``estimate_status`` per sample, with the log time = the state sample's stamp; it is written
atomically, so a failure leaves no output.
"""

import argparse
import itertools
from pathlib import Path
import sys
from typing import Collection, Mapping

from aero_sysid.errors import BagError
from aero_sysid.estimation.estimator import Estimate, Estimator
from aero_sysid.identification.checkpoint import load_model, vehicle_mismatch
from aero_sysid.identification.model import AeroModel
from aero_sysid.messages.bagio import array_serialiser, BagWriter, read_messages, STORAGES
from aero_sysid.messages.cdr import diagnostic_status
from aero_sysid.messages.records import KINDS
from aero_sysid.messages.topics import add_topic_arguments, state_topics, topic_names
from aero_sysid.parameters import (
    node_values,
    sampler_config_from,
    SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.sampler import bag_samples, CoefficientSampler

NODE_NAME = 'estimator'
ARRAY_TYPE = 'std_msgs/msg/Float64MultiArray'
STATUS_TYPE = 'diagnostic_msgs/msg/DiagnosticStatus'
OUTPUT_TOPICS = ('coefficients', 'derivatives', 'estimate_status')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid replay``."""
    parser.add_argument('bag', type=Path, help='input rosbag2 with the state topics')
    parser.add_argument('--vehicle', type=Path, required=True,
                        help='ROS 2 parameter file (vehicle block, estimator section)')
    parser.add_argument('--model', type=Path, required=True, help='model checkpoint')
    parser.add_argument('--out', type=Path, required=True, help='output rosbag2 directory')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing output')
    parser.add_argument('--storage', choices=sorted(STORAGES), default='mcap',
                        help='output storage (default mcap)')
    add_topic_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Replay the estimator; returns 0 with the output bag written."""
    values = node_values(args.vehicle, NODE_NAME, VEHICLE_SPECS + SAMPLER_SPECS)
    vehicle = vehicle_from(values)
    config = sampler_config_from(values, with_coefficients=False)
    model = load_model(args.model, input_names=config.inputs, output_names=config.coefficients)
    mismatch = vehicle_mismatch(model, vehicle.to_parameters())
    if mismatch:
        print(f'aero-sysid replay: warning: {mismatch} (--vehicle {args.vehicle})',
              file=sys.stderr)
    # The output is checked before any work (exists, writable, replaceable, not the input).
    bag_writer = BagWriter(args.out, args.storage, overwrite=args.overwrite, protect=[args.bag])
    estimator = Estimator(model, config.inputs)
    sampler = CoefficientSampler(vehicle, config)
    kinds: dict[str, str] = {}   # topic -> kind

    names = topic_names(args)

    def choose(present: Mapping[str, str]) -> Collection[str]:
        required = {'imu', 'odom'} | ({'controls'} if config.control_names else set())
        kinds.update(state_topics(args.bag, present, names,
                                  {k: k for k in KINDS if k in sampler.kinds}, required))
        return list(kinds)

    messages = read_messages(args.bag, topics=choose, serialised=True)
    chunks = bag_samples(args.bag, sampler, messages, kinds)
    first = next(chunks, [])        # the bag is open and its topics checked before writing
    output = _Output(model)
    written = invalid = 0
    with bag_writer as writer:
        for samples in itertools.chain([first], chunks):
            for estimate in estimator.estimate_many(samples):
                output.write(writer, estimate)
                written += 1
                invalid += not estimate.valid
        if not written:
            raise BagError(f'{args.bag}: no state sample to estimate '
                           f'(sampler counters: {dict(sampler.counters)})')
    print(f'aero-sysid replay: {written} estimates ({invalid} outside the training envelope) '
          f'from model version {model.version} written to {args.out}')
    return 0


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
        level, message, values = estimate.status()
        writer.write_serialised('estimate_status', STATUS_TYPE, t_ns, diagnostic_status(
            level, 'estimate', message, NODE_NAME, values))
