"""The DDS benchmark driver process: publishes state samples on a schedule, times the replies.

``python -m aero_sysid.benchmarks.latency_driver SEQUENCE.npz --phases 100:1000,500:3000
--out RESULT.json`` reads a :class:`~aero_sysid.benchmarks.state_sequence.StateSequence`, waits
until the node under test has discovered it, warms the node up at 50 Hz, then runs each phase:
``count`` samples at ``rate`` Hz, each as ``odom``, ``controls`` and ``imu`` (last) with one
stamp. A ``derivatives`` message is matched to its sample by value (nearest expected output
among the samples just published), and its latency is its receive time minus the time just
before that sample's ``imu`` was published (``time.perf_counter``, this process). A sample
whose output has not arrived ``--drain`` s after its phase ends is lost.

The driver keeps its own work out of the figure: every state message is serialised before the
timing starts and published as CDR bytes (no message conversion between the clock read and the
``imu`` leaving), the output is taken as bytes on an EventsExecutor and timed on entry to its
callback (decoded after), and the garbage collector does not scan the prepared messages.

With an empty ``expected`` array nothing is matched: the driver only feeds the graph (memory
runs) and counts the outputs it receives. rclpy is imported inside :func:`main`.
"""

import argparse
from dataclasses import asdict, dataclass, field
import gc
import math
from pathlib import Path
import sys
import time
from typing import Any, Optional

import numpy as np

from aero_sysid.benchmarks.driver_graph import DriverGraph, parse_phases, write_result
from aero_sysid.benchmarks.state_sequence import MESSAGE_KINDS, serialised_messages, StateSequence

MATCH_WINDOW = 512      # an output is matched among the last this many published samples
MATCH_TOLERANCE = 1e-9  # largest |received - expected| relative to the output's size
WARMUP_RATE_HZ = 50.0
WARMUP_MATCHED = 10     # consecutive matched outputs that end the warm-up


@dataclass
class PhaseResult:
    """One phase: nominal and achieved publish rate, counts, latency percentiles (ms)."""

    rate_hz: float
    achieved_hz: float
    sent: int
    received: int
    lost: int
    unmatched: int
    latency_ms: dict[str, float] = field(default_factory=dict)
    samples_ms: list[float] = field(default_factory=list)   # every latency, in publish order


def latency_summary(latency_s: np.ndarray) -> dict[str, float]:
    """Percentiles p50, p90, p99, max and the mean of latencies (s), in ms; NaN if none."""
    if latency_s.size == 0:
        return {k: math.nan for k in ('p50', 'p90', 'p99', 'max', 'mean')}
    ms = latency_s * 1e3
    p50, p90, p99 = np.percentile(ms, [50, 90, 99])
    return {'p50': float(p50), 'p90': float(p90), 'p99': float(p99),
            'max': float(ms.max()), 'mean': float(ms.mean())}


class OutputMatcher:
    """Matches received outputs to published samples by value and keeps their receive times."""

    def __init__(self, expected: np.ndarray) -> None:
        self.expected = expected                       # (N, m)
        self.received = np.full(len(expected), math.nan)
        self.published = 0                             # samples published so far
        self.unmatched = 0
        self.count = 0

    @property
    def matching(self) -> bool:
        """Whether outputs are matched (False: only counted)."""
        return self.expected.shape[1] > 0

    def receive(self, values: np.ndarray, t: float) -> Optional[int]:
        """Record an output that arrived at ``t``; return the sample index it matched, or None."""
        self.count += 1
        if not self.matching:
            return None
        lo = max(0, self.published - MATCH_WINDOW)
        candidates = self.expected[lo:self.published]
        if values.shape[0] != self.expected.shape[1] or candidates.shape[0] == 0:
            self.unmatched += 1
            return None
        error = np.abs(candidates - values).max(axis=1)
        j = int(np.argmin(error))
        if error[j] > MATCH_TOLERANCE * (1.0 + float(np.abs(values).max())):
            self.unmatched += 1
            return None
        index = lo + j
        if math.isnan(self.received[index]):
            self.received[index] = t
        return index


