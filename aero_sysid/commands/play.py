"""``aero-sysid play BAG``: publish a bag's messages on their topics with the original timing.

Like ``ros2 bag play`` for machines without the ros2 CLI. Messages are published in log-time
order at ``log_time / rate`` after the start; ``--clock`` also publishes ``/clock``
(rosgraph_msgs/Clock) with the bag time, so nodes started with ``use_sim_time`` follow the bag.
With ``--loop`` the bag restarts from its beginning, so the bag time (and ``/clock``) jumps back.
Each bag topic is published under the name a node with ``--namespace``/``--remap`` would give it
(:mod:`~aero_sysid.messages.topics`: a relative bag topic goes into the namespace). The stored
CDR bytes are published as they are, never decoded. A topic whose type is not installed here
is skipped with one warning, as ``ros2 bag play`` does; playing nothing is an error.
"""

import argparse
from dataclasses import dataclass
from pathlib import Path
import sys
import time
from typing import Callable, Iterable, Mapping, Optional, Sequence

import rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock

from aero_sysid.errors import BagError, ConfigError
from aero_sysid.messages.bagio import open_bag, read_messages
from aero_sysid.messages.topics import add_topic_arguments, qualified, topic_names, TopicNames
from aero_sysid.nodes.interrupt import StopRequest
from aero_sysid.nodes.message_types import message_class, MessageTypeError

CLOCK_TOPIC = '/clock'
SLEEP_CHUNK_S = 0.05
PLAY_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``aero-sysid play``."""
    parser.add_argument('bag', type=Path, help='rosbag2 directory (sqlite3 or mcap)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default 1.0: real time)')
    parser.add_argument('--loop', action='store_true', help='restart at the end of the bag')
    parser.add_argument('--clock', nargs='?', type=float, const=100.0, default=None,
                        metavar='HZ', help='publish /clock with the bag time at HZ '
                        '(default 100) and with every message')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='play only these topics (default: all)')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wait S seconds after creating the publishers before playing')
    parser.add_argument('--wait-for-subscribers', action='store_true',
                        help='before playing, wait until every played topic has a subscriber')
    add_topic_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Play the bag; returns 0 at its end or on Ctrl-C."""
    if not args.rate > 0.0:
        raise ConfigError(f'--rate must be positive, got {args.rate}')
    if args.clock is not None and not args.clock > 0.0:
        raise ConfigError(f'--clock must be a positive rate in Hz, got {args.clock}')
    if args.delay < 0.0:
        raise ConfigError(f'--delay must be >= 0, got {args.delay}')
    with open_bag(args.bag) as reader:
        available = {c.topic: c.msgtype for c in reader.connections}
        counts = {c.topic: c.msgcount for c in reader.connections}
    plan = play_plan(args.bag, available, args.topics, topic_names(args))
    total = sum(counts[t] for t in plan.publish)   # metadata.yaml's, per pass
    if plan.skipped:
        print(f'aero-sysid play: warning: skipping {len(plan.skipped)} topic(s) whose type is not '
              f'installed: {", ".join(f"{t} ({ty})" for t, ty in plan.skipped.items())}',
              file=sys.stderr)

    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('aero_sysid_play')
    try:
        with StopRequest() as stop:
            player = _Player(node, plan.publish, args.rate, args.clock, stop)
            player.wait(args.delay, args.wait_for_subscribers)
            while not stop.requested:
                player.play_once(read_messages(args.bag, topics=list(plan.publish),
                                               serialised=True))
                if not args.loop:
                    break
        node.get_logger().info(f'played {player.published} of {total} messages')
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if not player.published and not stop.requested:
        raise BagError(f'{args.bag}: played no message ({total} in the played topics)')
    return 0


@dataclass(frozen=True)
class PlayPlan:
    """What ``play`` publishes: bag topic → (published name, message class); skipped topics."""

    publish: dict[str, tuple[str, type]]
    skipped: dict[str, str]   # bag topic -> type name, not installed


