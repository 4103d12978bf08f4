"""``aero-sysid replay BAG --vehicle FILE --model MODEL --out OUT_BAG``: the estimator, offline.

The work is :func:`aero_sysid.estimation.replay.replay_bag` (the estimator node's code over the
bag, estimates and their standard deviations written to a new bag); this module parses the
options and prints the result.
"""

import argparse
from pathlib import Path
import sys

from aero_sysid.commands.samples import add_window_arguments
from aero_sysid.estimation.replay import replay_bag
from aero_sysid.messages.bagio import STORAGES
from aero_sysid.messages.topics import add_topic_arguments, topic_names
from aero_sysid.sampling.quality import time_windows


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
    add_window_arguments(parser)
    add_topic_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Replay the estimator; returns 0 with the output bag written."""
    def warn(text: str) -> None:
        print(f'aero-sysid replay: warning: {text} (--vehicle {args.vehicle})', file=sys.stderr)
    result = replay_bag(args.bag, args.vehicle, args.model, args.out, storage=args.storage,
                        overwrite=args.overwrite, names=topic_names(args),
                        windows=time_windows(args.start, args.end, args.segment), warn=warn)
    print(f'aero-sysid replay: {result.estimates} estimates ({result.outside_envelope} outside '
          f'the training envelope) from model version {result.model_version} written to '
          f'{args.out}')
    return 0
