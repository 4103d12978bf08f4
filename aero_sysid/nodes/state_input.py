"""State topics in, coefficient samples out: the wiring the sampler and estimator nodes share.

Subscribes to ``imu``, ``odom``, ``controls``, ``air_velocity``, ``thrust`` and the measured
``mass``, ``static_temperature`` and ``static_pressure`` (best effort, see
:mod:`aero_sysid.nodes.qos`), feeds every message to one
:class:`~aero_sysid.sampling.sampler.CoefficientSampler` and hands the samples it completes to the
node. Messages are taken as their CDR bytes (``raw=True``) and the sampler reads only the fields it
needs from them, several times cheaper than rclpy building the whole message (an Odometry is two
36-element covariances and a dozen nested objects). Every Jazzy RMW sends plain CDR; a payload that
is not (or is cut short) is rejected by the sampler as 'malformed', like any bad message. A
backward clock jump (a looped bag with ``use_sim_time``) resets the sampler. Faults the sampler
counts become rate-limited warnings through :class:`~aero_sysid.health.Health`; stamp rejections
per topic and each topic's stamp delay feed a :class:`~aero_sysid.health.StampMonitor`, and the
arrival of usable messages a :class:`~aero_sysid.health.SourceWatch` (which topics went silent).
"""

from collections import Counter, deque
from functools import partial
import time
from typing import Callable, Optional

from geometry_msgs.msg import Vector3Stamped, WrenchStamped
from nav_msgs.msg import Odometry
from rclpy.clock import JumpThreshold, ROSClock, TimeJump
from rclpy.duration import Duration
from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu, JointState, Temperature
from std_msgs.msg import Float64

from aero_sysid.health import Health, SourceWatch, STAMP_REASONS, StampMonitor, Status
from aero_sysid.messages.records import NS_PER_S
from aero_sysid.nodes.qos import STATE_QOS
from aero_sysid.sampling.sampler import CoefficientSampler, SamplerConfig
from aero_sysid.sampling.samples import Sample
from aero_sysid.sampling.vehicle import SensorGeometry, Vehicle

STATE_TYPES = {'imu': Imu, 'odom': Odometry, 'controls': JointState,
               'air_velocity': Vector3Stamped, 'thrust': WrenchStamped, 'mass': Float64,
               'static_temperature': Temperature, 'static_pressure': FluidPressure}
