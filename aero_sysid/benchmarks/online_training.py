"""Figure 5, on-line part: the trainer node's sample ingest while training, and its update period.

The trainer node runs as its own process with the vehicle parameter file (its ``update_period``,
``time_budget`` and training settings); the driver (:mod:`.ingest_driver`) publishes the training
flight's samples on ``samples`` at rising rates and counts, from the trainer's diagnostics, how
many it buffered. The highest rate with nothing lost, at an achieved publish rate within 5% of
nominal, is the ingest rate sustained. The update period is the mean interval between two
training updates while the trainer trains (from the update rate in its diagnostics, from the
first model on); each update publishes a model only when it validates better than the last, so
the intervals between models arriving on ``model`` are reported beside it.
"""

import json
import math
from pathlib import Path
import statistics
from typing import Any, Sequence

import numpy as np

from aero_sysid.benchmarks.node_latency import NodeUnavailable, SUSTAINED_FRACTION
from aero_sysid.benchmarks.processes import ChildProcess, node_command, ros_environment
from aero_sysid.sampling.samples import SampleSet

TRAINER_MODULE = 'aero_sysid.nodes.trainer_node'
DRIVER_MODULE = 'aero_sysid.benchmarks.ingest_driver'


def save_samples(samples: SampleSet, count: int, path: Path) -> None:
    """Write ``count`` samples (``samples`` cycled, stamps kept increasing) to an ``.npz``."""
    span = float(samples.stamps[-1] - samples.stamps[0]) + 0.01
    index = np.arange(count) % len(samples)
    stamps = samples.stamps[index] + (np.arange(count) // len(samples)) * span
    np.savez(path, stamps=stamps, inputs=samples.inputs[index],
             coefficients=samples.coefficients[index],
             input_names=np.array(samples.input_names),
             coefficient_names=np.array(samples.coefficient_names))


def sustained_rate(phases: Sequence[dict[str, Any]]) -> float:
    """Highest phase rate (Hz) that it and every slower phase ingested in full, at pace."""
    best = 0.0
    for phase in sorted(phases, key=lambda p: p['rate_hz']):
        if phase['lost'] is None or phase['lost'] > 0 \
                or phase['achieved_hz'] < SUSTAINED_FRACTION * phase['rate_hz']:
            break
        best = phase['rate_hz']
    return best


def model_interval(arrivals: Sequence[float]) -> float:
    """Median interval (s) between model arrivals; NaN with fewer than two."""
    if len(arrivals) < 2:
        return math.nan
    return statistics.median(np.diff(np.asarray(arrivals)).tolist())


def update_period(rates: Sequence[tuple[float, float]], since: float) -> float:
    """Mean seconds per training update from (time s, updates/s) reports after ``since``.

    Each report's rate covers the time since the previous report, so the updates made are
    Σ rate_i·(t_i − t_{i−1}); NaN when none were made.
    """
    times = np.array([t for t, _ in rates if t > since])
    values = np.array([r for t, r in rates if t > since])
    if times.size < 2:
        return math.nan
    updates = float(np.sum(values[1:] * np.diff(times)))
    return (times[-1] - times[0]) / updates if updates > 0 else math.nan


def measure(samples: SampleSet, vehicle_file: Path, work: Path,
            phases: Sequence[tuple[float, int]], *, observe_s: float = 0.0,
            min_models: int = 1) -> dict[str, Any]:
    """Run the trainer node against the ingest driver; its results, with figures added.

    Adds ``ingest_samples_per_s``, ``update_period_s`` and the trainer's ``peak_rss_mb`` to
    the driver's results.

    Raises:
        NodeUnavailable: the trainer did not start, was not found or the driver failed.
    """
    work.mkdir(parents=True, exist_ok=True)
    env = ros_environment(work / 'logs')
    path = work / 'ingest_samples.npz'
    save_samples(samples, sum(n for _, n in phases), path)
    out = work / 'ingest.json'
    cmd = [*node_command(DRIVER_MODULE)[:3], str(path), '--out', str(out),
           '--phases', ','.join(f'{r:g}:{n}' for r, n in phases),
           '--min-models', str(min_models), '--model-timeout', '10',
           '--observe', str(observe_s)]
    budget = 70.0 + observe_s + sum(n / r + 10.0 for r, n in phases)
    with ChildProcess('trainer', node_command(TRAINER_MODULE, params_files=(vehicle_file,)), env,
                      work / 'logs') as trainer:
        with ChildProcess('ingest_driver', cmd, env, work / 'logs') as driver:
            if driver.wait(budget) is None:
                raise NodeUnavailable(f'ingest driver did not finish within {budget:.0f} s '
                                      f'(log: {driver.log_path})')
        peak = trainer.peak_rss_mb()
        if not trainer.alive():
            raise NodeUnavailable(f'trainer exited: {trainer.log_tail()} '
                                  f'(log: {trainer.log_path})')
    if not out.exists():
        raise NodeUnavailable(f'ingest driver failed: {driver.log_tail()} '
                              f'(log: {driver.log_path})')
    result: dict[str, Any] = json.loads(out.read_text())
    if result.get('error'):
        raise NodeUnavailable(f'trainer: {result["error"]} (log: {trainer.log_path})')
    arrivals = result.get('model_arrivals_s', [])
    result['ingest_samples_per_s'] = sustained_rate(result['phases'])
    result['update_period_s'] = update_period(result.get('update_rates', []),
                                              arrivals[0] if arrivals else math.inf)
    result['model_interval_s'] = model_interval(arrivals)
    result['peak_rss_mb'] = peak
    return result
