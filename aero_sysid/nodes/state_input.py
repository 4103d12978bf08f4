"""State topics in, coefficient samples out: the wiring the sampler and estimator nodes share.

Subscribes to ``imu``, ``odom``, ``controls``, ``air_velocity`` and ``thrust`` (best effort, see
:mod:`aero_sysid.nodes.qos`), feeds every message to one
:class:`~aero_sysid.sampling.CoefficientSampler` and hands the samples it completes to the node.
A backward clock jump (a looped bag with ``use_sim_time``) resets the sampler. Faults the sampler
counts become rate-limited warnings through :class:`~aero_sysid.health.Health`; stamp rejections
per topic and each topic's stamp delay feed a :class:`~aero_sysid.health.StampMonitor`, and the
arrival of usable messages a :class:`~aero_sysid.health.SourceWatch` (which topics went silent).
"""

from collections import Counter
from functools import partial
import time
from typing import Any, Callable, Optional

from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from aero_sysid.health import Health, SourceWatch, STAMP_REASONS, StampMonitor, Status
from aero_sysid.nodes.qos import STATE_QOS
from aero_sysid.records import NS_PER_S
from aero_sysid.sampling import CoefficientSampler, Sample, SamplerConfig
from aero_sysid.vehicle import Vehicle

STATE_TYPES = {'imu': Imu, 'odom': Odometry, 'controls': JointState,
               'air_velocity': Vector3Stamped, 'thrust': WrenchStamped}
# Sampler counters that count normal traffic rather than faults.
_TRAFFIC_PREFIXES = ('accepted_', 'ignored_')
_TRAFFIC_KEYS = ('samples', 'resets')


class StateInput:
    """The state subscriptions of ``node`` and the sampler behind them.

    ``on_samples`` receives each non-empty list of completed samples, in stamp order, inside the
    subscription callback. :attr:`traffic` totals accepted/ignored messages, samples and resets
    (they survive :meth:`rebuild`); faults go to ``health``, stamp faults also to
    :attr:`stamps`; :attr:`sources` marks a topic stale ``stale_timeout_s`` after its last
    accepted message.
    """

    def __init__(self, node: Node, vehicle: Vehicle, config: SamplerConfig,
                 on_samples: Callable[[list[Sample]], None], health: Health,
                 stale_timeout_s: float = 1.0) -> None:
        self._node = node
        self._on_samples = on_samples
        self._health = health
        self.traffic: Counter[str] = Counter()
        self.stamps = StampMonitor()
        self.sources = SourceWatch(stale_timeout_s)
        self.last_input: Optional[float] = None   # time.monotonic() of the last message
        self.sampler = CoefficientSampler(vehicle, config)
        self._seen: dict[str, int] = {}
        self._seen_rejections: dict[tuple[str, str], int] = {}
        self._subs = [node.create_subscription(cls, kind, partial(self._on_message, kind),
                                               STATE_QOS)
                      for kind, cls in STATE_TYPES.items()]
        self._jump = node.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=True),
            post_callback=self._on_jump)

    def rebuild(self, vehicle: Vehicle, config: SamplerConfig) -> None:
        """Replace the sampler (new parameters); what the old one held is dropped."""
        self._account()
        self.sampler = CoefficientSampler(vehicle, config)
        self._seen, self._seen_rejections = {}, {}
        self._node.get_logger().info('sampler parameters changed: sampler restarted')

    def input_age(self) -> Optional[float]:
        """Seconds since the last state message arrived (None before the first)."""
        return None if self.last_input is None else time.monotonic() - self.last_input

    def statuses(self, name: str) -> list[Status]:
        """The ``stamps`` and ``sources`` diagnostic statuses of node ``name``."""
        return [self.stamps.status(name), self.sources.status(name)]

    def _on_message(self, kind: str, msg: Any) -> None:
        accepted = self.sampler.counters.get(f'accepted_{kind}', 0)
        samples = self.sampler.add(kind, msg)
        self.last_input = time.monotonic()
        stamp = self.sampler.last_stamp_ns(kind)
        if self.sampler.counters.get(f'accepted_{kind}', 0) > accepted and stamp is not None:
            self.sources.seen(kind)
            now = self._node.get_clock().now().nanoseconds
            self.stamps.observe(kind, (now - stamp) / NS_PER_S)
        self._account()
        if samples:
            self._on_samples(samples)

    def _on_jump(self, jump: TimeJump) -> None:
        self.sampler.reset()
        self._account()
        self._node.get_logger().info(
            f'clock jumped by {jump.delta.nanoseconds * 1e-9:+.3f} s: sampler reset')

    def _account(self) -> None:
        """Move the sampler's counter increments into :attr:`traffic`, ``health``, ``stamps``."""
        for key, total in self.sampler.rejections.items():
            new = total - self._seen_rejections.get(key, 0)
            if new > 0:
                self._seen_rejections[key] = total
                if key[1] in STAMP_REASONS:
                    self.stamps.reject(*key, n=new)
        for key, total in self.sampler.counters.items():
            new = total - self._seen.get(key, 0)
            if new <= 0:
                continue
            self._seen[key] = total
            if key.startswith(_TRAFFIC_PREFIXES) or key in _TRAFFIC_KEYS:
                self.traffic[key] += new
                continue
            warning = self._health.count(key, self.sampler.last_detail.get(key, ''), n=new)
            if warning:
                self._node.get_logger().warning(warning)
