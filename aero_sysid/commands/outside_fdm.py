"""``aero-sysid outside-fdm``: the network against OLS on JSBSim development aircraft.

Flies (or reuses, from ``--flights``) each aircraft's training, validation and calm flights, fits
both models per group and training seed, and writes ``outside_fdm.json``, ``outside_fdm.md``
(the table) and ``outside_fdm.png`` to ``--out`` (see :mod:`aero_sysid.studies.outside_fdm`);
with ``--calibration`` also ``outside_fdm_calibration.md`` (the σ coverage table, in the JSON too)
and, with ``--repeats N``, ``outside_fdm_repeats.md`` and ``.png`` (the σ scored across N
more training pairs, and the network against OLS fitted to each; ``outside_fdm_paired.png``
the latter's mean differences).
"""

import argparse
import json
from pathlib import Path

from aero_sysid.atomic_file import atomic_write_text
from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.studies.outside_fdm import (
    figure,
    format_calibration_table,
    format_paired_table,
    format_repeats_table,
    format_table,
    paired_figure,
    repeats_figure,
    run_study,
    StudyConfig,
    to_json,
)

SUMMARY, TABLE, FIGURE = 'outside_fdm.json', 'outside_fdm.md', 'outside_fdm.png'
CALIBRATION_TABLE = 'outside_fdm_calibration.md'
REPEATS_TABLE, REPEATS_FIGURE = 'outside_fdm_repeats.md', 'outside_fdm_repeats.png'
PAIRED_FIGURE = 'outside_fdm_paired.png'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``aero-sysid outside-fdm``."""
    default = StudyConfig()
    parser.add_argument('--out', type=Path, default=Path('out/outside_fdm'),
                        help='folder for the JSON, table and figure (default out/outside_fdm)')
    parser.add_argument('--flights', type=Path,
                        help='folder of the flown bags, reused when present (default: '
                             'OUT/flights)')
    parser.add_argument('--aircraft', nargs='+', default=list(default.aircraft), metavar='NAME',
                        help=f'development aircraft (default: {" ".join(default.aircraft)})')
    parser.add_argument('--seeds', type=int, nargs='+', default=list(default.seeds),
                        metavar='N', help='training seeds (default: 0 1 2)')
    parser.add_argument('--guard', choices=('flight', 'blocks'), default=default.guard,
                        help='validate early stopping and the OLS guard on a separate flight '
                             '(default) or on time blocks of the training flight')
    parser.add_argument('--alpha-dot', action='store_true',
                        help='add alpha_dot_hat to the longitudinal inputs')
    parser.add_argument('--training-turbulence', default=default.training_turbulence,
                        metavar='LEVEL',
                        help='turbulence of the training and validation flights: none (a '
                             'calm-air flight test), light, moderate (default) or severe')
    parser.add_argument('--gust-inputs', choices=('auto', 'on', 'off'), default='auto',
                        help='add the rotational-gust inputs of the measured wind (q_gust_hat, '
                             'r_gust_hat) beside q_hat and r_hat: auto (default) when the '
                             'training flights are turbulent')
    parser.add_argument('--correct-roll-gust', action='store_true',
                        help="move both models' slopes by the roll gust's predicted bias "
                             '(as fit --correct-roll-gust)')
    parser.add_argument('--correct-input-noise', action='store_true',
                        help="move both models' slopes by the errors-in-variables correction "
                             "of the inputs' measured noise (as fit --correct-input-noise)")
    parser.add_argument('--repeats', type=int, default=0, metavar='N',
                        help='with --calibration, fly the training pair N more times (new noise '
                             'and turbulence), score the σ across those flights and compare '
                             'the network with OLS on each')
    parser.add_argument('--calibration', action='store_true',
                        help='also fly a turbulent check flight and score the coverage of the '
                             "networks' 90%% intervals on it and on the calm flight")


def run(args: argparse.Namespace) -> int:
    """Run the study; 0 on success."""
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--out {out} exists and is not a folder')
    config = StudyConfig(aircraft=tuple(args.aircraft), seeds=tuple(args.seeds),
                         guard=args.guard, alpha_dot=args.alpha_dot,
                         calibration=args.calibration,
                         training_turbulence=args.training_turbulence,
                         gust_inputs={'auto': None, 'on': True, 'off': False}[args.gust_inputs],
                         roll_gust_correction=args.correct_roll_gust,
                         input_noise_correction=args.correct_input_noise, repeats=args.repeats)

    def progress(line: str) -> None:
        print(f'outside-fdm: {line}', flush=True)
    result = run_study(args.flights or out / 'flights', config, progress=progress)
    table = format_table(result['figures'])
    print(table)
    written = [out / SUMMARY, out / TABLE, out / FIGURE]
    try:
        out.mkdir(parents=True, exist_ok=True)
        figure(result['figures'], out / FIGURE)
        atomic_write_text(out / TABLE, table + '\n')
        if config.calibration:
            calibration = format_calibration_table(result['calibration'])
            print(calibration)
            atomic_write_text(out / CALIBRATION_TABLE, calibration + '\n')
            written.append(out / CALIBRATION_TABLE)
        if config.repeats:
            repeats = (format_repeats_table(result['repeats'])
                       + '\n\nNetwork against OLS on the calm flight, fitted to each '
                       'repeated training pair:\n\n'
                       + format_paired_table(result['repeat_figures']))
            print(repeats)
            atomic_write_text(out / REPEATS_TABLE, repeats + '\n')
            repeats_figure(result['repeats'], out / REPEATS_FIGURE)
            paired_figure(result['repeat_figures'], out / PAIRED_FIGURE)
            written += [out / REPEATS_TABLE, out / REPEATS_FIGURE, out / PAIRED_FIGURE]
        atomic_write_text(out / SUMMARY, json.dumps(to_json(result), indent=2) + '\n')
    except OSError as exc:
        raise AeroSysidError(f'cannot write to {out}: {exc}') from exc
    print(f'outside-fdm: wrote {", ".join(map(str, written))}')
    return 0
