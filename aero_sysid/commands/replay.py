"""``aero-sysid replay BAG --vehicle FILE --model MODEL --out OUT_BAG``: the estimator, offline.

Runs exactly the estimator node's code path over a recorded bag: the parameter file is read as
the node called ``estimator`` would read it (``/**`` then its own section), the state messages go
through the same :class:`~aero_sysid.sampling.CoefficientSampler` (inputs only) in log-time
order, and each sample through the same :class:`~aero_sysid.estimation.Estimator`. Like the node,
it does not flush the sampler at the end (a centred differentiator's last samples are never
estimated live either). The output bag holds ``coefficients``, ``derivatives`` and
``estimate_status`` per sample, with the log time = the state sample's stamp; it is written
atomically, so a failure leaves no output.
"""

import argparse
from pathlib import Path

from aero_sysid.arrays import encode, MessageTypes, rosbags_types
from aero_sysid.bagio import bag_topics, BagWriter, read_messages, STORAGES, TYPESTORE
from aero_sysid.checkpoint import load_model
from aero_sysid.errors import BagError
from aero_sysid.estimation import Estimate, Estimator
from aero_sysid.nodes.parameters import (parameter_file_values, SAMPLER_SPECS,
                                         sampler_config_from, VEHICLE_SPECS, vehicle_from)
from aero_sysid.records import KINDS
from aero_sysid.sampling import CoefficientSampler

NODE_NAME = 'estimator'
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


def run(args: argparse.Namespace) -> int:
    """Replay the estimator; returns 0 with the output bag written."""
    values = parameter_file_values(args.vehicle, NODE_NAME, VEHICLE_SPECS + SAMPLER_SPECS)
    vehicle = vehicle_from(values)
    config = sampler_config_from(values, with_coefficients=False)
    model = load_model(args.model, input_names=config.inputs, output_names=config.coefficients)
    estimator = Estimator(model, config.inputs)
    sampler = CoefficientSampler(vehicle, config)
    kinds = {t: t.lstrip('/') for t in bag_topics(args.bag) if t.lstrip('/') in KINDS}
    required = {'imu', 'odom'} | ({'controls'} if config.control_names else set())
    missing = sorted(required - set(kinds.values()))
    if missing:
        raise BagError(f'{args.bag}: required topic(s) missing: {", ".join(missing)}')
    types = rosbags_types(TYPESTORE)
    written = invalid = 0
    with BagWriter(args.out, args.storage, overwrite=args.overwrite) as writer:
        for topic, _, msg in read_messages(args.bag, topics=list(kinds)):
            for sample in sampler.add(kinds[topic], msg):
                estimate = estimator.estimate(sample)
                _write(writer, estimate, types)
                written += 1
                invalid += not estimate.valid
        if not written:
            raise BagError(f'{args.bag}: no state sample to estimate '
                           f'(sampler counters: {dict(sampler.counters)})')
    print(f'aero-sysid replay: {written} estimates ({invalid} outside the training envelope) '
          f'from model version {model.version} written to {args.out}')
    return 0


def _write(writer: BagWriter, estimate: Estimate, types: MessageTypes) -> None:
    t_ns = int(round(estimate.stamp * 1e9))
    if estimate.finite:   # as the node: a non-finite estimate gets only its status
        writer.write('coefficients', t_ns, encode(estimate.coefficient_array(), types))
        writer.write('derivatives', t_ns, encode(estimate.derivative_array(), types))
    level, message, values = estimate.status()
    status = TYPESTORE.types['diagnostic_msgs/msg/DiagnosticStatus']
    key_value = TYPESTORE.types['diagnostic_msgs/msg/KeyValue']
    writer.write('estimate_status', t_ns, status(
        level=level, name='estimate', message=message, hardware_id=NODE_NAME,
        values=[key_value(key=k, value=v) for k, v in values.items()]))
