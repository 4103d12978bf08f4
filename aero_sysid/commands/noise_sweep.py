"""``aero-sysid noise-sweep``: network against OLS at 0×, 1×, 2× and 4× the realistic noise.

Simulates the baseline and validation flights again at each noise level (same seeds), runs the
RPV comparison on each, prints the table and writes ``noise_sweep.png`` and ``noise_sweep.json``
to ``--out``.
"""

import argparse
import json
from pathlib import Path

from aero_sysid.atomic_file import atomic_write_text
from aero_sysid.commands.rpv_study import config_to_dict
from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.parameters import load_vehicle
from aero_sysid.shipped import shipped_path
from aero_sysid.studies.noise_sweep import FACTORS, format_table, run_noise_sweep, series, to_dict
from aero_sysid.studies.rpv_study import DEFAULT, QUICK
from aero_sysid.studies.study_figures import noise_sweep

FIGURE = 'noise_sweep.png'
SUMMARY = 'noise_sweep.json'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``aero-sysid noise-sweep``."""
    parser.add_argument('--out', type=Path, default=Path('out/noise_sweep'),
                        help='folder for the figure and JSON (default out/noise_sweep)')
    parser.add_argument('--factors', type=float, nargs='+', default=list(FACTORS),
                        metavar='F', help='noise levels, × realistic (default 0 1 2 4)')
    parser.add_argument('--vehicle', type=Path,
                        help="vehicle parameter file (default: the package's config/rpv.yaml)")
    parser.add_argument('--quick', action='store_true',
                        help='small networks and fewer samples')


def run(args: argparse.Namespace) -> int:
    """Run the sweep; 0 on success."""
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--out {out} exists and is not a folder')
    vehicle = load_vehicle(args.vehicle or shipped_path('config/rpv.yaml'))
    config = QUICK if args.quick else DEFAULT

    def progress(line: str) -> None:
        print(f'noise-sweep: {line}', flush=True)
    results = run_noise_sweep(vehicle, config, args.factors, progress=progress)
    table = format_table(args.factors, results)
    print(table)
    summary = {'config': config_to_dict(config), **to_dict(args.factors, results),
               'table': table.splitlines()}
    try:
        out.mkdir(parents=True, exist_ok=True)
        noise_sweep(args.factors, series(results), out / FIGURE)
        atomic_write_text(out / SUMMARY, json.dumps(summary, indent=2) + '\n')
    except OSError as exc:
        raise AeroSysidError(f'cannot write to {out}: {exc}') from exc
    print(f'noise-sweep: wrote {out / FIGURE}, {out / SUMMARY}')
    return 0
