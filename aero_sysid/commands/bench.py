"""``aero-sysid bench``: every performance figure, each against its alternative, in one run.

Prints a table (figure, value, unit, target, PASS/MISS, note), writes the same as JSON
(``--json``, default ``OUT/bench.json``), the scaling curves as ``OUT/bench.png`` and, for each
group that misses a target, a cProfile of its work in ``OUT/profiles/``. ``--quick`` runs every
measurement at a small size (under a minute); the default full run takes several minutes. The
measurements themselves live in :mod:`aero_sysid.benchmarks`.
"""

import argparse
from pathlib import Path
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid bench``."""
    from aero_sysid.benchmarks.suite import GROUPS

    parser.add_argument('--quick', action='store_true',
                        help='small sizes: every measurement, in under a minute')
    parser.add_argument('--json', type=Path, metavar='FILE',
                        help='results JSON (default: OUT/bench.json)')
    parser.add_argument('--out', type=Path, default=Path('out/bench'), metavar='OUT',
                        help='folder for the JSON, plot, profiles and work files '
                        '(default: out/bench)')
    parser.add_argument('--vehicle', type=Path, metavar='FILE',
                        help='vehicle parameter file (default: the shipped config/rpv.yaml)')
    parser.add_argument('--bags', type=Path, metavar='DIR',
                        help='bags folder; flights missing there are simulated '
                        '(default: the shipped bags)')
    parser.add_argument('--only', nargs='+', choices=GROUPS, metavar='GROUP',
                        help=f'run only these groups ({", ".join(GROUPS)})')


def run(args: argparse.Namespace) -> int:
    """Run the benchmarks; 0 when every group was measured (targets may still be missed)."""
    from aero_sysid.benchmarks import suite
    from aero_sysid.errors import ConfigError
    from aero_sysid.shipped import shipped_path

    args.vehicle = args.vehicle or shipped_path('config/rpv.yaml')
    args.bags = args.bags or shipped_path('bags')
    if not args.vehicle.is_file():
        raise ConfigError(f'{args.vehicle}: vehicle parameter file not found')

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    opts = suite.Options(args.vehicle, args.bags, args.out,
                         suite.QUICK if args.quick else suite.FULL,
                         tuple(args.only) if args.only else suite.GROUPS, log)
    report = suite.run(opts)
    json_path = args.json or args.out / 'bench.json'
    json_path.parent.mkdir(parents=True, exist_ok=True)
    report.write_json(json_path)
    print(report.table())
    print(f'\nJSON: {json_path}', file=sys.stderr)
    return 1 if report.errors else 0