def play_plan(bag: 'str | Path', available: Mapping[str, str],
              selected: Optional[Sequence[str]], names: TopicNames,
              load: Callable[[str], type] = message_class) -> PlayPlan:
    """Choose the topics to publish from the bag's topic → type map (no ROS graph needed).

    ``selected``: the ``--topics`` names (bag topics; ``imu`` and ``/imu`` are the same), None
    for all. Each is published under ``names.resolve(topic)``; a topic whose type ``load``
    cannot import is skipped.

    Raises:
        ConfigError: a selected topic is not in the bag (the line names the bag's topics).
        BagError: no topic is left to publish.
    """
    wanted = {qualified(t) for t in selected} if selected else None
    topics = {t: ty for t, ty in available.items() if wanted is None or qualified(t) in wanted}
    if wanted is not None:
        missing = sorted(wanted - {qualified(t) for t in topics})
        if missing:
            raise ConfigError(f'{bag}: topic(s) not in the bag: {", ".join(missing)} '
                              f'(the bag has: {", ".join(sorted(available)) or "no topics"})')
    publish: dict[str, tuple[str, type]] = {}
    skipped: dict[str, str] = {}
    for topic, type_name in topics.items():
        try:
            publish[topic] = (names.resolve(topic), load(type_name))
        except MessageTypeError:
            skipped[topic] = type_name
    if not topics:
        raise BagError(f'{bag}: no topic to play (the bag has none)')
    if not publish:
        raise BagError(f'{bag}: no topic to play: the types of {", ".join(sorted(skipped))} '
                       f'are not installed')
    return PlayPlan(publish, skipped)


class _Player:
    """Publishers for the bag's topics and the real-time pacing of one pass."""

    def __init__(self, node: Node, publish: Mapping[str, tuple[str, type]], rate: float,
                 clock_hz: Optional[float], stop: StopRequest) -> None:
        self._rate = rate
        self._stop = stop
        self._pubs = {t: node.create_publisher(cls, name, PLAY_QOS)
                      for t, (name, cls) in publish.items()}
        self._clock_period = None if clock_hz is None else 1.0 / clock_hz
        self._clock_pub = (None if clock_hz is None
                           else node.create_publisher(Clock, CLOCK_TOPIC, 10))
        self._start_wall = 0.0   # monotonic s at the first message of the pass
        self._start_bag = 0      # log time ns of that message
        self.published = 0

    def wait(self, delay_s: float, for_subscribers: bool) -> None:
        """Give subscribers time to discover the publishers before the first message."""
        if for_subscribers:
            while not self._stop.requested and any(
                    p.get_subscription_count() == 0 for p in self._pubs.values()):
                time.sleep(SLEEP_CHUNK_S)
        self._sleep_until(time.monotonic() + delay_s, None)

    def play_once(self, messages: Iterable[tuple[str, int, bytes]]) -> None:
        """Publish one pass over ``(topic, log_time_ns, CDR bytes)`` at the bag's pace."""
        first = True
        for topic, t_ns, data in messages:
            if self._stop.requested:
                return
            if first:
                self._start_wall, self._start_bag, first = time.monotonic(), t_ns, False
            due = self._start_wall + (t_ns - self._start_bag) / self._rate * 1e-9
            self._sleep_until(due, t_ns)
            self._publish_clock(t_ns)
            self._pubs[topic].publish(bytes(data))
            self.published += 1

    def _sleep_until(self, due: float, next_ns: Optional[int]) -> None:
        """Sleep to monotonic time ``due`` in short steps, so a stop request is seen soon.

        Ticks /clock meanwhile, never past ``next_ns`` (not at all when it is None).
        """
        while (now := time.monotonic()) < due and not self._stop.requested:
            step = min(due - now, SLEEP_CHUNK_S)
            if self._clock_period is not None and next_ns is not None:
                elapsed_ns = int((now - self._start_wall) * self._rate * 1e9)
                self._publish_clock(min(self._start_bag + elapsed_ns, next_ns))
                step = min(step, self._clock_period)
            time.sleep(step)

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
        self._clock_pub.publish(msg)
