"""Figure 4: estimator latency through DDS, against a bare relay, between separate processes.

The node under test (the estimator node, or :mod:`.relay_node` as the baseline) and the driver
(:mod:`.latency_driver`) run as separate processes on one ROS domain of their own. Each runs the
same phases: a fixed count of samples at 100 Hz and 500 Hz (latency percentiles), then a rate
ladder; the highest ladder rate whose every sample was answered, at an achieved publish rate
within 5% of nominal, is the highest rate sustained with no loss.
"""

from dataclasses import dataclass
import json
import math
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence

import numpy as np

from aero_sysid.benchmarks.processes import (
    ChildProcess,
    node_command,
    ros_environment,
    write_node_parameters,
)
from aero_sysid.benchmarks.relay_node import relay_array
from aero_sysid.benchmarks.state_sequence import (
    MESSAGE_KINDS,
    serialised_messages,
    StateSequence,
    synthetic_flight,
)
from aero_sysid.errors import AeroSysidError
from aero_sysid.identification.model import AeroModel
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig
from aero_sysid.sampling.vehicle import Vehicle

ESTIMATOR_MODULE = 'aero_sysid.nodes.estimator_node'
RELAY_MODULE = 'aero_sysid.benchmarks.relay_node'
DRIVER_MODULE = 'aero_sysid.benchmarks.latency_driver'
SEQUENCE_RATE_HZ = 100.0      # stamp spacing of the synthetic flight
WARMUP_SAMPLES = 1000         # room for the driver's warm-up at the start of the sequence
SUSTAINED_FRACTION = 0.95     # achieved/nominal publish rate for a ladder step to count


class NodeUnavailable(AeroSysidError):
    """The node under test did not start, was not discovered or never answered."""


@dataclass(frozen=True)
class LatencyPlan:
    """Samples to publish: ``latency_counts`` per rate (Hz), ``ladder_count`` per ladder rate."""

    latency_counts: Mapping[float, int]
    ladder_rates: Sequence[float]
    ladder_count: int
    drain_s: float = 0.5

    def phases(self) -> list[tuple[float, int]]:
        """(rate_hz, count) of every phase, latency phases first."""
        return list(self.latency_counts.items()) + [(r, self.ladder_count)
                                                    for r in self.ladder_rates]

    @property
    def samples(self) -> int:
        """Samples the phases publish (warm-up excluded)."""
        return sum(count for _, count in self.phases())

    def duration_s(self) -> float:
        """Nominal seconds of publishing and draining."""
        return sum(count / rate + self.drain_s + 0.2 for rate, count in self.phases())


QUICK_PLAN = LatencyPlan({100.0: 100, 500.0: 250}, (1000.0,), 250, drain_s=0.3)
FULL_PLAN = LatencyPlan({100.0: 2000, 500.0: 5000}, (1000.0, 2000.0, 4000.0), 4000)


def estimator_outputs(seq: StateSequence, vehicle: Vehicle, config: SamplerConfig,
                      model: AeroModel) -> np.ndarray:
    """The flattened derivatives (N, n_out·n_in) the estimator should publish for each sample.

    Computed with the core sampler and estimator from the bytes the driver publishes, as the
    node does; a sample the sampler does not emit gets a NaN row (it can never be matched).
    """
    from aero_sysid.estimation.estimator import Estimator

    sampler = CoefficientSampler(vehicle, config)
    estimator = Estimator(model, config.inputs)
    index = {int(s): i for i, s in enumerate(seq.stamps_ns)}
    expected = np.full((len(seq), len(model.output_names) * len(model.input_names)), math.nan)
    for messages in serialised_messages(seq):
        for kind, data in zip(MESSAGE_KINDS, messages):
            for sample in sampler.add_serialised(kind, data):
                row = index[int(round(sample.stamp * 1e9))]
                expected[row] = estimator.estimate(sample).jacobian.ravel()
    return expected


def estimator_work(vehicle: Vehicle, config: SamplerConfig, model: AeroModel,
                   n: int) -> Callable[[], None]:
    """The estimator node's work for ``n`` samples without DDS, as one callable.

    Per sample, as the node does it: the CDR bytes of the three state messages through the
    sampler, the estimate, and the two output arrays and the status written as CDR bytes.
    """
    from aero_sysid.estimation.estimator import Estimator
    from aero_sysid.messages.bagio import array_serialiser
    from aero_sysid.messages.cdr import diagnostic_status

    messages = serialised_messages(synthetic_flight(n, SEQUENCE_RATE_HZ))
    derivatives = array_serialiser(model.output_names, model.input_names)
    coefficients = array_serialiser(model.output_names)

    def run() -> None:
        sampler = CoefficientSampler(vehicle, config)
        estimator = Estimator(model, config.inputs)
        for sample_msgs in messages:
            for kind, data in zip(MESSAGE_KINDS, sample_msgs):
                for sample in sampler.add_serialised(kind, data):
                    estimate = estimator.estimate(sample)
                    derivatives(estimate.jacobian)
                    coefficients(estimate.coefficients)
                    level, message, values = estimate.status()
                    diagnostic_status(level, 'estimate', message, 'estimator', values)
    return run


