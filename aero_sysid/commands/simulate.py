"""``aero-sysid simulate``: fly the RPV simulator and write a rosbag2 with the truth topics.

``--fdm jsbsim --aircraft NAME`` flies a JSBSim development aircraft instead
(:func:`~aero_sysid.sim.jsbsim_flight.fly`: its standard card, its trim condition unless
``--airspeed``/``--altitude`` are given) and writes its vehicle parameter file beside the bag
(``BAG.yaml``, or ``--vehicle-out``).
"""

import argparse
from pathlib import Path

from aero_sysid.errors import ConfigError
from aero_sysid.messages.bagio import check_output, STORAGES
from aero_sysid.parameters import load_vehicle
from aero_sysid.sim.bag_export import write_bag
from aero_sysid.sim.excitation import MANOEUVRES
from aero_sysid.sim.flight import simulate
from aero_sysid.sim.turbulence import TURBULENCE_LEVELS

FDMS = ('rpv', 'jsbsim')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the command's options."""
    parser.add_argument('--fdm', default='rpv', choices=FDMS,
                        help="flight model: the package's RPV simulator or JSBSim (default: rpv)")
    parser.add_argument('--aircraft', metavar='NAME',
                        help='JSBSim development aircraft (with --fdm jsbsim): '
                             'pa28, c310, J3Cub, 737, T37, A4 or DHC6')
    parser.add_argument('--vehicle-out', type=Path, metavar='FILE',
                        help='with --fdm jsbsim: where to write the vehicle parameter file '
                             '(default: BAG.yaml beside the bag)')
    parser.add_argument('--rate', type=float, default=50.0, metavar='HZ',
                        help='with --fdm jsbsim: sample rate of every stream (default: 50)')
    parser.add_argument('--vehicle', metavar='FILE',
                        help='vehicle parameter file (e.g. config/rpv.yaml); required with '
                             '--fdm rpv')
    parser.add_argument('--manoeuvre', nargs='+', metavar='NAME',
                        help='manoeuvres flown back to back (--fdm rpv, required): NAME or '
                             f'NAME:key=value,... (names: {", ".join(MANOEUVRES)}; e.g. '
                             'doublet:amplitude=0.05)')
    parser.add_argument('--noise', default='none', metavar='LEVEL',
                        help='sensor noise: none, realistic, or a multiplier of realistic '
                             '(default: none)')
    parser.add_argument('--turbulence', default='none', metavar='LEVEL',
                        help=f'Dryden turbulence level: {", ".join(TURBULENCE_LEVELS)} (JSBSim '
                             'also severe; default: none)')
    parser.add_argument('--seed', type=int, default=0, help='random seed (default: 0)')
    parser.add_argument('--out', required=True, metavar='BAG', help='output rosbag2 directory')
    parser.add_argument('--storage', default='mcap', choices=tuple(STORAGES),
                        help='bag storage (default: mcap)')
    parser.add_argument('--duration', type=float, metavar='SECONDS',
                        help='total flight time; default: the length of the manoeuvres (longer '
                             'holds trim at the end, shorter cuts the schedule)')
    parser.add_argument('--airspeed', type=float,
                        help="trim airspeed, m/s (default: 23; JSBSim: the aircraft's)")
    parser.add_argument('--altitude', type=float,
                        help='trim altitude above mean sea level, m (default: 150; JSBSim: the '
                             "aircraft's)")
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')


def run(args: argparse.Namespace) -> int:
    """Simulate and write the bag; ConfigError/BagError on bad input (exit 2 via the CLI)."""
    if args.fdm == 'jsbsim':
        return _run_jsbsim(args)
    if args.aircraft is not None or args.vehicle_out is not None:
        raise ConfigError('--aircraft and --vehicle-out need --fdm jsbsim')
    if args.vehicle is None or not args.manoeuvre:
        raise ConfigError('--fdm rpv needs --vehicle and --manoeuvre')
    args.airspeed = 23.0 if args.airspeed is None else args.airspeed
    args.altitude = 150.0 if args.altitude is None else args.altitude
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


def _run_jsbsim(args: argparse.Namespace) -> int:
    """Fly a JSBSim development aircraft; write the bag and its vehicle parameter file."""
    from aero_sysid.sim import jsbsim_flight, jsbsim_model  # imports jsbsim only when used

    if args.aircraft is None:
        raise ConfigError('--fdm jsbsim needs --aircraft NAME')
    if args.vehicle is not None or args.manoeuvre:
        raise ConfigError('--vehicle and --manoeuvre are for --fdm rpv (JSBSim flies its card '
                          'and writes its own vehicle file)')
    jsbsim_model.check_aircraft(args.aircraft)
    vehicle_out = args.vehicle_out or Path(f'{Path(args.out)}.yaml')
    check_output(args.out, overwrite=args.overwrite)   # before the flight is flown
    flight = jsbsim_flight.fly(args.aircraft, duration=args.duration, rate=args.rate,
                               airspeed=args.airspeed, altitude=args.altitude, noise=args.noise,
                               turbulence=args.turbulence, seed=args.seed)
    path = jsbsim_flight.write_flight_bag(flight, args.out, storage=args.storage,
                                          overwrite=args.overwrite)
    jsbsim_model.write_vehicle_yaml(flight.vehicle, vehicle_out, args.aircraft)
    print(f'wrote {path}: {args.aircraft}, {flight.time[-1] + 1.0 / flight.rate:.2f} s at '
          f'{flight.rate:g} Hz; vehicle file {vehicle_out}')
    return 0
