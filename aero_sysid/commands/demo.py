"""``aero-sysid demo``: the main job on the shipped bags, start to finish.

Stages, each printing progress, with outputs under ``--out`` (default ``out/demo``):

1. lift curve (section 4.1): the ``lift-curve`` command's table, figures and JSON in
   ``lift_curve/``;
2. RPV study (section 4.2): the clean, noisy and turbulent variants and the stall comparison,
   figures and ``rpv_study.json`` in ``rpv_study/``;
3. replay: the noisy variant's network saved to ``models/rpv_noisy.pt`` and run over the
   validation_noisy bag by the ``replay`` command (the estimator node's code path) into the bag
   ``replay_validation_noisy/``, whose estimates are then checked against the truth;
4. closed loop: an elevator doublet flown with the pitch controller scheduled on the network's
   derivatives, beside exact derivatives and the open loop (``pitch_doublet.png``);
5. lateral study (6-DOF): network vs OLS vs truth on the shipped lateral flights (clean, noisy,
   turbulent), figures and ``lateral_study.json`` in ``lateral_study/``;
6. lateral closed loop: a rudder doublet flown with the yaw damper / roll-rate augmentation
   scheduled on a network trained on lateral_noisy, beside truth derivatives and the open loop,
   with the Dutch-roll damping designed and flown (``rudder_doublet.png``);
7. ``summary.json`` and ``summary.md``: every number and the list of files written.

``--quick`` trains small networks (the study's QUICK settings) for a run of under a minute.
"""

import argparse
from contextlib import contextmanager
import json
from pathlib import Path
import time
from typing import Any, Iterator

import numpy as np

from aero_sysid.atomic_file import atomic_write_text
from aero_sysid.commands.lateral_study import write_lateral_study
from aero_sysid.commands.lift_curve import write_lift_curve
from aero_sysid.commands.rpv_study import run_study
from aero_sysid.control.pitch_control import PitchControlConfig, PitchController
from aero_sysid.errors import AeroSysidError, ConfigError
from aero_sysid.estimation.replay import replay_bag
from aero_sysid.identification.checkpoint import save_model
from aero_sysid.identification.model import AeroModel
from aero_sysid.messages.bagio import read_messages
from aero_sysid.parameters import load_vehicle
from aero_sysid.sampling.vehicle import Vehicle
from aero_sysid.shipped import shipped_path
from aero_sysid.sim.flight import FlightRecord, simulate
from aero_sysid.studies.closed_loop import (
    model_derivatives,
    pitch_hook,
    plot_doublet,
    short_period_mode,
    simulator_actuator,
    truth_derivatives,
)
from aero_sysid.studies.lateral_closed_loop import lateral_network, lateral_proof
from aero_sysid.studies.lateral_study import format_table as lateral_table
from aero_sysid.studies.lateral_study import LATERAL_DEFAULT, LATERAL_QUICK
from aero_sysid.studies.rpv_study import (
    DEFAULT,
    Evaluation,
    format_table,
    QUICK,
    stall_ratios,
    VARIANTS,
)
from aero_sysid.studies.truth import read_truth

STAGES = ('lift curve', 'RPV study', 'replay', 'closed loop', 'lateral study',
          'lateral closed loop')
