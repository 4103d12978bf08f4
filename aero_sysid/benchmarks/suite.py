"""The benchmark run: what is measured, at which size, against which target, in which order.

:data:`FIGURES` lists every figure of the table and the JSON (key, label, unit, target); each
measurement group fills its figures in :func:`run`. A group that fails (a node that does not
start, a module not yet installed) is reported as not measured, with the reason, and the run
goes on; its figures stay NaN. For a group that misses a target, the work behind it is run once
under cProfile and the top entries are written to ``profiles/<group>.txt`` beside the JSON.
"""

from dataclasses import asdict, dataclass, field, replace
import math
import os
from pathlib import Path
import time
import traceback
from typing import Any, Callable, Optional, Sequence

import numpy as np

from aero_sysid.benchmarks import evaluation, node_latency, replay, scaling, training
from aero_sysid.benchmarks.results import at_least, at_most, ratio, Report, Target, write_profile
from aero_sysid.benchmarks.timing import time_call
from aero_sysid.benchmarks.workload import prepare, Workload
from aero_sysid.identification.training import fit_model, slope_roughness, trim_dip

Log = Callable[[str], None]
REALTIME_RATE_HZ = 100.0      # the state rate real time refers to
EXPONENT_LIMIT = 1.1          # "linear or better", with room for timing noise


@dataclass(frozen=True)
class FigureSpec:
    """One row of the table: JSON key, label, unit, target and the group that measures it."""

    group: str
    key: str
    label: str
    unit: str
    target: Optional[Target] = None


