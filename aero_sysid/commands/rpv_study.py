"""``aero-sysid rpv-study``: the paper's RPV study (section 4.2), tables, figures and JSON.

Trains the network and OLS on each chosen variant's baseline flight and validates both on its
validation flight against the simulator's truth; ``stall`` (included in ``all``) is the stall
comparison of :func:`aero_sysid.studies.rpv_study.run_stall`. Prints the table and writes the
figures and ``rpv_study.json`` to ``--out``. ``--quick`` trains small networks for a fast look.
"""

import argparse
from dataclasses import asdict
import json
from pathlib import Path
from typing import Any, Sequence

from aero_sysid.atomic_file import atomic_write_text
from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.shipped import shipped_path
from aero_sysid.studies.rpv_study import (
    DEFAULT,
    format_table,
    QUICK,
    run_stall,
    run_variant,
    stall_ratios,
    StudyConfig,
    StudyResult,
    VARIANTS,
)
from aero_sysid.studies.study_figures import study_figures

CHOICES = VARIANTS + ('stall', 'all')
SUMMARY = 'rpv_study.json'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``aero-sysid rpv-study``."""
    parser.add_argument('--bags', type=Path, help='folder of the shipped bags (default: the '
                        "package's bags/)")
    parser.add_argument('--variant', choices=CHOICES, default='all',
                        help='which comparison (default all: the three variants and the stall)')
    parser.add_argument('--vehicle', type=Path,
                        help="vehicle parameter file (default: the package's config/rpv.yaml)")
    parser.add_argument('--out', type=Path, default=Path('out/rpv_study'),
                        help='folder for figures and JSON (default out/rpv_study)')
    parser.add_argument('--quick', action='store_true',
                        help='small networks and fewer samples: about half a minute')


def config_to_dict(config: StudyConfig) -> dict[str, Any]:
    """JSON-able form of the study settings."""
    return {'sampler': asdict(config.sampler), 'training': config.training.to_dict(),
            'stride': config.stride}


def run_study(bags: Path, variants: Sequence[str], vehicle: Vehicle, config: StudyConfig,
              out: Path) -> tuple[list[StudyResult], list[Path]]:
    """Run the comparisons, print progress and the table; write figures and the JSON.

    Returns the results and the files written.

    Raises:
        AeroSysidError: ``out`` cannot be written (or a comparison's own errors).
    """
    results = []
    for variant in variants:
        print(f'rpv-study: {variant}: sampling and training', flush=True)

        def progress(line: str) -> None:
            print(f'rpv-study: {line}', flush=True)
        result = (run_stall(bags, vehicle, config, progress=progress) if variant == 'stall'
                  else run_variant(bags, variant, vehicle, config, progress=progress))
        print(f'rpv-study: {variant}: done in {result.wall_time_s:.1f} s', flush=True)
        results.append(result)
    table = format_table(results)
    print(table)
    summary = {'config': config_to_dict(config), 'bags': str(bags),
               'results': {r.name: r.to_dict() for r in results},
               'stall_ratios_ols_over_network': {r.name: stall_ratios(r) for r in results
                                                 if r.name == 'stall'},
               'table': table.splitlines()}
    try:
        out.mkdir(parents=True, exist_ok=True)
        files = [f for r in results for f in study_figures(r, out)]
        files.append(out / SUMMARY)
        atomic_write_text(files[-1], json.dumps(summary, indent=2) + '\n')
    except OSError as exc:
        raise AeroSysidError(f'cannot write to {out}: {exc}') from exc
    return results, files


def run(args: argparse.Namespace) -> int:
    """Run the study; 0 on success."""
    if args.out.exists() and not args.out.is_dir():
        raise ConfigError(f'--out {args.out} exists and is not a folder')
    bags = args.bags or shipped_path('bags')
    vehicle = load_vehicle(args.vehicle or shipped_path('config/rpv.yaml'))
    variants = VARIANTS + ('stall',) if args.variant == 'all' else (args.variant,)
    _, files = run_study(bags, variants, vehicle, QUICK if args.quick else DEFAULT, args.out)
    print(f'rpv-study: wrote {len(files)} files to {args.out}')
    return 0