REPLAY_BAG = 'validation_noisy'
# The closed-loop doublet: a 0.03 rad elevator doublet from trim, the free response after it,
# and the controller's target short period (10 rad/s, damping 0.9, open loop 8.85 and 0.70).
DOUBLET = ('trim:duration=1.5', 'doublet:amplitude=0.03,pulse=0.3,delay=0,settle=3')
FREE_RESPONSE = (2.3, 2.0)          # s: start, duration
CONTROLLER_RATE = 50.0              # Hz
TARGET = (10.0, 0.9)                # rad/s, damping ratio


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``aero-sysid demo``."""
    parser.add_argument('--out', type=Path, default=Path('out/demo'),
                        help='output folder (default out/demo under the current folder)')
    parser.add_argument('--quick', action='store_true',
                        help='small networks, fewer samples: under a minute')


@contextmanager
def _stage(index: int, times: dict[str, float]) -> Iterator[None]:
    name = STAGES[index]
    print(f'demo [{index + 1}/{len(STAGES)}] {name} ...', flush=True)
    start = time.perf_counter()
    yield
    times[name] = time.perf_counter() - start
    print(f'demo [{index + 1}/{len(STAGES)}] {name}: {times[name]:.1f} s', flush=True)


def _replay_check(bag: Path, offline: Evaluation) -> dict[str, Any]:
    """The replayed estimates against the truth and against the study's offline estimate."""
    estimates = read_truth(bag, topics=('coefficients',))['coefficients']
    flight = offline.flight
    index = estimates.index_at(flight.samples.stamps)
    matched = index >= 0
    names = flight.samples.coefficient_names
    replayed = np.stack([estimates.get(n)[index[matched]] for n in names], axis=1)
    truth = flight.true_coefficients[matched]
    nrms = np.sqrt(np.mean((replayed - truth) ** 2, axis=0)) / np.std(truth, axis=0)
    difference = np.abs(replayed - offline.measured_coefficients['network'][matched])
    invalid = sum(msg.level != 0 for _, _, msg in read_messages(bag, topics=['estimate_status']))
    return {'bag': str(bag), 'estimates': int(len(estimates.stamps)),
            'outside_envelope': int(invalid), 'matched_to_samples': int(matched.sum()),
            'nrms_vs_truth': dict(zip(names, map(float, nrms))),
            'max_difference_from_offline_estimate': dict(zip(names, map(float,
                                                                        difference.max(0))))}


def _closed_loop(model: AeroModel, vehicle: Vehicle, path: Path) -> dict[str, Any]:
    """Fly the doublet open loop and with the controller on network and exact derivatives."""
    config = PitchControlConfig(target_frequency=TARGET[0], target_damping=TARGET[1],
                                actuator=simulator_actuator(CONTROLLER_RATE))

    def fly(source: Any) -> FlightRecord:
        hook = pitch_hook(PitchController(vehicle, config), vehicle, source)
        return simulate(vehicle, DOUBLET, controller=hook, controller_rate=CONTROLLER_RATE)
    records = {'open loop': simulate(vehicle, DOUBLET),
               'network derivatives': fly(model_derivatives(model, vehicle)),
               'exact derivatives': fly(truth_derivatives(vehicle))}
    plot_doublet(records, path, title='Elevator doublet, pitch controller at 10 rad/s, '
                 'damping 0.9: q, α, elevator')
    modes = {label: short_period_mode(r, *FREE_RESPONSE) for label, r in records.items()}
    return {'target': {'frequency_rad_s': TARGET[0], 'damping': TARGET[1]},
            'short_period': {label: {'frequency_rad_s': f, 'damping': z}
                             for label, (f, z) in modes.items()}}


def _markdown(summary: dict[str, Any], table: str, lateral: str) -> str:
    lines = ['# aero-sysid demo', '',
             f'Wall time {summary["wall_time_s"]:.1f} s'
             f'{" (--quick)" if summary["quick"] else ""}; stages: '
             + ', '.join(f'{k} {v:.1f} s' for k, v in summary['stage_times_s'].items()), '',
             '## Lift curve (section 4.1)', '',
             '| fit | CL RMS (% CL_max) | dCL/dα RMS (% peak) |', '|---|---|---|']
    for row in summary['lift_curve']['rows']:
        lines.append(f'| {row["label"]} | {row["cl_rms_percent_of_cl_max"]:.3f} | '
                     f'{row["slope_rms_percent_of_peak"]:.2f} |')
    lines += ['', '## RPV study (section 4.2)', '',
              'Network against OLS on the validation flights: coefficient NRMS at the true '
              'state, derivative median relative error below the lift-curve break against the '
              'quasi-steady reference (see aero_sysid/rpv_study.py); stall: RMS derivative '
              'error above 12 deg.', '', '```', table, '```', '']
    replay = summary['replay']
    lines += ['## Replay', '',
              f'{replay["estimates"]} estimates in `{replay["bag"]}` '
              f'({replay["outside_envelope"]} outside the training envelope); NRMS against '
              'the truth (at the measured inputs, sensor noise included): '
              + ', '.join(f'{k} {v:.4f}' for k, v in replay['nrms_vs_truth'].items())
              + '; largest difference from the offline estimate: '
              + ', '.join(f'{k} {v:.2g}' for k, v in
                          replay['max_difference_from_offline_estimate'].items()), '']
    loop = summary['closed_loop']
    lines += ['## Closed-loop doublet', '',
              f'Target {loop["target"]["frequency_rad_s"]:g} rad/s, damping '
              f'{loop["target"]["damping"]:g}.', '',
              '| flight | short period (rad/s) | damping |', '|---|---|---|']
    for label, mode in loop['short_period'].items():
        lines.append(f'| {label} | {mode["frequency_rad_s"]:.3f} | {mode["damping"]:.3f} |')
    missed = summary['lateral_study']['targets_missed']
    lines += ['', '## Lateral-directional study (6-DOF)', '', '```', lateral, '```', '']
    lines += [f'- {name}: ' + ('every target met' if not m else 'missed: ' + '; '.join(m))
              for name, m in missed.items()]
    lines += ['', '## Lateral closed loop (rudder doublet)', '',
              '| flight | Dutch roll (rad/s) | damping | designed |', '|---|---|---|---|']
    for label, mode in summary['lateral_closed_loop'].items():
        designed = mode['designed_damping']
        lines.append(f'| {label} | {mode["frequency_rad_s"]:.3f} | {mode["damping"]:.3f} | '
                     f'{"" if designed is None else f"{designed:.3f}"} |')
    lines += ['', '## Files', ''] + [f'- `{f}`' for f in summary['files']]
    return '\n'.join(lines) + '\n'