def main(argv: Optional[list[str]] = None) -> int:
    """Run the driver; writes the results JSON and returns 0, or 1 if the node never answered."""
    parser = argparse.ArgumentParser(prog='latency_driver', description=__doc__.splitlines()[0])
    parser.add_argument('sequence', type=Path)
    parser.add_argument('--phases', required=True, help='rate_hz:count,... (e.g. 100:1000)')
    parser.add_argument('--out', type=Path, required=True)
    parser.add_argument('--subscribers', type=int, default=1,
                        help='state subscribers to discover before publishing')
    parser.add_argument('--discovery-timeout', type=float, default=20.0)
    parser.add_argument('--warmup-timeout', type=float, default=20.0)
    parser.add_argument('--drain', type=float, default=0.5)
    args = parser.parse_args(argv)

    from rclpy.experimental import EventsExecutor
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    from aero_sysid.nodes.qos import OUTPUT_QOS, STATE_QOS
    from aero_sysid.nodes.state_input import STATE_TYPES

    seq = StateSequence.load(args.sequence)
    phases = parse_phases(args.phases)
    matcher = OutputMatcher(seq.expected)
    messages = serialised_messages(seq)
    gc.collect()
    gc.freeze()

    graph = DriverGraph('bench_driver', EventsExecutor)
    node, spin_until = graph.node, graph.spin_until
    publishers = {kind: node.create_publisher(STATE_TYPES[kind], kind, STATE_QOS)
                  for kind in MESSAGE_KINDS}

    def on_output(data: bytes) -> None:
        t = time.perf_counter()
        msg = deserialize_message(data, Float64MultiArray)
        matcher.receive(np.frombuffer(msg.data, dtype=np.float64), t)

    node.create_subscription(Float64MultiArray, 'derivatives', on_output, OUTPUT_QOS, raw=True)
    result: dict[str, Any] = {'phases': [], 'error': None}
    publish_times = np.full(len(seq), math.nan)

    def publish(i: int) -> None:
        odom, controls, imu = messages[i]
        publishers['odom'].publish(odom)
        publishers['controls'].publish(controls)
        publish_times[i] = time.perf_counter()
        publishers['imu'].publish(imu)
        matcher.published = i + 1

    try:
        t0 = time.perf_counter()
        while not (all(p.get_subscription_count() >= args.subscribers
                       for p in publishers.values())
                   and (not matcher.matching or node.count_publishers('derivatives') >= 1)):
            if time.perf_counter() - t0 > args.discovery_timeout:
                result['error'] = 'node under test not discovered'
                return write_result(args.out, result, 1)
            spin_until(time.perf_counter() + 0.05)
        result['discovery_s'] = time.perf_counter() - t0

        # Warm-up at 50 Hz until the node answers WARMUP_MATCHED samples in a row.
        i, streak, t0 = 0, 0, time.perf_counter()
        limit = min(len(seq), int(WARMUP_RATE_HZ * args.warmup_timeout))
        while i < limit and streak < WARMUP_MATCHED:
            before = matcher.count
            publish(i)
            spin_until(time.perf_counter() + 1.0 / WARMUP_RATE_HZ)
            streak = streak + 1 if matcher.count > before or not matcher.matching else 0
            i += 1
        result['warmup'] = {'samples': i, 'seconds': time.perf_counter() - t0}
        if streak < WARMUP_MATCHED:
            result['error'] = f'node under test did not answer within {args.warmup_timeout} s'
            return write_result(args.out, result, 1)

        for rate, count in phases:
            start, stop = i, min(len(seq), i + count)
            received_before = matcher.count
            unmatched_before = matcher.unmatched
            period = 1.0 / rate
            t_start = time.perf_counter()
            for j in range(start, stop):
                spin_until(t_start + (j - start) * period)
                publish(j)
            t_end = time.perf_counter()
            # Drain: wait until every sample of the phase has its output, or --drain s pass.
            deadline = t_end + args.drain
            while time.perf_counter() < deadline and (
                    not matcher.matching
                    or np.isnan(matcher.received[start:stop]).any()):
                spin_until(time.perf_counter() + 0.01)
            latency = matcher.received[start:stop] - publish_times[start:stop]
            latency = latency[np.isfinite(latency)]
            sent = stop - start
            phase = PhaseResult(
                rate_hz=rate, achieved_hz=(sent - 1) / max(t_end - t_start, 1e-9),
                sent=sent, received=matcher.count - received_before,
                lost=(sent - int(latency.size)) if matcher.matching else 0,
                unmatched=matcher.unmatched - unmatched_before,
                latency_ms=latency_summary(latency),
                samples_ms=[round(v * 1e3, 4) for v in latency])
            result['phases'].append(asdict(phase))
            i = stop
            spin_until(time.perf_counter() + 0.2)
        return write_result(args.out, result, 0)
    finally:
        graph.close()


if __name__ == '__main__':
    sys.exit(main())
