"""``aero-sysid lateral-study``: the lateral-directional (6-DOF) study, table, figures and JSON.

Trains the network and OLS on each chosen variant's shipped lateral flight over the lateral axis
set and validates both on its lateral validation flight against the simulator's truth
(:mod:`aero_sysid.studies.lateral_study`). Prints the markdown table (the one in docs/results.md
under "Lateral-directional (6-DOF)") and the targets missed, and writes the figures (PNG),
``lateral_study.md`` and ``lateral_study.json`` to ``--out``. ``--quick`` trains small networks.
Exit status 0 whether or not a target is missed (the table says which).
"""

import argparse
import json
from pathlib import Path
from typing import Sequence

from aero_sysid.atomic_file import atomic_write_text
from aero_sysid.commands.rpv_study import config_to_dict
from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.shipped import shipped_path
from aero_sysid.studies.lateral_study import (
    COEFFICIENTS,
    format_table,
    LATERAL_DEFAULT,
    LATERAL_QUICK,
    run_lateral,
    target_misses,
)
from aero_sysid.studies.rpv_study import StudyConfig, StudyResult, VARIANTS
from aero_sysid.studies.study_figures import study_figures

SUMMARY = 'lateral_study.json'
TABLE = 'lateral_study.md'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``aero-sysid lateral-study``."""
    parser.add_argument('--bags', type=Path, help='folder of the shipped bags (default: the '
                        "package's bags/)")
    parser.add_argument('--variant', choices=VARIANTS + ('all',), default='all',
                        help='which comparison (default all: clean, noisy and turbulent)')
    parser.add_argument('--vehicle', type=Path,
                        help="vehicle parameter file (default: the package's config/rpv.yaml)")
    parser.add_argument('--out', type=Path, default=Path('out/lateral_study'),
                        help='folder for figures, table and JSON (default out/lateral_study)')
    parser.add_argument('--quick', action='store_true',
                        help='small networks and fewer samples: about 20 s a variant')


def run(args: argparse.Namespace) -> int:
    """Run the study; 0 on success."""
    bags = args.bags or shipped_path('bags')
    vehicle = load_vehicle(args.vehicle or shipped_path('config/rpv.yaml'))
    variants = VARIANTS if args.variant == 'all' else (args.variant,)
    write_lateral_study(bags, vehicle, args.out, variants,
                        LATERAL_QUICK if args.quick else LATERAL_DEFAULT)
    return 0


def write_lateral_study(bags: Path, vehicle: Vehicle, out: Path, variants: Sequence[str],
                        config: StudyConfig) -> tuple[list[StudyResult], dict[str, list[str]],
                                                      list[Path]]:
    """Run the variants, print the table, write figures, table and JSON to ``out``.

    Returns the results, the targets each missed and the files written.

    Raises:
        ConfigError: ``out`` is a file.
        AeroSysidError: ``out`` cannot be written.
    """
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--out {out} exists and is not a folder')

    def progress(line: str) -> None:
        print(f'lateral-study: {line}', flush=True)
    results, misses = [], {}
    for variant in variants:
        result = run_lateral(bags, variant, vehicle, config, progress=progress)
        print(f'lateral-study: {variant}: done in {result.wall_time_s:.1f} s', flush=True)
        results.append(result)
        misses[result.name] = target_misses(result, variant)
    table = format_table(results)
    print(table)
    for name, lines in misses.items():
        print(f'lateral-study: {name}: ' + ('every target met' if not lines
                                            else 'targets missed: ' + '; '.join(lines)))
    summary = {'config': config_to_dict(config), 'bags': str(bags),
               'results': {r.name: r.to_dict() for r in results}, 'targets_missed': misses,
               'table': table.splitlines()}
    try:
        out.mkdir(parents=True, exist_ok=True)
        files = [f for r in results
                 for f in study_figures(r, out, coefficients=COEFFICIENTS)]
        files += [out / TABLE, out / SUMMARY]
        atomic_write_text(files[-2], table + '\n')
        atomic_write_text(files[-1], json.dumps(summary, indent=2) + '\n')
    except OSError as exc:
        raise AeroSysidError(f'cannot write to {out}: {exc}') from exc
    print(f'lateral-study: wrote {len(files)} files to {out}')
    return results, misses, files
