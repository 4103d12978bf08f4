"""``aero-sysid simulate``: fly the RPV simulator and write a rosbag2 with the truth topics."""

import argparse

from aero_sysid.messages.bagio import check_output, STORAGES
from aero_sysid.parameters import load_vehicle
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.excitation import MANOEUVRES
from aero_sysid.sim.flight import simulate
from aero_sysid.sim.turbulence import TURBULENCE_LEVELS


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's options."""
    parser.add_argument('--vehicle', required=True, metavar='FILE',
                        help='vehicle parameter file (e.g. config/rpv.yaml)')
    parser.add_argument('--manoeuvre', nargs='+', required=True, metavar='NAME',
                        help='manoeuvres flown back to back: NAME or NAME:key=value,... '
                             f'(names: {", ".join(MANOEUVRES)}; e.g. doublet:amplitude=0.05)')
    parser.add_argument('--noise', default='none', metavar='LEVEL',
                        help='sensor noise: none, realistic, or a multiplier of realistic '
                             '(default: none)')
    parser.add_argument('--turbulence', default='none', choices=TURBULENCE_LEVELS,
                        help='Dryden turbulence level (default: none)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    parser.add_argument('--out', required=True, metavar='BAG', help='output rosbag2 directory')
    parser.add_argument('--storage', default='mcap', choices=tuple(STORAGES),
                        help='bag storage (default: mcap)')
    parser.add_argument('--duration', type=float, metavar='SECONDS',
                        help='total flight time; default: the length of the manoeuvres (longer '
                             'holds trim at the end, shorter cuts the schedule)')
    parser.add_argument('--airspeed', type=float, default=23.0,
                        help='trim airspeed, m/s (default: 23)')
    parser.add_argument('--altitude', type=float, default=150.0,
                        help='trim altitude above mean sea level, m (default: 150)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')


def run(args: argparse.Namespace) -> int:
    """Simulate and write the bag; ConfigError/BagError on bad input (exit 2 via the CLI)."""
    vehicle = load_vehicle(args.vehicle)
    check_output(args.out, overwrite=args.overwrite)   # before the flight is simulated
    record = simulate(vehicle, args.manoeuvre, airspeed=args.airspeed, altitude=args.altitude,
                      noise=args.noise, turbulence=args.turbulence, seed=args.seed,
                      duration=args.duration)
    compression = 'zstd' if args.storage == 'mcap' else 'none'
    path = write_bag(record, args.out, storage=args.storage, overwrite=args.overwrite,
                     compression=compression)
    topics = ', '.join(sorted(record.streams)) + ', truth/*'
    print(f'wrote {path}: {record.duration:.2f} s flown ({topics})')
    return 0
