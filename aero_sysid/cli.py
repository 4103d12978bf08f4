"""The ``aero-sysid`` command line: dispatches to one module per subcommand.

Expected faults (bad argument, unreadable bag, corrupt model) print one line on stderr and exit
non-zero; no traceback.
"""

import argparse
import importlib
import sys
from typing import Optional, Sequence

from aero_sysid.errors import AeroSysidError

# Subcommand name → module under aero_sysid.commands (imported only when that command runs,
# so `aero-sysid simulate` does not pay for torch or rclpy).
COMMANDS = {
    'demo': ('demo', 'the main job on the shipped bags: identify, estimate, figures, summary'),
    'simulate': ('simulate', 'fly the simulator and write a rosbag2 with the truth topics'),
    'make-bags': ('make_bags', 'regenerate the shipped bags (--compare: decoded content)'),
    'fit': ('fit', 'sample bags and train a network; write the model checkpoint'),
    'samples': ('samples', 'write the measured samples of a bag (inputs, coefficients, flags) '
                'as CSV'),
    'inspect': ('inspect', 'data-quality report of a bag before fitting: rates, gaps, '
                'excitation, figure'),
    'replay': ('replay', 'run the estimator over a bag exactly as the node would; write a bag'),
    'lift-curve': ('lift_curve', "the paper's lift-curve example (section 4.1), with figures"),
    'rpv-study': ('rpv_study', "the paper's RPV study (section 4.2): network vs OLS vs truth"),
    'lateral-study': ('lateral_study', 'the lateral-directional (6-DOF) study: network vs OLS '
                      'vs truth on CY, Cl, Cn'),
    'noise-sweep': ('noise_sweep', 'network vs OLS accuracy over noise levels 0x, 1x, 2x, 4x'),
    'outside-fdm': ('outside_fdm', 'network vs OLS vs truth on JSBSim development aircraft'),
    'play': ('play', 'publish a bag on its topics with its original timing (like ros2 bag play)'),
    'record': ('record', 'write live topics to a rosbag2'),
    'run': ('run_nodes', 'start sampler, trainer and estimator in one process'),
    'bench': ('bench', 'benchmarks, each figure measured against its alternative in one run'),
}


def _load(name: str):  # noqa: ANN202 - returns a module
    return importlib.import_module(f'aero_sysid.commands.{COMMANDS[name][0]}')


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """Parser with every subcommand listed; only the chosen one's module is imported."""
    parser = argparse.ArgumentParser(prog='aero-sysid', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    chosen = next((a for a in argv if not a.startswith('-')), None)
    for name, (_, text) in COMMANDS.items():
        if name == chosen:
            module = _load(name)
            p = sub.add_parser(name, help=text, description=text)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
        else:
            sub.add_parser(name, help=text, add_help=False)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of ``aero-sysid``; returns the exit status."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in args_list if not a.startswith('-')), '')
    try:
        # Ctrl-C may come while the command's module (torch, rclpy) is still being imported.
        parser = build_parser(args_list)
        args = parser.parse_args(args_list)
        return int(args._run(args) or 0)
    except AeroSysidError as exc:
        print(f'aero-sysid {command}: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'aero-sysid {command}: interrupted', file=sys.stderr)
        return 130


if __name__ == '__main__':
    sys.exit(main())
