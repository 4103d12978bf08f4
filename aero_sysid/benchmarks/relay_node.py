"""The DDS baseline: a bare relay that subscribes to the state topics and republishes.

Same subscriptions (``imu``, ``odom``, ``controls``, state QoS, taken as CDR bytes whose fields
are read as the estimator's sampler reads them), the same output (a ``derivatives``
Float64MultiArray of the same labels and size, output QoS, written as CDR bytes the same way) and
the same executor (:func:`aero_sysid.nodes.startup.run_node` with ``low_latency``), but no
computation: once all three messages of a stamp have arrived it publishes an array whose first
element is that stamp (s) and the rest zeros. The estimator's latency minus this one is the
estimator's own cost.

Run as ``python -m aero_sysid.benchmarks.relay_node --ros-args -p rows:=CL,CD,Cm -p cols:=...``.
rclpy is imported inside :func:`main` so the module can be imported without ROS.
"""

from functools import partial
import sys
from typing import Optional

import numpy as np

from aero_sysid.messages.arrays import LabelledArray

STATE_KINDS = ('imu', 'odom', 'controls')
MAX_OPEN_STAMPS = 1000  # stamps waiting for their other messages before the oldest is dropped


class StampCounter:
    """Counts the state messages seen per stamp; says when a stamp has all of its kinds."""

    def __init__(self, kinds: int = len(STATE_KINDS)) -> None:
        self._kinds = kinds
        self._seen: dict[int, int] = {}

    def complete(self, stamp_ns: int) -> bool:
        """Count one message stamped ``stamp_ns``; True when it was the last kind missing."""
        count = self._seen.get(stamp_ns, 0) + 1
        if count >= self._kinds:
            self._seen.pop(stamp_ns, None)
            return True
        self._seen[stamp_ns] = count
        if len(self._seen) > MAX_OPEN_STAMPS:
            del self._seen[next(iter(self._seen))]
        return False


def relay_array(stamp_ns: int, rows: tuple[str, ...], cols: tuple[str, ...]) -> LabelledArray:
    """The relay's output for one stamp: zeros (rows, cols) with element [0, 0] = stamp in s."""
    values = np.zeros((len(rows), len(cols)))
    values[0, 0] = stamp_ns * 1e-9
    return LabelledArray(values, rows, cols)


def main(args: Optional[list[str]] = None) -> int:
    """Run the relay until shutdown."""
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Float64MultiArray

    from aero_sysid.messages.bagio import array_serialiser
    from aero_sysid.messages.cdr import read_fields
    from aero_sysid.messages.records import MESSAGE_TYPES
    from aero_sysid.nodes.qos import OUTPUT_QOS, STATE_QOS
    from aero_sysid.nodes.startup import run_node
    from aero_sysid.nodes.state_input import STATE_TYPES

    def make_node() -> Node:
        node = rclpy.create_node('relay')
        rows = tuple(node.declare_parameter('rows', 'CL,CD,Cm').value.split(','))
        cols = tuple(node.declare_parameter(
            'cols', 'alpha,q_hat,airspeed,elevator,throttle').value.split(','))
        serialiser = array_serialiser(rows, cols)
        publisher = node.create_publisher(Float64MultiArray, 'derivatives', OUTPUT_QOS)
        counter = StampCounter()

        def on_message(kind: str, data: bytes) -> None:
            sec, nanosec, _ = read_fields(MESSAGE_TYPES[kind], data)
            stamp = sec * 1_000_000_000 + nanosec
            if counter.complete(stamp):
                publisher.publish(serialiser(relay_array(stamp, rows, cols).values))

        for kind in STATE_KINDS:
            node.create_subscription(STATE_TYPES[kind], kind, partial(on_message, kind),
                                     STATE_QOS, raw=True)
        return node

    return run_node(make_node, 'relay', args, low_latency=True)


if __name__ == '__main__':
    sys.exit(main())
