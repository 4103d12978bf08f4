"""The trainer benchmark driver process: publishes coefficient samples, watches the trainer.

``python -m aero_sysid.benchmarks.ingest_driver SAMPLES.npz --phases 1000:5000 --out R.json``
publishes the samples of an ``.npz`` (``stamps``, ``inputs``, ``coefficients``, ``input_names``,
``coefficient_names``) on ``samples`` as the sampler node would, ``count`` at ``rate`` Hz per
phase, while recording when each new model version arrives on ``model`` and what the trainer
reports on ``/diagnostics``: its ``buffered`` and ``queued`` counts. After each phase the driver
waits until the trainer has nothing queued and its buffer has stopped growing; the growth of the
buffer over the phase is the number of samples it ingested. After the last phase it waits for at
least ``--min-models`` model arrivals in all, and records until ``--observe`` s after the last
phase ended. The trainer's reported rate of training updates (one per ``update_period`` once it
has enough samples; a model is published only when it validates better) is recorded with each
report. rclpy is imported inside :func:`main`.
"""

import argparse
from pathlib import Path
import sys
import time
from typing import Any, Optional

import numpy as np

from aero_sysid.benchmarks.driver_graph import DriverGraph, parse_phases, write_result
from aero_sysid.messages.sample_arrays import sample_array

SETTLE_TIMEOUT_S = 8.0
UPDATE_RATE_KEY = 'rate/updates (Hz)'    # trainer diagnostics: training updates per second


def main(argv: Optional[list[str]] = None) -> int:
    """Run the driver; writes the results JSON; 1 if the trainer was not found."""
    parser = argparse.ArgumentParser(prog='ingest_driver', description=__doc__.splitlines()[0])
    parser.add_argument('samples', type=Path)
    parser.add_argument('--phases', required=True, help='rate_hz:count,...')
    parser.add_argument('--out', type=Path, required=True)
    parser.add_argument('--trainer', default='trainer', help='trainer node name')
    parser.add_argument('--discovery-timeout', type=float, default=20.0)
    parser.add_argument('--min-models', type=int, default=3,
                        help='after the phases, wait until this many models have arrived')
    parser.add_argument('--model-timeout', type=float, default=10.0,
                        help='longest wait (s) for them after the phases')
    parser.add_argument('--observe', type=float, default=0.0,
                        help='record the trainer until this many seconds after the last phase')
    args = parser.parse_args(argv)

    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Float64MultiArray, UInt8MultiArray

    from aero_sysid.messages.arrays import encode
    from aero_sysid.nodes.message_types import rclpy_types
    from aero_sysid.nodes.qos import MODEL_QOS, SAMPLES_QOS

    with np.load(args.samples) as data:
        stamps, inputs, coefficients = data['stamps'], data['inputs'], data['coefficients']
        names = (tuple(data['input_names'].tolist()), tuple(data['coefficient_names'].tolist()))
    types = rclpy_types()
    messages = [encode(sample_array(float(stamps[i]), inputs[i], coefficients[i], *names), types)
                for i in range(len(stamps))]
    phases = parse_phases(args.phases)

    graph = DriverGraph('bench_ingest_driver', SingleThreadedExecutor)
    node, spin_until = graph.node, graph.spin_until
    publisher = node.create_publisher(Float64MultiArray, 'samples', SAMPLES_QOS)
    models: list[tuple[float, int]] = []          # (arrival time s, payload bytes)
    reports: list[tuple[float, int, int]] = []    # (arrival time s, buffered, queued)
    update_rates: list[tuple[float, float]] = []  # (arrival time s, training updates / s)

    def on_model(msg: Any) -> None:
        models.append((time.perf_counter(), len(msg.data)))

    def on_diagnostics(msg: Any) -> None:
        for status in msg.status:
            if status.hardware_id.lstrip('/').split('/')[-1] != args.trainer:
                continue
            values = {kv.key: kv.value for kv in status.values}
            if 'buffered' in values and 'queued' in values:
                t = time.perf_counter()
                reports.append((t, int(values['buffered']), int(values['queued'])))
                if UPDATE_RATE_KEY in values:
                    update_rates.append((t, float(values[UPDATE_RATE_KEY])))

    node.create_subscription(UInt8MultiArray, 'model', on_model, MODEL_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)
    result: dict[str, Any] = {'phases': [], 'error': None}

    def settled_buffer(after: float) -> Optional[int]:
        """Buffered count once two reports after ``after`` show nothing queued and no growth."""
        deadline = time.perf_counter() + SETTLE_TIMEOUT_S
        while time.perf_counter() < deadline:
            spin_until(time.perf_counter() + 0.05)
            recent = [r for r in reports if r[0] > after]
            if len(recent) >= 2 and recent[-1][2] == 0 and recent[-1][1] == recent[-2][1]:
                return recent[-1][1]
        return None

    try:
        t0 = time.perf_counter()
        while publisher.get_subscription_count() < 1 or not reports:
            if time.perf_counter() - t0 > args.discovery_timeout:
                result['error'] = 'trainer not discovered (no subscription or diagnostics)'
                return write_result(args.out, result, 1)
            spin_until(time.perf_counter() + 0.05)
        while reports[-1][2] != 0:                # nothing may be queued before we start
            if time.perf_counter() - t0 > args.discovery_timeout:
                result['error'] = 'trainer diagnostics never showed an empty queue'
                return write_result(args.out, result, 1)
            spin_until(time.perf_counter() + 0.05)
        before = reports[-1][1]
        i, t_end = 0, time.perf_counter()
        for rate, count in phases:
            stop = min(len(messages), i + count)
            t_start = time.perf_counter()
            for j in range(i, stop):
                spin_until(t_start + (j - i) / rate)
                publisher.publish(messages[j])
            t_end = time.perf_counter()
            after = settled_buffer(t_end)
            sent = stop - i
            ingested = None if after is None else after - before
            result['phases'].append({
                'rate_hz': rate, 'sent': sent,
                'achieved_hz': (sent - 1) / max(t_end - t_start, 1e-9),
                'ingested': ingested, 'lost': None if ingested is None else sent - ingested})
            before = after if after is not None else before
            i = stop
        deadline = time.perf_counter() + args.model_timeout
        while len(models) < args.min_models and time.perf_counter() < deadline:
            spin_until(time.perf_counter() + 0.05)
        spin_until(t_end + args.observe)
        result['model_arrivals_s'] = [t - t0 for t, _ in models]
        result['model_bytes'] = [n for _, n in models]
        result['update_rates'] = [(t - t0, rate) for t, rate in update_rates]
        return write_result(args.out, result, 0)
    finally:
        graph.close()


if __name__ == '__main__':
    sys.exit(main())