def _specs() -> tuple[FigureSpec, ...]:
    e, r, n, t, o, m, s = ('evaluation', 'replay', 'node_latency', 'training', 'online',
                           'memory', 'scaling')
    nodes = [FigureSpec(m, f'peak_rss_mb.{name}', f'peak RSS: {name} node', 'MiB', at_most(400))
             for name in ('sampler', 'trainer', 'estimator')]
    return (
        FigureSpec(e, 'single_sample_us.forward_mode', 'derivatives, 1 sample: forward mode',
                   'µs', at_most(15)),
        FigureSpec(e, 'single_sample_us.jacfwd', '  torch.func.jacfwd', 'µs'),
        FigureSpec(e, 'single_sample_us.autograd', '  torch.autograd.functional.jacobian', 'µs'),
        FigureSpec(e, 'single_sample_us.finite_diff', '  central finite differences', 'µs'),
        FigureSpec(e, 'speedup.jacfwd', '  forward mode vs jacfwd', '×', at_least(50)),
        FigureSpec(e, 'speedup.autograd', '  forward mode vs autograd', '×', at_least(15)),
        FigureSpec(e, 'speedup.finite_diff', '  forward mode vs finite differences', '×'),
        FigureSpec(e, 'batch_samples_per_s.forward_mode', 'derivatives, batch 1000: forward mode',
                   'samples/s', at_least(1e6)),
        FigureSpec(e, 'batch_samples_per_s.forward_mode_float32', '  forward mode, float32',
                   'samples/s', at_least(1e6)),
        FigureSpec(e, 'batch_samples_per_s.vmap_jacfwd', '  torch.vmap(jacfwd)', 'samples/s'),
        FigureSpec(e, 'speedup.vmap_jacfwd', '  forward mode vs vmap(jacfwd)', '×'),
        FigureSpec(r, 'replay_samples_per_s', 'offline replay, end to end', 'samples/s',
                   at_least(15000)),
        FigureSpec(r, 'replay_ceiling_samples_per_s', '  ceiling: rosbags read + deserialise',
                   'samples/s'),
        FigureSpec(r, 'replay_ceiling_fraction', '  replay / ceiling', '', at_least(0.35)),
        FigureSpec(r, 'replay_realtime_factor', '  real-time factor', '×', at_least(150)),
        FigureSpec(n, 'node_latency_ms.p50_100hz', 'estimator latency p50 @ 100 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.p99_100hz', 'estimator latency p99 @ 100 Hz', 'ms',
                   at_most(2)),
        FigureSpec(n, 'node_latency_ms.p50_500hz', 'estimator latency p50 @ 500 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.p99_500hz', 'estimator latency p99 @ 500 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.relay_p50_100hz', '  bare relay p50 @ 100 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.relay_p99_100hz', '  bare relay p99 @ 100 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.relay_p50_500hz', '  bare relay p50 @ 500 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.relay_p99_500hz', '  bare relay p99 @ 500 Hz', 'ms'),
        FigureSpec(n, 'node_latency_ms.overhead_p50_100hz', '  estimator − relay, p50 @ 100 Hz',
                   'ms', at_most(0.3)),
        FigureSpec(n, 'node_latency_ms.overhead_p50_500hz', '  estimator − relay, p50 @ 500 Hz',
                   'ms'),
        FigureSpec(n, 'estimator_cpu_us_per_sample', '  estimator work per sample, no DDS',
                   'µs'),
        FigureSpec(n, 'lost_samples_500hz', 'estimator samples lost @ 500 Hz', '', at_most(0)),
        FigureSpec(n, 'max_lossless_rate_hz', 'highest lossless input rate: estimator', 'Hz',
                   at_least(500)),
        FigureSpec(n, 'relay_max_lossless_rate_hz', '  bare relay', 'Hz'),
        FigureSpec(t, 'train_seconds_to_target', 'training to the validation target', 's',
                   at_most(5)),
        FigureSpec(t, 'ols_fit_seconds', '  OLS fit, same samples', 's'),
        FigureSpec(t, 'train_over_ols', '  training / OLS', '×'),
        FigureSpec(t, 'paper_over_train', "  paper's ~5 min / training", '×'),
        FigureSpec(t, 'roughness_over_train', '  roughness + trim-dip guards / training', '×'),
        FigureSpec(o, 'online_ingest_samples_per_s', 'trainer node: sample ingest while training',
                   'samples/s', at_least(10 * REALTIME_RATE_HZ)),
        FigureSpec(o, 'online_update_period_s', 'trainer node: model-update period', 's',
                   at_most(1)),
        *nodes,
        FigureSpec(m, 'peak_rss_mb.python_torch', '  bare python + import torch', 'MiB'),
        FigureSpec(m, 'peak_rss_mb.python_bare', '  bare python', 'MiB'),
        FigureSpec(s, 'scaling_exponent.replay', 'scaling exponent: replay time vs length', '',
                   at_most(EXPONENT_LIMIT)),
        FigureSpec(s, 'scaling_exponent.train', 'scaling exponent: training time vs length', '',
                   at_most(EXPONENT_LIMIT)),
    )


FIGURES = _specs()
GROUPS = ('evaluation', 'replay', 'training', 'online', 'node_latency', 'memory', 'scaling')
DDS_GROUPS = ('online', 'node_latency', 'memory')


@dataclass(frozen=True)
class Sizes:
    """How much each measurement does (see :data:`QUICK`, :data:`FULL`, :data:`TINY`)."""

    name: str
    eval_blocks: int
    eval_block_s: float
    replay_repeats: int
    latency: node_latency.LatencyPlan
    memory_feed_s: float
    ingest_phases: tuple[tuple[float, int], ...]
    epoch_budgets: tuple[int, ...]
    max_epochs: Optional[int]          # cap on the configured training epochs (None: as is)
    replay_minutes: tuple[float, ...]
    train_minutes: tuple[float, ...]
    scaling_budget_s: float            # cap on the scaling curves' time
    scaling_epochs: int
    run_budget_s: float                # the whole run; scaling gets what is left of it
    reserve_s: float                   # kept back for the profiles after the last group


FULL = Sizes('full', 15, 0.02, 3, node_latency.FULL_PLAN, 10.0,
             ((1000.0, 5000), (2000.0, 5000), (5000.0, 5000), (10000.0, 4000)),
             training.EPOCH_BUDGETS, None, (1.0, 10.0, 100.0), (1.0, 10.0, 100.0), 420.0, 3,
             570.0, 45.0)
