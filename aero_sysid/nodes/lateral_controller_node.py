"""The ``lateral_controller`` node: a roll-rate augmentation and yaw damper from ``derivatives``.

The lateral counterpart of :mod:`~aero_sysid.nodes.controller_node`, with the same inputs:
``derivatives`` (std_msgs/Float64MultiArray, rows coefficients CY, Cl, Cn, columns inputs such as
beta, p_hat, r_hat, aileron, rudder), ``derivatives_std`` (their standard deviations), unless
``use_estimate_status`` is false the estimator's ``estimate_status`` (which stamps and flags the
latest derivatives; a WARN status counts as not valid), ``odom`` for the altitude (density) and
the state topics, sampled onto the IMU stamps for α, p̂, r̂ and airspeed.

Output, one per state sample: ``lateral_command`` (sensor_msgs/JointState, ``header.stamp`` =
the state sample's stamp, ``name`` = ['aileron', 'rudder'], ``position`` = the increments, rad,
+aileron rolls left, +rudder yaws nose left) for the flight stack to add to the pilot's
commands. Gains, mode (scheduled / blending / fallback) and the reason for a fallback go to
``/diagnostics``. The design and the fallback are :class:`~aero_sysid.control.lateral_control.
LateralController`'s; derivatives and statuses are paired as in the pitch controller node.
"""

from collections import Counter
import math
from typing import Any, Mapping, Optional

from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from aero_sysid.control.lateral_control import (
    LateralControlConfig,
    LateralController,
    LateralGains,
)
from aero_sysid.control.pitch_control import Actuator, SCHEDULED
from aero_sysid.errors import InvalidMessage
from aero_sysid.health import Health, OK, Rates, Status, summarise, WARN
from aero_sysid.messages.arrays import decode, LabelledArray
from aero_sysid.nodes.diagnostics import DiagnosticsPublisher
from aero_sysid.nodes.parameters import NodeParameters
from aero_sysid.nodes.qos import OUTPUT_QOS, STATE_QOS
from aero_sysid.nodes.startup import run_node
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

STALE_AFTER_S = 1.0
SURFACES = ('aileron', 'rudder')
# What the controller reads from each state sample; no differentiation, so no delay.
SAMPLER_CONFIG = SamplerConfig(inputs=('alpha', 'p_hat', 'r_hat', 'airspeed'),
                               with_coefficients=False)
_DEFAULT = LateralControlConfig()
LATERAL_SPECS = (
    ParameterSpec('roll_time_constant', _DEFAULT.roll_time_constant,
                  'closed-loop roll-mode time constant, s', minimum=0.01, maximum=10.0),
    ParameterSpec('dutch_roll_damping', _DEFAULT.dutch_roll_damping,
                  'closed-loop Dutch-roll damping ratio', minimum=0.05, maximum=0.99),
    ParameterSpec('actuator.natural_frequency', _DEFAULT.actuator.natural_frequency,
                  'aileron and rudder servo natural frequency the design models, rad/s; '
                  '0 = ideal', minimum=0.0, maximum=1000.0),
    ParameterSpec('actuator.damping', _DEFAULT.actuator.damping,
                  'aileron and rudder servo damping ratio', minimum=0.0, maximum=5.0),
    ParameterSpec('actuator.delay', _DEFAULT.actuator.delay,
                  'loop delay the design models (computation, transport, half the command '
                  'period), s', minimum=0.0, maximum=1.0),
    ParameterSpec('gain_limit.k_p', _DEFAULT.gain_limit.k_p,
                  '|K_p| bound, rad aileron per rad/s roll rate', minimum=0.0),
    ParameterSpec('gain_limit.k_r', _DEFAULT.gain_limit.k_r,
                  '|K_r| bound, rad rudder per rad/s yaw rate', minimum=0.0),
    ParameterSpec('gain_rate_limit.k_p', _DEFAULT.gain_rate_limit.k_p,
                  '|dK_p/dt| bound, s per s', minimum=0.0),
    ParameterSpec('gain_rate_limit.k_r', _DEFAULT.gain_rate_limit.k_r,
                  '|dK_r/dt| bound, s per s', minimum=0.0),
    ParameterSpec('stale_timeout', _DEFAULT.stale_timeout,
                  'derivatives older than this (s, state-stamp time) are not used',
                  minimum=0.0),
    ParameterSpec('fallback.k_p', _DEFAULT.fallback.k_p,
                  'K_p flown without good derivatives, rad per rad/s'),
    ParameterSpec('fallback.k_r', _DEFAULT.fallback.k_r,
                  'K_r flown without good derivatives, rad per rad/s'),
    ParameterSpec('blend_time', _DEFAULT.blend_time,
                  'time to blend from the fallback to the scheduled gains, s', minimum=0.0),
    ParameterSpec('yaw_washout', _DEFAULT.yaw_washout,
                  'time constant of the yaw-rate reference (the washout), s', minimum=0.0),
    ParameterSpec('max_increment', _DEFAULT.max_increment,
                  'bound of each surface increment, rad', minimum=0.0, maximum=1.6),
    ParameterSpec('max_relative_std', _DEFAULT.max_relative_std,
                  'a required derivative whose standard deviation exceeds this times its '
                  'magnitude is not used (fallback gains)', minimum=0.0),
    ParameterSpec('use_estimate_status', True,
                  "stamp and flag derivatives by the estimator's estimate_status; false: "
                  'every derivatives message is valid at the latest state stamp',
                  read_only=True),
)


