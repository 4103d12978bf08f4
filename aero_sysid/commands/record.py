"""``aero-sysid record TOPIC... --out BAG``: write live topics to a rosbag2.

Like ``ros2 bag record`` for machines without the ros2 CLI. Each topic's type is discovered from
the graph (a topic that appears later is picked up when it does); messages are received as raw
CDR bytes and written with :class:`aero_sysid.messages.bagio.BagWriter`, with the log time = the
recorder's clock at reception (sim time with ``--use-sim-time``). The bag appears only when the
recording ends (``--duration`` elapsed or Ctrl-C); it is finalised on Ctrl-C.
"""

import argparse
from pathlib import Path
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from aero_sysid.errors import ConfigError
from aero_sysid.health import Health
from aero_sysid.messages.bagio import BagWriter, STORAGES, TYPESTORE
from aero_sysid.nodes.interrupt import StopRequest
from aero_sysid.nodes.message_types import message_class, MessageTypeError

DISCOVERY_PERIOD_S = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid record``."""
    parser.add_argument('topics', nargs='+', metavar='TOPIC', help='topics to record')
    parser.add_argument('--out', '-o', type=Path, required=True, help='output bag directory')
    parser.add_argument('--storage', choices=sorted(STORAGES), default='mcap',
                        help='storage plugin (default mcap)')
    parser.add_argument('--duration', type=float, default=None, metavar='S',
                        help='stop after S seconds (default: until Ctrl-C)')
    parser.add_argument('--overwrite', action='store_true', help='replace an existing bag')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='stamp messages with /clock time instead of the system clock')


def run(args: argparse.Namespace) -> int:
    """Record until the duration elapses or Ctrl-C; returns 0 with the bag finalised."""
    if args.duration is not None and not args.duration > 0.0:
        raise ConfigError(f'--duration must be positive, got {args.duration}')
    topics = sorted({'/' + t.lstrip('/') for t in args.topics})
    ros_args = ['--ros-args', '-p', 'use_sim_time:=true'] if args.use_sim_time else None
    rclpy.init(args=ros_args, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('aero_sysid_record')
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        with StopRequest() as stop, BagWriter(args.out, args.storage,
                                              overwrite=args.overwrite) as writer:
            recorder = _Recorder(node, topics, writer)
            end = None if args.duration is None else time.monotonic() + args.duration
            next_discovery = 0.0
            while not stop.requested and (end is None or time.monotonic() < end):
                if time.monotonic() >= next_discovery:
                    recorder.discover()
                    next_discovery = time.monotonic() + DISCOVERY_PERIOD_S
                executor.spin_once(timeout_sec=0.05)
        counts = ', '.join(f'{t}: {n}' for t, n in sorted(recorder.received.items()))
        node.get_logger().info(f'wrote {args.out} ({counts})')
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


class _Recorder:
    """Subscribes to each wanted topic once its type is known and writes what arrives."""

    def __init__(self, node: Node, topics: list[str], writer: BagWriter) -> None:
        self._node = node
        self._pending = list(topics)
        self._writer = writer
        self._subs: list = []
        self._health = Health()
        self.received: dict[str, int] = {t: 0 for t in topics}

    def discover(self) -> None:
        """Subscribe to every pending topic that now has a publisher with a known type."""
        if not self._pending:
            return
        graph = dict(self._node.get_topic_names_and_types())
        for topic in list(self._pending):
            types = graph.get(topic)
            if not types:
                continue
            self._pending.remove(topic)
            if len(types) > 1:
                self._node.get_logger().error(
                    f'{topic}: several types ({", ".join(types)}); not recorded')
                continue
            try:
                if types[0] not in TYPESTORE.types:
                    raise MessageTypeError(f'{types[0]} is not in the rosbags typestore')
                cls = message_class(types[0])
            except MessageTypeError as exc:
                self._node.get_logger().error(f'{topic}: {exc}; not recorded')
                continue
            self._subs.append(self._node.create_subscription(
                cls, topic, self._callback(topic, types[0]), self._qos(topic), raw=True))
            self._node.get_logger().info(f'recording {topic} ({types[0]})')

    def _qos(self, topic: str) -> QoSProfile:
        """Reliable unless a publisher is best effort; latched if every publisher is."""
        offered = [i.qos_profile for i in self._node.get_publishers_info_by_topic(topic)]
        qos = QoSProfile(depth=1000)
        if any(q.reliability == ReliabilityPolicy.BEST_EFFORT for q in offered):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        if offered and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
        return qos

    def _callback(self, topic: str, msgtype: str):  # noqa: ANN202 - a subscription callback
        def write(raw: bytes) -> None:
            stamp = self._node.get_clock().now().nanoseconds
            try:
                msg = TYPESTORE.deserialize_cdr(raw, msgtype)
            except Exception as exc:  # noqa: BLE001 - any decoding fault skips one message
                warning = self._health.count('undecodable', f'{topic}: {exc}')
                if warning:
                    self._node.get_logger().warning(warning)
                return
            self._writer.write(topic, stamp, msg)
            self.received[topic] += 1
        return write