QUICK = Sizes('quick', 5, 0.01, 1, node_latency.QUICK_PLAN, 1.0, ((1000.0, 1000),),
              (25, 50, 100, 200), 200, (0.35, 1.5), (0.5, 1.0, 2.0), 10.0, 2, 58.0, 6.0)
TINY = Sizes('tiny', 3, 0.005, 1,
             node_latency.LatencyPlan({100.0: 30, 500.0: 60}, (1000.0,), 60, drain_s=0.3),
             0.5, ((1000.0, 600),), (10, 20), 20, (0.3, 0.7), (0.5, 1.5), 10.0, 1, 60.0,
             0.0)


@dataclass
class Options:
    """Inputs and outputs of a run."""

    vehicle_file: Path
    bags_dir: Path
    out_dir: Path
    sizes: Sizes
    groups: Sequence[str] = GROUPS
    log: Log = print


@dataclass
class _Measured:
    """What one group measured: figure values, notes, JSON details, work to profile."""

    values: dict[str, float] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)
    profile: Optional[Callable[[], object]] = None


def _evaluation(w: Workload, opts: Options) -> _Measured:
    points = w.validation.inputs[:: max(1, len(w.validation) // 64)][:64]
    res = evaluation.measure(w.model.forward_mode.layers, points, blocks=opts.sizes.eval_blocks,
                             block_s=opts.sizes.eval_block_s,
                             reference=w.model.torch_function())
    single, batch = res.single_sample_us, res.batch_samples_per_s
    out = _Measured(details={'network': res.network, 'batch_size': res.batch_size,
                             'max_relative_jacobian_error': res.max_error,
                             'torch_rebuild_relative_error': res.torch_rebuild,
                             'float32_entry_relative_error': res.float32_entry_error})
    for name in evaluation.SINGLE_METHODS:
        out.values[f'single_sample_us.{name}'] = single[name]
    for name in ('jacfwd', 'autograd', 'finite_diff'):
        out.values[f'speedup.{name}'] = ratio(single[name], single['forward_mode'])
        out.notes[f'single_sample_us.{name}'] = f'max rel. error {res.max_error[name]:.1e}'
    for name in evaluation.BATCH_METHODS:
        out.values[f'batch_samples_per_s.{name}'] = batch[name]
    out.values['speedup.vmap_jacfwd'] = ratio(batch['forward_mode'], batch['vmap_jacfwd'])
    out.notes['batch_samples_per_s.forward_mode'] = 'float64'
    out.notes['batch_samples_per_s.forward_mode_float32'] = (
        f'every Jacobian entry within {res.float32_entry_error:.0e} of its largest '
        'magnitude, vs float64')
    out.notes['single_sample_us.forward_mode'] = res.network
    net, x = w.model.forward_mode, np.resize(points, (res.batch_size, points.shape[1]))

    def work() -> None:
        for p in np.resize(points, (5000, points.shape[1])):
            net.evaluate_one(p)
        for _ in range(50):
            net.evaluate(x)
    out.profile = work
    return out


def _replay(w: Workload, opts: Options, work: Path) -> _Measured:
    res = replay.measure(w.validation_bag, w.vehicle_file, w.model_file, work,
                         repeats=opts.sizes.replay_repeats)
    out = _Measured(details={'bag': str(w.validation_bag), 'samples': res.samples,
                             'seconds': res.seconds, 'flight_s': res.flight_s,
                             'ceiling_messages': res.ceiling_messages,
                             'ceiling_seconds': res.ceiling_seconds,
                             'ceiling_messages_per_s': res.ceiling_messages / res.ceiling_seconds})
    out.values = {'replay_samples_per_s': res.samples_per_s,
                  'replay_ceiling_samples_per_s': res.ceiling_samples_per_s,
                  'replay_ceiling_fraction': res.ceiling_fraction,
                  'replay_realtime_factor': res.realtime_factor}
    out.notes['replay_samples_per_s'] = f'{res.samples} samples of {w.validation_bag.name}'
    out.notes['replay_ceiling_samples_per_s'] = (
        f'{res.ceiling_messages / res.ceiling_seconds:,.0f} messages/s, '
        f'{res.ceiling_messages / res.samples:.2f} per sample')
    out.notes['replay_realtime_factor'] = f'{res.flight_s:.0f} s of flight'
    out.profile = lambda: replay.run_replay(w.validation_bag, w.vehicle_file, w.model_file,
                                            work / 'profiled_replay')
    return out


def _training(w: Workload, opts: Options) -> _Measured:
    res = training.measure(w.training, w.validation, w.validation_truth, w.training_config,
                           w.model, budgets=opts.sizes.epoch_budgets)
    names = res.coefficient_names
    out = _Measured(details={
        'nrms_definition': 'RMS(model - true coefficient) / std(true coefficient), '
                           'validation flight',
        'targets': dict(zip(names, res.targets)),
        'reference_nrms': dict(zip(names, res.reference_nrms)),
        'ols_nrms': dict(zip(names, res.ols_nrms)),
        'runs': [{'max_epochs': r.max_epochs, 'epochs': r.epochs, 'seconds': r.seconds,
                  'nrms': dict(zip(names, r.nrms)), 'met': r.met} for r in res.runs],
        'training_config': w.training_config.to_dict(),
        'training_samples': len(w.training)})
    # The slope guards' measures, as training runs them once per fit (every input, all rows).
    chosen = w.training.select(w.model.input_names)
    x, noise = chosen.inputs, np.sqrt(chosen.noise_variance())

    def guards() -> None:
        slopes = w.model.evaluate(x)[1]
        slope_roughness(w.model, x, noise, (), slopes=slopes)
        trim_dip(slopes, x, noise, ())
    rough_s = time_call(guards, blocks=3, block_s=0.05).median_s
    out.values = {'train_seconds_to_target': res.seconds_to_target,
                  'ols_fit_seconds': res.ols_fit_s,
                  'train_over_ols': ratio(res.seconds_to_target, res.ols_fit_s),
                  'paper_over_train': ratio(training.PAPER_TRAINING_S, res.seconds_to_target),
                  'roughness_over_train': ratio(rough_s, res.seconds_to_target)}
    out.notes['roughness_over_train'] = f'{rough_s:.3f} s on {len(x)} samples'
    met = next((r for r in res.runs if r.met), None)
    nrms = ', '.join(f'{n} {v:.3f}' for n, v in zip(names, met.nrms if met else res.runs[-1].nrms))
    out.notes['train_seconds_to_target'] = (
        f'{met.epochs} epochs, NRMS {nrms}' if met else f'target not met; NRMS {nrms}')
    out.notes['ols_fit_seconds'] = 'OLS NRMS ' + ', '.join(
        f'{n} {v:.3f}' for n, v in zip(names, res.ols_nrms))
    out.profile = lambda: fit_model(w.training, w.training_config)
    return out


def _online(w: Workload, opts: Options, work: Path) -> _Measured:
    from aero_sysid.benchmarks import online_training

    settings = _trainer_settings(w.vehicle_file)
    total = sum(n for _, n in opts.sizes.ingest_phases)
    if total >= settings['buffer_size']:
        raise ValueError(f'the ingest phases send {total} samples, not fewer than the '
                         f"trainer's buffer_size {settings['buffer_size']}: thinning would "
                         'hide samples from the count')
    # Record at least two update periods after the phases, so the period rests on intervals.
    res = online_training.measure(w.training, w.vehicle_file, work, opts.sizes.ingest_phases,
                                  observe_s=2.0 * settings['update_period'] + 1.0)
    out = _Measured(details={k: v for k, v in res.items() if k != 'model_bytes'})
    out.values = {'online_ingest_samples_per_s': res['ingest_samples_per_s'],
                  'online_update_period_s': res['update_period_s']}
    out.notes['online_ingest_samples_per_s'] = 'highest rate tried: ' + format(
        max(r for r, _ in opts.sizes.ingest_phases), 'g') + ' Hz'
    out.details['trainer_settings'] = settings
    out.notes['online_update_period_s'] = (
        f"update_period {settings['update_period']:g} s, time_budget "
        f"{settings['time_budget']:g} s; {len(res.get('model_arrivals_s', []))} models "
        f"published, median {res['model_interval_s']:.2g} s apart")

    def one_update() -> None:
        from aero_sysid.identification.training import IncrementalTrainer

        trainer = IncrementalTrainer(w.training_config, w.training.input_names,
                                     w.training.coefficient_names)
        trainer.add(w.training)
        trainer.update(settings['time_budget'])
    out.profile = one_update
    return out


def _trainer_settings(vehicle_file: Path) -> dict[str, Any]:
    from aero_sysid.nodes.trainer_node import TRAINER_SPECS
    from aero_sysid.parameters import node_values

    values = node_values(vehicle_file, 'trainer', TRAINER_SPECS)
    return {k: values[k] for k in ('update_period', 'time_budget', 'min_samples', 'buffer_size')}


def _node_latency(w: Workload, opts: Options, work: Path) -> _Measured:
    model = w.model
    res = node_latency.measure(model=model, model_file=w.model_file, vehicle=w.vehicle,
                               vehicle_file=w.vehicle_file, sampler_config=w.estimator_config,
                               work=work, plan=opts.sizes.latency)
    out = _Measured(details={name: {**run, 'phases': [
        {k: v for k, v in p.items() if k != 'samples_ms'} for p in run['phases']]}
        for name, run in res.items()})
    for who, prefix in (('estimator', ''), ('relay', 'relay_')):
        phases = {p['rate_hz']: p for p in res[who]['phases']}
        for rate in (100.0, 500.0):
            for q in ('p50', 'p99'):
                out.values[f'node_latency_ms.{prefix}{q}_{rate:.0f}hz'] = \
                    phases[rate]['latency_ms'][q]
    for rate in (100, 500):
        out.values[f'node_latency_ms.overhead_p50_{rate}hz'] = (
            out.values[f'node_latency_ms.p50_{rate}hz']
            - out.values[f'node_latency_ms.relay_p50_{rate}hz'])
    est = {p['rate_hz']: p for p in res['estimator']['phases']}
    out.values['lost_samples_500hz'] = est[500.0]['lost']
    out.values['max_lossless_rate_hz'] = res['estimator']['max_lossless_rate_hz']
    out.values['relay_max_lossless_rate_hz'] = res['relay']['max_lossless_rate_hz']
    out.notes['lost_samples_500hz'] = f"of {est[500.0]['sent']}"
    out.notes['max_lossless_rate_hz'] = 'ladder: ' + ', '.join(
        f"{p['rate_hz']:g} Hz lost {p['lost']}" for p in res['estimator']['phases'])
    cost = node_latency.estimator_work(w.vehicle, w.estimator_config, model, 2000)
    t0 = time.perf_counter()
    cost()
    out.values['estimator_cpu_us_per_sample'] = (time.perf_counter() - t0) / 2000 * 1e6
    out.notes['estimator_cpu_us_per_sample'] = 'sampler + estimate + serialise, in process'
    out.profile = cost
    return out


def _memory(w: Workload, opts: Options, work: Path,
            measured: dict[str, '_Measured']) -> _Measured:
    """Peak RSS per node; the estimator's and trainer's come from their own runs when made."""
    from aero_sysid.benchmarks import memory

    out = _Measured()
    sources = {}
    if 'node_latency' in measured:
        out.values['peak_rss_mb.estimator'] = measured['node_latency'].details['estimator'][
            'peak_rss_mb']
        sources['estimator'] = 'at the end of the latency run'
    if 'online' in measured:
        out.values['peak_rss_mb.trainer'] = measured['online'].details['peak_rss_mb']
        sources['trainer'] = 'at the end of the ingest run (training on what it buffered)'
    start = {name: module for name, module in memory.NODE_MODULES.items()
             if f'peak_rss_mb.{name}' not in out.values}
    peaks = memory.node_peak_rss_mb(w.vehicle_file, w.model_file, work,
                                    feed_s=opts.sizes.memory_feed_s, nodes=start) if start else {}
    for name, value in peaks.items():
        out.values[f'peak_rss_mb.{name}'] = value
        sources[name] = f'after {opts.sizes.memory_feed_s:g} s of 100 Hz state input'
    for name, text in sources.items():
        out.notes[f'peak_rss_mb.{name}'] = text
    out.details['measured'] = sources
    bare = memory.python_peak_rss_mb({'python_torch': 'import torch', 'python_bare': '',
                                      'python_rclpy_numpy': 'import numpy, rclpy'})
    out.values['peak_rss_mb.python_torch'] = bare['python_torch']
    out.values['peak_rss_mb.python_bare'] = bare['python_bare']
    out.details['python_rclpy_numpy_mb'] = bare['python_rclpy_numpy']
    out.notes['peak_rss_mb.python_torch'] = (
        f"python + rclpy + numpy: {bare['python_rclpy_numpy']:.0f} MiB")
    return out


def _scaling(w: Workload, opts: Options, work: Path, deadline: float) -> _Measured:
    """Training curve first (cheap), then replay with the time left before ``deadline``."""
    sizes = opts.sizes

    def budget() -> float:
        return min(sizes.scaling_budget_s, deadline - time.perf_counter() - sizes.reserve_s)

    train = scaling.training_curve(w.training, w.training_config, sizes.train_minutes,
                                   budget(), sizes.scaling_epochs)
    curves = {
        'replay': scaling.replay_curve(w.validation_bag, w.vehicle_file, w.model_file, work,
                                       sizes.replay_minutes, budget()),
        'train': train,
    }
    png = scaling.plot(curves, opts.out_dir / 'bench.png')
    out = _Measured(details={name: {'points': [asdict(p) for p in c.points],
                                    'skipped': [{'minutes': m, 'reason': why}
                                                for m, why in c.skipped]}
                             for name, c in curves.items()})
    out.details['plot'] = str(png)
    out.details['train_epochs'] = sizes.scaling_epochs
    largest = max((p.minutes for p in train.points), default=0.0)
    one_epoch = replace(w.training_config, max_epochs=1, patience=None)
    out.profile = lambda: fit_model(scaling.tile_samples(w.training, largest), one_epoch)
    for name, curve in curves.items():
        out.values[f'scaling_exponent.{name}'] = curve.exponent
        skipped = ''.join(f'; {m:g} min skipped ({why})' for m, why in curve.skipped)
        out.notes[f'scaling_exponent.{name}'] = ', '.join(
            f'{p.minutes:.2g} min {p.seconds:.2g} s' for p in curve.points) + skipped
    return out


def prepare_workload(opts: Options) -> Workload:
    """The flights, samples and model for ``opts`` (trained with the trainer's settings)."""
    config = _training_config(opts.vehicle_file, opts.sizes.max_epochs)
    return prepare(opts.vehicle_file, opts.bags_dir, opts.out_dir / 'work', config,
                   lambda s: opts.log('      ' + s))


def run(opts: Options, workload: Optional[Workload] = None) -> Report:
    """Run the selected groups in order on ``workload`` (prepared here when None)."""
    import torch

    torch.set_num_threads(1)
    unknown = sorted(set(opts.groups) - set(GROUPS))
    if unknown:
        raise ValueError(f'unknown benchmark group(s): {", ".join(unknown)}')
    out_dir = opts.out_dir
    work = out_dir / 'work'
    (out_dir / 'profiles').mkdir(parents=True, exist_ok=True)
    deadline = time.perf_counter() + opts.sizes.run_budget_s
    report = Report()
    report.details['environment'] = {'cpus': os.cpu_count(), 'load_average_start':
                                     os.getloadavg(), 'sizes': opts.sizes.name,
                                     'torch_threads': torch.get_num_threads()}
    groups = [g for g in GROUPS if g in opts.groups]
    opts.log(f'[0/{len(groups)}] workload: flights, samples, model '
             f'({opts.sizes.name} sizes)')
    t0 = time.perf_counter()
    w = workload if workload is not None else prepare_workload(opts)
    report.details['workload'] = {
        'bags': w.bag_source, 'training_bag': str(w.training_bag),
        'validation_bag': str(w.validation_bag), 'model_file': str(w.model_file),
        'network': evaluation.describe(w.model.forward_mode.layers),
        'first_training_s': w.report.wall_time_s, 'seconds': time.perf_counter() - t0}
    measured: dict[str, _Measured] = {}
    stages: dict[str, Callable[[], _Measured]] = {
        'evaluation': lambda: _evaluation(w, opts),
        'replay': lambda: _replay(w, opts, work),
        'training': lambda: _training(w, opts),
        'online': lambda: _online(w, opts, work / 'online'),
        'node_latency': lambda: _node_latency(w, opts, work / 'latency'),
        'memory': lambda: _memory(w, opts, work / 'memory', measured),
        'scaling': lambda: _scaling(w, opts, work / 'scaling', deadline),
    }
    titles = {'evaluation': 'derivative evaluation: forward mode vs jacfwd, autograd, FD',
              'replay': 'offline replay vs bare rosbags read',
              'training': 'training to the validation target vs OLS',
              'online': 'trainer node: ingest while training, update period (DDS)',
              'node_latency': 'estimator node vs bare relay through DDS',
              'memory': 'peak RSS of each node at steady state',
              'scaling': 'replay and training time vs flight length'}
    for i, group in enumerate(groups, 1):
        opts.log(f'[{i}/{len(groups)}] {titles[group]}')
        t = time.perf_counter()
        try:
            measured[group] = stages[group]()
        except Exception as exc:  # noqa: BLE001 - one failed group must not stop the others
            report.errors[group] = f'{type(exc).__name__}: {exc}'
            (out_dir / 'profiles' / f'{group}_error.txt').write_text(traceback.format_exc())
            opts.log(f'      not measured: {report.errors[group]}')
        opts.log(f'      {time.perf_counter() - t:.1f} s')
    _fill(report, groups, measured, out_dir / 'profiles', opts.log)
    report.details['environment']['load_average_end'] = os.getloadavg()
    return report


def _training_config(vehicle_file: Path, max_epochs: Optional[int]) -> Any:
    """The trainer's training settings from the parameter file, epochs capped for small runs."""
    from aero_sysid.identification.training_parameters import training_config_from, TRAINING_SPECS
    from aero_sysid.parameters import node_values

    config = training_config_from(node_values(vehicle_file, 'trainer',
                                                        TRAINING_SPECS))
    if max_epochs is not None and config.max_epochs > max_epochs:
        config = replace(config, max_epochs=max_epochs)
    return config


def _fill(report: Report, groups: Sequence[str], measured: dict[str, _Measured],
          profiles: Path, log: Log) -> None:
    for spec in FIGURES:
        m = measured.get(spec.group)
        value = m.values.get(spec.key, math.nan) if m else math.nan
        note = m.notes.get(spec.key, '') if m else ''
        if spec.group not in groups:
            note = 'not run'
        report.add(spec.key, spec.label, value, spec.unit, spec.target, note)
    for group, m in measured.items():
        report.details[group] = m.details
        missed = [f for f in report.figures if f.status == 'MISS'
                  and any(s.key == f.key and s.group == group for s in FIGURES)]
        if missed and m.profile is not None:
            log(f'      profiling {group} (missed: {", ".join(f.key for f in missed)})')
            path = write_profile(m.profile, profiles / f'{group}.txt')
            for fig in missed:
                fig.profile = path