def lateral_config_from(values: Mapping[str, Any]) -> LateralControlConfig:
    """Build the LateralControlConfig from the node's parameters (its validation names them)."""
    return LateralControlConfig(
        roll_time_constant=values['roll_time_constant'],
        dutch_roll_damping=values['dutch_roll_damping'],
        actuator=Actuator(values['actuator.natural_frequency'], values['actuator.damping'],
                          values['actuator.delay']),
        gain_limit=LateralGains(values['gain_limit.k_p'], values['gain_limit.k_r']),
        gain_rate_limit=LateralGains(values['gain_rate_limit.k_p'],
                                     values['gain_rate_limit.k_r']),
        stale_timeout=values['stale_timeout'],
        fallback=LateralGains(values['fallback.k_p'], values['fallback.k_r']),
        blend_time=values['blend_time'], yaw_washout=values['yaw_washout'],
        max_increment=values['max_increment'], max_relative_std=values['max_relative_std'])


class LateralControllerNode(Node):
    """Aileron and rudder commands from the live derivatives (see the module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('lateral_controller', **kwargs)
        self._params = NodeParameters(self, VEHICLE_SPECS + GEOMETRY_SPECS + LATERAL_SPECS,
                                      checks=(vehicle_from, geometry_from, lateral_config_from),
                                      on_change=self._on_parameters)
        values = self._params.values()
        self._vehicle = vehicle_from(values)
        self._controller = LateralController(self._vehicle, lateral_config_from(values))
        self._use_status = bool(values['use_estimate_status'])
        self._health = Health()
        self._rates = Rates()
        self._counts: Counter[str] = Counter()
        self._latest: Optional[LabelledArray] = None   # the latest derivatives received
        self._latest_std: Optional[LabelledArray] = None   # and their standard deviations
        self._stamp: Optional[float] = None            # s, latest state sample
        self._altitude = 0.0                           # m, latest odometry
        self._pub = self.create_publisher(JointState, 'lateral_command', OUTPUT_QOS)
        # Created before the status subscription: when both are ready, derivatives go first.
        self._derivatives_sub = self.create_subscription(
            Float64MultiArray, 'derivatives', self._on_derivatives, OUTPUT_QOS)
        self._std_sub = self.create_subscription(
            Float64MultiArray, 'derivatives_std', self._on_std, OUTPUT_QOS)
        if self._use_status:
            self._status_sub = self.create_subscription(
                DiagnosticStatus, 'estimate_status', self._on_status, OUTPUT_QOS)
        self._odom_sub = self.create_subscription(Odometry, 'odom', self._on_odom, STATE_QOS)
        self._input = StateInput(self, self._vehicle, SAMPLER_CONFIG, self._on_samples,
                                 self._health, geometry=geometry_from(values))
        self._diagnostics = DiagnosticsPublisher(self, self._statuses)

    @property
    def controller(self) -> LateralController:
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

    def _on_samples(self, samples: list[Sample]) -> None:
        density = float(self._vehicle.density(self._altitude))
        for sample in samples:
            alpha, p_hat, r_hat, airspeed = (float(v) for v in sample.inputs)
            to_rate = 2.0 * airspeed / self._vehicle.span      # rad/s per unit p_hat, r_hat
            increments = self._controller.command(sample.stamp, p_hat * to_rate,
                                                  r_hat * to_rate, airspeed, density, alpha)
            self._stamp = sample.stamp
            position = [increments[s] for s in SURFACES]
            if not all(math.isfinite(v) for v in position):    # never a NaN command
                self._warn('non_finite_command', f'at {sample.stamp:.3f} s: not published')
                continue
            msg = JointState(name=list(SURFACES), position=position)
            msg.header.stamp = Time(nanoseconds=int(round(sample.stamp * 1e9))).to_msg()
            self._pub.publish(msg)
            self._counts['commands'] += 1
            self._counts[f'mode_{self._controller.status.mode}'] += 1

    # --- parameters, health ------------------------------------------------------------------

    def _on_parameters(self, names: set[str]) -> None:
        self._controller.reconfigure(lateral_config_from(self._params.values()))
        self.get_logger().info(f'lateral controller parameters changed: '
                               f'{", ".join(sorted(names))}')

    def _warn(self, reason: str, detail: str) -> None:
        warning = self._health.count(reason, detail)
        if warning:
            self.get_logger().warning(warning)

    def _statuses(self) -> list[Status]:
        statuses = summarise(
            self.get_name(), counters=self._health.counts,
            new_faults=self._health.new_since_last_report(),
            rates=self._rates.update({**self._input.traffic, **self._counts}),
            input_age_s=self._input.input_age(), stale_after_s=STALE_AFTER_S)
        s = self._controller.status
        cfg = self._controller.config
        values = {
            'mode': s.mode, 'reason': s.reason or '-',
            'k_p': f'{s.gains.k_p:.5f}', 'k_r': f'{s.gains.k_r:.5f}',
            'scheduled k_p': '-' if s.scheduled is None else f'{s.scheduled.k_p:.5f}',
            'scheduled k_r': '-' if s.scheduled is None else f'{s.scheduled.k_r:.5f}',
            'blend': f'{s.blend:.3f}', 'saturated': str(s.saturated).lower(),
            'derivative age (s)': '-' if s.derivative_age is None else f'{s.derivative_age:.3f}',
            'target': f'roll {cfg.roll_time_constant:g} s, Dutch roll damping '
                      f'{cfg.dutch_roll_damping:g}',
        }
        level = OK if s.mode == SCHEDULED and not s.saturated else WARN
        message = s.mode + (f': {s.reason}' if s.reason else '') + (
            ' (gain limit reached)' if s.saturated else '')
        return statuses + self._input.statuses(self.get_name()) + [
            Status(f'{self.get_name()}: control', level, message, values)]


def main(args: Optional[list[str]] = None) -> int:
    """Run the lateral controller node until shutdown; 1 if its parameters are refused."""
    return run_node(LateralControllerNode, 'lateral_controller', args)
