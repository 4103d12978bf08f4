"""State topics in, coefficient samples out: the wiring the sampler and estimator nodes share.

Subscribes to ``imu``, ``odom``, ``controls``, ``air_velocity`` and ``thrust`` (best effort, see
:mod:`aero_sysid.nodes.qos`), feeds every message to one
:class:`~aero_sysid.sampling.CoefficientSampler` and hands the samples it completes to the node.
A backward clock jump (a looped bag with ``use_sim_time``) resets the sampler. Faults the sampler
counts become rate-limited warnings through :class:`~aero_sysid.health.Health`.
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

from aero_sysid.health import Health
from aero_sysid.nodes.qos import STATE_QOS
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
    (they survive :meth:`rebuild`); faults go to ``health``.
    """

    def __init__(self, node: Node, vehicle: Vehicle, config: SamplerConfig,
                 on_samples: Callable[[list[Sample]], None], health: Health) -> None:
        self._node = node
        self._on_samples = on_samples
        self._health = health
        self.traffic: Counter[str] = Counter()
        self.last_input: Optional[float] = None   # time.monotonic() of the last message
        self.sampler = CoefficientSampler(vehicle, config)
        self._seen: dict[str, int] = {}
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
        self._seen = {}
        self._node.get_logger().info('sampler parameters changed: sampler restarted')

    def input_age(self) -> Optional[float]:
        """Seconds since the last state message arrived (None before the first)."""
        return None if self.last_input is None else time.monotonic() - self.last_input

    def _on_message(self, kind: str, msg: Any) -> None:
        samples = self.sampler.add(kind, msg)
        self.last_input = time.monotonic()
        self._account()
        if samples:
            self._on_samples(samples)

    def _on_jump(self, jump: TimeJump) -> None:
        self.sampler.reset()
        self._account()
        self._node.get_logger().info(
            f'clock jumped by {jump.delta.nanoseconds * 1e-9:+.3f} s: sampler reset')

    def _account(self) -> None:
        """Move the sampler's counter increments into :attr:`traffic` or ``health``."""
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