def relay_outputs(seq: StateSequence, rows: Sequence[str], cols: Sequence[str]) -> np.ndarray:
    """The flattened arrays (N, rows·cols) the relay publishes for each sample."""
    return np.stack([relay_array(int(s), tuple(rows), tuple(cols)).values.ravel()
                     for s in seq.stamps_ns])


def run_driver(sequence: Path, phases: Sequence[tuple[float, int]], work: Path,
               env: Mapping[str, str], *, name: str, subscribers: int = 1,
               drain_s: float = 0.5, under_test: Optional[ChildProcess] = None) -> dict[str, Any]:
    """Run the driver process over ``sequence`` and return its results.

    Raises:
        NodeUnavailable: the node under test died, was not discovered or did not answer.
    """
    out = work / f'{name}.json'
    cmd = [*node_command(DRIVER_MODULE)[:3], str(sequence),
           '--phases', ','.join(f'{r:g}:{n}' for r, n in phases), '--out', str(out),
           '--subscribers', str(subscribers), '--drain', str(drain_s)]
    budget = 60.0 + sum(n / r + drain_s + 0.5 for r, n in phases)
    with ChildProcess(f'{name}_driver', cmd, env, work / 'logs') as driver:
        code = driver.wait(budget)
        if code is None:
            raise NodeUnavailable(f'{name}: driver did not finish within {budget:.0f} s '
                                  f'(log: {driver.log_path})')
    if under_test is not None and not under_test.alive():
        raise NodeUnavailable(f'{under_test.name} exited (code {under_test.proc.returncode}): '
                              f'{under_test.log_tail()} (log: {under_test.log_path})')
    if not out.exists():
        raise NodeUnavailable(f'{name}: driver failed: {driver.log_tail()} '
                              f'(log: {driver.log_path})')
    result = json.loads(out.read_text())
    if result.get('error'):
        where = f' (log: {under_test.log_path})' if under_test is not None else ''
        raise NodeUnavailable(f'{name}: {result["error"]}{where}')
    return dict(result)


def max_lossless_rate(phases: Sequence[Mapping[str, Any]]) -> float:
    """Highest phase rate (Hz) such that it and every slower phase lost nothing and kept pace."""
    best = 0.0
    for phase in sorted(phases, key=lambda p: p['rate_hz']):
        if phase['lost'] or phase['achieved_hz'] < SUSTAINED_FRACTION * phase['rate_hz']:
            break
        best = phase['rate_hz']
    return best


def measure(*, model: AeroModel, model_file: Path, vehicle: Vehicle, vehicle_file: Path,
            sampler_config: SamplerConfig, work: Path, plan: LatencyPlan) -> dict[str, Any]:
    """Relay and estimator through the same phases; returns per-node phase results and RSS.

    Result: ``{'relay': {...}, 'estimator': {...}}``, each with ``phases`` (see the driver),
    ``max_lossless_rate_hz`` and ``peak_rss_mb`` of the node process.
    """
    work.mkdir(parents=True, exist_ok=True)
    env = ros_environment(work / 'logs')
    seq = synthetic_flight(WARMUP_SAMPLES + plan.samples, SEQUENCE_RATE_HZ)
    rows, cols = model.output_names, model.input_names
    results: dict[str, Any] = {}
    nodes = {
        'relay': (node_command(RELAY_MODULE, {'rows': ','.join(rows), 'cols': ','.join(cols)}),
                  relay_outputs(seq, rows, cols)),
        'estimator': (node_command(ESTIMATOR_MODULE, params_files=(
            vehicle_file, write_node_parameters(work / 'estimator.yaml', 'estimator',
                                                {'model': str(model_file)}))),
                      estimator_outputs(seq, vehicle, sampler_config, model)),
    }
    for name, (cmd, expected) in nodes.items():
        path = work / f'{name}_sequence.npz'
        seq.with_expected(expected).save(path)
        with ChildProcess(name, cmd, env, work / 'logs') as node:
            run = run_driver(path, plan.phases(), work, env, name=name, drain_s=plan.drain_s,
                             under_test=node)
            run['peak_rss_mb'] = node.peak_rss_mb()
        run['max_lossless_rate_hz'] = max_lossless_rate(run['phases'])
        results[name] = run
    return results