def run(args: argparse.Namespace) -> int:
    """Run every stage; 0 on success."""
    start = time.perf_counter()
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f'--out {out} exists and is not a folder')
    bags, params = shipped_path('bags'), shipped_path('config/rpv.yaml')
    vehicle = load_vehicle(params)
    config = QUICK if args.quick else DEFAULT
    times: dict[str, float] = {}
    files: list[Path] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        with _stage(0, times):
            files += write_lift_curve(out / 'lift_curve')
            lift = json.loads(files[-1].read_text())
        with _stage(1, times):
            results, written = run_study(bags, VARIANTS + ('stall',), vehicle, config,
                                         out / 'rpv_study')
            files += written
        noisy = next(r for r in results if r.name == 'noisy')
        with _stage(2, times):
            model_path = out / 'models' / 'rpv_noisy.pt'
            model_path.parent.mkdir(exist_ok=True)
            save_model(noisy.fit.network, model_path)
            replay_out = out / f'replay_{REPLAY_BAG}'
            replay_bag(bags / REPLAY_BAG, params, model_path, replay_out, overwrite=True)
            files += [model_path, replay_out]
            replay = _replay_check(replay_out, noisy.validation)
        with _stage(3, times):
            files.append(out / 'pitch_doublet.png')
            closed_loop = _closed_loop(noisy.fit.network, vehicle, files[-1])
        with _stage(4, times):
            lateral, lateral_misses, written = write_lateral_study(
                bags, vehicle, out / 'lateral_study', VARIANTS,
                LATERAL_QUICK if args.quick else LATERAL_DEFAULT)
            files += written
        with _stage(5, times):
            files.append(out / 'rudder_doublet.png')
            network = lateral_network(bags / 'lateral_noisy', vehicle)
            lateral_loop = {label: {'frequency_rad_s': f.frequency, 'damping': f.damping,
                                    'designed_damping': f.designed}
                            for label, f in lateral_proof(vehicle, network, files[-1]).items()}
        files += [out / 'summary.json', out / 'summary.md']
        summary = {
            'quick': bool(args.quick), 'bags': str(bags), 'vehicle': str(params),
            'stage_times_s': times, 'wall_time_s': time.perf_counter() - start,
            'lift_curve': lift,
            'rpv_study': {r.name: r.to_dict() for r in results},
            'stall_ratios_ols_over_network': stall_ratios(results[-1]),
            'replay': replay, 'closed_loop': closed_loop,
            'lateral_study': {'results': {r.name: r.to_dict() for r in lateral},
                              'targets_missed': lateral_misses},
            'lateral_closed_loop': lateral_loop,
            'files': [str(f.relative_to(out)) for f in files]}
        atomic_write_text(files[-2], json.dumps(summary, indent=2) + '\n')
        atomic_write_text(files[-1], _markdown(summary, format_table(results),
                                               lateral_table(lateral)))
    except OSError as exc:
        raise AeroSysidError(f'cannot write to {out}: {exc}') from exc
    print(f'demo: done in {time.perf_counter() - start:.1f} s; {len(files)} outputs in '
          f'{out.resolve()} (read summary.md)')
    return 0
