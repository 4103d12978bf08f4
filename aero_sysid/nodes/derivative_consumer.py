"""The wiring the nodes that fly on the live derivatives share (controller, lateral_controller).

Subscribes to ``derivatives``, ``derivatives_std`` and (unless ``use_estimate_status`` is false)
``estimate_status``, pairs each derivatives message with the status the estimator publishes
right after it (a derivatives message has no stamp), and hands them to the core controller's
``update_derivatives``; takes the altitude from ``odom`` for the air density and the state
topics through a :class:`~aero_sysid.nodes.state_input.StateInput`; publishes one JointState
command per state sample (never a non-finite one) and the controller's mode, gains and reason
on ``/diagnostics``. A subclass says which sampler inputs it needs, turns a sample into a
command (:meth:`DerivativeConsumerNode._on_samples`) and names its gains for the diagnostics.
"""

from collections import Counter
import math
from typing import Any, Callable, Mapping, Optional, Sequence

from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from aero_sysid.control.pitch_control import SCHEDULED
from aero_sysid.errors import InvalidMessage
from aero_sysid.health import Health, OK, Rates, Status, summarise, WARN
from aero_sysid.messages.arrays import decode, LabelledArray
from aero_sysid.nodes.diagnostics import DiagnosticsPublisher
from aero_sysid.nodes.parameters import NodeParameters
from aero_sysid.nodes.qos import OUTPUT_QOS, STATE_QOS
from aero_sysid.nodes.state_input import StateInput
from aero_sysid.parameters import (
    geometry_from,
    GEOMETRY_SPECS,
    ParameterSpec,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.sampler import SamplerConfig
from aero_sysid.sampling.samples import Sample
from aero_sysid.sampling.vehicle import Vehicle

STALE_AFTER_S = 1.0


class DerivativeConsumerNode(Node):
    """A node commanding surfaces from the live derivatives through a core ``controller``.

    ``config_from`` builds the controller's config from the parameters (its validation refuses
    bad values); ``make_controller(vehicle, config)`` the controller, which must offer
    ``update_derivatives``, ``reconfigure``, ``status`` and ``config``.
    """

    def __init__(self, name: str, specs: Sequence[ParameterSpec],
                 config_from: Callable[[Mapping[str, Any]], Any],
                 make_controller: Callable[[Vehicle, Any], Any], sampler_config: SamplerConfig,
                 command_topic: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self._config_from = config_from
        self._params = NodeParameters(self, VEHICLE_SPECS + GEOMETRY_SPECS + tuple(specs),
                                      checks=(vehicle_from, geometry_from, config_from),
                                      on_change=self._on_parameters)
        values = self._params.values()
        self._vehicle = vehicle_from(values)
        self._controller = make_controller(self._vehicle, config_from(values))
        self._use_status = bool(values['use_estimate_status'])
        self._health = Health()
        self._rates = Rates()
        self._counts: Counter[str] = Counter()
        self._latest: Optional[LabelledArray] = None   # the latest derivatives received
        self._latest_std: Optional[LabelledArray] = None   # and their standard deviations
        self._stamp: Optional[float] = None            # s, latest state sample
        self._altitude = 0.0                           # m, latest odometry
        self._pub = self.create_publisher(JointState, command_topic, OUTPUT_QOS)
        # Created before the status subscription: when both are ready, derivatives go first.
        self._derivatives_sub = self.create_subscription(
            Float64MultiArray, 'derivatives', self._on_derivatives, OUTPUT_QOS)
        self._std_sub = self.create_subscription(
            Float64MultiArray, 'derivatives_std', self._on_std, OUTPUT_QOS)
        if self._use_status:
            self._status_sub = self.create_subscription(
                DiagnosticStatus, 'estimate_status', self._on_status, OUTPUT_QOS)
        self._odom_sub = self.create_subscription(Odometry, 'odom', self._on_odom, STATE_QOS)
        self._input = StateInput(self, self._vehicle, sampler_config, self._on_samples,
                                 self._health, geometry=geometry_from(values))
        self._diagnostics = DiagnosticsPublisher(self, self._statuses)

    @property
    def controller(self) -> Any:
        """The core controller this node drives (its status, config and latest derivatives)."""
        return self._controller

    # --- derivatives -------------------------------------------------------------------------

    def _on_derivatives(self, msg: Float64MultiArray) -> None:
        self._counts['derivatives'] += 1
        try:
            self._latest = decode(msg)
        except InvalidMessage as exc:
            self._latest = None
            self._warn(f'bad_derivatives_{exc.reason}', f'derivatives: {exc.detail}')
            if not self._use_status:
                self._controller.update_derivatives(None, self._stamp or 0.0, False,
                                                    f'bad derivatives message ({exc})')
            return
        if not self._use_status:
            self._controller.update_derivatives(self._latest, self._stamp or 0.0, True,
                                                std=self._latest_std)

    def _on_std(self, msg: Float64MultiArray) -> None:
        try:
            self._latest_std = decode(msg)
        except InvalidMessage as exc:
            self._latest_std = None
            self._warn(f'bad_derivatives_std_{exc.reason}', f'derivatives_std: {exc.detail}')

    def _on_status(self, msg: DiagnosticStatus) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        try:
            stamp = float(values['stamp'])
        except (KeyError, ValueError):
            self._warn('bad_status', f'estimate_status without a stamp: {values}')
            return
        valid = values.get('valid') == 'true' and msg.level == DiagnosticStatus.OK
        reason = msg.message if not valid else ''
        if self._latest is None and valid:
            valid, reason = False, 'no derivatives received for this estimate'
        self._controller.update_derivatives(self._latest, stamp, valid, reason,
                                            std=self._latest_std)

    # --- state, commands ---------------------------------------------------------------------

    def _on_odom(self, msg: Odometry) -> None:
        self._altitude = float(msg.pose.pose.position.z)

    def _density(self) -> float:
        """Air density at the latest odometry altitude, kg/m³."""
        return float(self._vehicle.density(self._altitude))

    def _on_samples(self, samples: list[Sample]) -> None:
        raise NotImplementedError

    def _publish_command(self, stamp: float, names: Sequence[str],
                         positions: Sequence[float]) -> None:
        """Publish one command stamped with the state sample's ``stamp`` (never a NaN)."""
        self._stamp = stamp
        if not all(math.isfinite(v) for v in positions):
            self._warn('non_finite_command', f'at {stamp:.3f} s: not published')
            return
        msg = JointState(name=list(names), position=[float(v) for v in positions])
        msg.header.stamp = Time(nanoseconds=int(round(stamp * 1e9))).to_msg()
        self._pub.publish(msg)
        self._counts['commands'] += 1
        self._counts[f'mode_{self._controller.status.mode}'] += 1

    # --- parameters, health ------------------------------------------------------------------

    def _on_parameters(self, names: set[str]) -> None:
        self._controller.reconfigure(self._config_from(self._params.values()))
        self.get_logger().info(f'{self.get_name()} parameters changed: '
                               f'{", ".join(sorted(names))}')

    def _warn(self, reason: str, detail: str) -> None:
        warning = self._health.count(reason, detail)
        if warning:
            self.get_logger().warning(warning)

    def _gain_values(self, status: Any) -> dict[str, str]:
        """The diagnostics' gains in use and scheduled, by name (the subclass's gains)."""
        raise NotImplementedError

    def _target_text(self, config: Any) -> str:
        """The design target in words, for the diagnostics."""
        raise NotImplementedError

    def _statuses(self) -> list[Status]:
        statuses = summarise(
            self.get_name(), counters=self._health.counts,
            new_faults=self._health.new_since_last_report(),
            rates=self._rates.update({**self._input.traffic, **self._counts}),
            input_age_s=self._input.input_age(), stale_after_s=STALE_AFTER_S)
        s = self._controller.status
        values = {
            'mode': s.mode, 'reason': s.reason or '-', **self._gain_values(s),
            'blend': f'{s.blend:.3f}', 'saturated': str(s.saturated).lower(),
            'derivative age (s)': '-' if s.derivative_age is None else f'{s.derivative_age:.3f}',
            'target': self._target_text(self._controller.config),
        }
        level = OK if s.mode == SCHEDULED and not s.saturated else WARN
        message = s.mode + (f': {s.reason}' if s.reason else '') + (
            ' (gain limit reached)' if s.saturated else '')
        return statuses + self._input.statuses(self.get_name()) + [
            Status(f'{self.get_name()}: control', level, message, values)]