# Sampler counters that count normal traffic rather than faults.
_TRAFFIC_PREFIXES = ('accepted_', 'ignored_')
_TRAFFIC_KEYS = ('samples', 'resets')
_ACCEPTED = {kind: f'accepted_{kind}' for kind in STATE_TYPES}
# Overload protection (see StateInput._on_message): messages queued at most, the largest share
# of the time spent processing them once behind, and the processing burst allowed before that.
BACKLOG = STATE_QOS.depth * len(STATE_TYPES)
BUSY_FRACTION = 0.5
BURST_S = 0.05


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
                 stale_timeout_s: float = 1.0,
                 geometry: SensorGeometry = SensorGeometry()) -> None:
        self._node = node
        self._on_samples = on_samples
        self._health = health
        self.traffic: Counter[str] = Counter()
        self.stamps = StampMonitor()
        self.sources = SourceWatch(stale_timeout_s)
        self.last_input: Optional[float] = None   # time.monotonic() of the last message
        self._geometry = geometry
        self.sampler = CoefficientSampler(vehicle, config, geometry)
        self._seen: dict[str, int] = {}
        self._seen_rejections: dict[tuple[str, str], int] = {}
        self._clock = node.get_clock()
        # Receive time for the stamp delay: the system clock unless sim time drives the node's
        # clock (reading it through rclpy costs ~3 µs a message); kept current on clock change.
        self._sim_time = self._uses_sim_time()
        # Messages taken but not processed yet (only while the node is behind), and the
        # processing time (s) the node may still spend before it must let the executor catch up.
        self._backlog: deque[tuple[str, bytes]] = deque()
        self._credit_s = BURST_S
        self._credit_at = time.perf_counter()
        self._backlog_timer = node.create_timer(BURST_S, self._process_backlog)
        self._backlog_timer.cancel()
        self._timer_armed = False
        self._subs = {kind: node.create_subscription(cls, kind, partial(self._on_message, kind),
                                                     STATE_QOS, raw=True)
                      for kind, cls in STATE_TYPES.items()}
        self._jump = self._clock.create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1),
                          on_clock_change=True),
            post_callback=self._on_jump)

    def rebuild(self, vehicle: Vehicle, config: SamplerConfig) -> None:
        """Replace the sampler (new parameters); what the old one held is dropped."""
        self._account()
        self.sampler = CoefficientSampler(vehicle, config, self._geometry)
        self._seen, self._seen_rejections = {}, {}
        self._node.get_logger().info('sampler parameters changed: sampler restarted')

    def input_age(self) -> Optional[float]:
        """Seconds since the last state message arrived (None before the first)."""
        return None if self.last_input is None else time.monotonic() - self.last_input

    def statuses(self, name: str) -> list[Status]:
        """The ``stamps`` and ``sources`` diagnostic statuses of node ``name``."""
        return [self.stamps.status(name), self.sources.status(name)]

    def _on_message(self, kind: str, data: bytes) -> None:
        """Subscription callback: queue this message and those of ``kind`` waiting; process.

        rclpy's EventsExecutor queues one event per arriving message, in C++ and without bound,
        and each event takes at most one message: while the node is slower than its input the
        queue grows forever (about 100 bytes a message). So the callback takes every message
        waiting (their events then find nothing and cost microseconds) into a backlog of at most
        :data:`BACKLOG` messages (the oldest dropped and counted 'input_overflow'), and spends at
        most :data:`BUSY_FRACTION` of the time processing it (a burst of :data:`BURST_S` first,
        so a node that keeps up never waits): the rest of the time empties the executor's queue.
        What the credit leaves is processed by later messages or, if none comes, a timer.
        """
        backlog = self._backlog
        backlog.append((kind, data))
        sub = self._subs[kind]
        try:
            for _ in range(STATE_QOS.depth):
                with sub.handle:
                    taken = sub.handle.take_message(sub.msg_type, True)
                if taken is None:
                    break
                backlog.append((kind, taken[0]))
        except InvalidHandle:       # destroyed meanwhile (the node is shutting down)
            return
        dropped = len(backlog) - BACKLOG
        if dropped > 0:
            for _ in range(dropped):
                backlog.popleft()
            warning = self._health.count('input_overflow', 'the node is behind its input; '
                                         f'the oldest {dropped} queued messages dropped',
                                         n=dropped)
            if warning:
                self._node.get_logger().warning(warning)
        self._process_backlog()

    def _process_backlog(self) -> None:
        """Process queued messages while the time credit lasts; the timer takes the rest."""
        backlog = self._backlog
        now = time.perf_counter()
        credit = min(BURST_S, self._credit_s + (now - self._credit_at) * BUSY_FRACTION)
        while backlog and credit > 0.0:
            self._add(*backlog.popleft())
            end = time.perf_counter()
            credit -= end - now
            now = end
        self._credit_s, self._credit_at = credit, now
        if bool(backlog) != self._timer_armed:   # armed only while messages wait: none may come
            self._timer_armed = bool(backlog)        # to process the rest
            if backlog:
                self._backlog_timer.reset()
            else:
                self._backlog_timer.cancel()

    def _add(self, kind: str, data: bytes) -> None:
        sampler = self.sampler
        counters = sampler.counters
        accepted = counters.get(_ACCEPTED[kind], 0)
        samples = sampler.add_serialised(kind, data)
        now_ns = self._clock.now().nanoseconds if self._sim_time else time.time_ns()
        self.last_input = time.monotonic()
        if samples:           # the estimates first: the bookkeeping below is off their latency
            self._on_samples(samples)
        if counters.get(_ACCEPTED[kind], 0) > accepted:
            stamp = sampler.last_stamp_ns(kind)
            if stamp is not None:
                self.sources.seen(kind)
                self.stamps.observe(kind, (now_ns - stamp) / NS_PER_S)
        self._account()

    def _on_jump(self, jump: TimeJump) -> None:
        self._sim_time = self._uses_sim_time()
        self.sampler.reset()
        self._account()
        self._node.get_logger().info(
            f'clock jumped by {jump.delta.nanoseconds * 1e-9:+.3f} s: sampler reset')

    def _uses_sim_time(self) -> bool:
        return isinstance(self._clock, ROSClock) and self._clock.ros_time_is_active

    def _account(self) -> None:
        """Move the sampler's counter increments into :attr:`traffic`, ``health``, ``stamps``."""
        for topic_reason, total in self.sampler.rejections.items():
            new = total - self._seen_rejections.get(topic_reason, 0)
            if new > 0:
                self._seen_rejections[topic_reason] = total
                if topic_reason[1] in STAMP_REASONS:
                    self.stamps.reject(*topic_reason, n=new)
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
