"""The ``controller`` node: an example consumer of ``derivatives``, a gain-scheduled pitch damper.

Inputs: ``derivatives`` (std_msgs/Float64MultiArray, rows coefficients, columns inputs) and, unless
``use_estimate_status`` is false, the estimator's ``estimate_status``
(diagnostic_msgs/DiagnosticStatus: ``values`` ``stamp`` and ``valid``), which stamps and flags
the latest derivatives (a WARN status, e.g. ``not identifiable: Cm/elevator``, counts as not
valid); ``derivatives_std`` (the same layout: their standard deviations; a required derivative
whose σ exceeds ``max_relative_std`` × its magnitude is not used); the state topics ``imu``
and ``odom`` (and ``air_velocity`` when present), sampled onto the IMU stamps by a
:class:`~aero_sysid.sampling.sampler.CoefficientSampler` for α, q and airspeed.

Output, one per state sample: ``control_command`` (sensor_msgs/JointState, ``header.stamp`` =
the state sample's stamp, ``name`` = ['elevator'], ``position`` = [elevator increment, rad,
+ trailing edge down]) for the flight stack to add to the pilot's elevator. Gains, mode
(scheduled / blending / fallback) and the reason for a fallback go to ``/diagnostics``.

The gains are designed from the derivatives on every sample (see
:mod:`aero_sysid.control.pitch_control`); without fresh, valid derivatives the node flies its fixed
``fallback.*`` gains. A derivatives message carries no stamp, so it is paired with the next
``estimate_status`` (the estimator publishes the status right after it); without the status
topic each derivatives message is taken as valid at the latest state stamp.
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

from aero_sysid.control.pitch_control import (
    Actuator,
    Gains,
    PitchControlConfig,
    PitchController,
    SCHEDULED,
)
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
# What the controller reads from each state sample; no differentiation, so no delay.
SAMPLER_CONFIG = SamplerConfig(inputs=('alpha', 'q_hat', 'airspeed'), with_coefficients=False)
_DEFAULT = PitchControlConfig()
CONTROLLER_SPECS = (
    ParameterSpec('target_frequency', _DEFAULT.target_frequency,
                  'closed-loop short-period natural frequency, rad/s', minimum=0.1,
                  maximum=100.0),
    ParameterSpec('target_damping', _DEFAULT.target_damping,
                  'closed-loop short-period damping ratio', minimum=0.05, maximum=5.0),
    ParameterSpec('actuator.natural_frequency', _DEFAULT.actuator.natural_frequency,
                  'elevator servo natural frequency the design models, rad/s; 0 = ideal',
                  minimum=0.0, maximum=1000.0),
    ParameterSpec('actuator.damping', _DEFAULT.actuator.damping,
                  'elevator servo damping ratio', minimum=0.0, maximum=5.0),
    ParameterSpec('actuator.delay', _DEFAULT.actuator.delay,
                  'loop delay the design models (computation, transport, half the command '
                  'period), s', minimum=0.0, maximum=1.0),
    ParameterSpec('gain_limit.k_alpha', _DEFAULT.gain_limit.k_alpha,
                  '|K_alpha| bound, rad elevator per rad angle of attack', minimum=0.0),
    ParameterSpec('gain_limit.k_q', _DEFAULT.gain_limit.k_q,
                  '|K_q| bound, rad elevator per rad/s pitch rate', minimum=0.0),
    ParameterSpec('gain_rate_limit.k_alpha', _DEFAULT.gain_rate_limit.k_alpha,
                  '|dK_alpha/dt| bound, per s', minimum=0.0),
    ParameterSpec('gain_rate_limit.k_q', _DEFAULT.gain_rate_limit.k_q,
                  '|dK_q/dt| bound, s per s', minimum=0.0),
    ParameterSpec('stale_timeout', _DEFAULT.stale_timeout,
                  'derivatives older than this (s, state-stamp time) are not used',
                  minimum=0.0),
    ParameterSpec('fallback.k_alpha', _DEFAULT.fallback.k_alpha,
                  'K_alpha flown without good derivatives, rad/rad'),
    ParameterSpec('fallback.k_q', _DEFAULT.fallback.k_q,
                  'K_q flown without good derivatives, rad per rad/s'),
    ParameterSpec('blend_time', _DEFAULT.blend_time,
                  'time to blend from the fallback to the scheduled gains, s', minimum=0.0),
    ParameterSpec('alpha_washout', _DEFAULT.alpha_washout,
                  'time constant of the angle-of-attack reference, s', minimum=0.0),
    ParameterSpec('max_increment', _DEFAULT.max_increment,
                  'bound of the elevator increment, rad', minimum=0.0, maximum=1.6),
    ParameterSpec('max_relative_std', _DEFAULT.max_relative_std,
                  'a required derivative whose standard deviation exceeds this times its '
                  'magnitude is not used (fallback gains)', minimum=0.0),
    ParameterSpec('use_estimate_status', True,
                  "stamp and flag derivatives by the estimator's estimate_status; false: "
                  'every derivatives message is valid at the latest state stamp',
                  read_only=True),
)


def controller_config_from(values: Mapping[str, Any]) -> PitchControlConfig:
    """Build the PitchControlConfig from the node's parameters (its validation names them)."""
    return PitchControlConfig(
        target_frequency=values['target_frequency'], target_damping=values['target_damping'],
        actuator=Actuator(values['actuator.natural_frequency'], values['actuator.damping'],
                          values['actuator.delay']),
        gain_limit=Gains(values['gain_limit.k_alpha'], values['gain_limit.k_q']),
        gain_rate_limit=Gains(values['gain_rate_limit.k_alpha'], values['gain_rate_limit.k_q']),
        stale_timeout=values['stale_timeout'],
        fallback=Gains(values['fallback.k_alpha'], values['fallback.k_q']),
        blend_time=values['blend_time'], alpha_washout=values['alpha_washout'],
        max_increment=values['max_increment'], max_relative_std=values['max_relative_std'])


class ControllerNode(Node):
    """Pitch commands from the live derivatives (see the module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('controller', **kwargs)
        self._params = NodeParameters(self, VEHICLE_SPECS + GEOMETRY_SPECS + CONTROLLER_SPECS,
                                      checks=(vehicle_from, geometry_from,
                                              controller_config_from),
                                      on_change=self._on_parameters)
        values = self._params.values()
        self._vehicle = vehicle_from(values)
        self._controller = PitchController(self._vehicle, controller_config_from(values))
        self._use_status = bool(values['use_estimate_status'])
        self._health = Health()
        self._rates = Rates()
        self._counts: Counter[str] = Counter()
        self._latest: Optional[LabelledArray] = None   # the latest derivatives received
        self._latest_std: Optional[LabelledArray] = None   # and their standard deviations
        self._stamp: Optional[float] = None            # s, latest state sample
        self._altitude = 0.0                           # m, latest odometry
        self._pub = self.create_publisher(JointState, 'control_command', OUTPUT_QOS)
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
    def controller(self) -> PitchController:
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
            alpha, q_hat, airspeed = (float(v) for v in sample.inputs)
            q = q_hat * 2.0 * airspeed / self._vehicle.chord
            increment = self._controller.command(sample.stamp, alpha, q, airspeed, density)
            self._stamp = sample.stamp
            if not math.isfinite(increment):    # never a NaN command
                self._warn('non_finite_command', f'at {sample.stamp:.3f} s: not published')
                continue
            msg = JointState(name=['elevator'], position=[increment])
            msg.header.stamp = Time(nanoseconds=int(round(sample.stamp * 1e9))).to_msg()
            self._pub.publish(msg)
            self._counts['commands'] += 1
            self._counts[f'mode_{self._controller.status.mode}'] += 1

    # --- parameters, health ------------------------------------------------------------------

    def _on_parameters(self, names: set[str]) -> None:
        self._controller.reconfigure(controller_config_from(self._params.values()))
        self.get_logger().info(f'controller parameters changed: {", ".join(sorted(names))}')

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
            'k_alpha': f'{s.gains.k_alpha:.5f}', 'k_q': f'{s.gains.k_q:.5f}',
            'scheduled k_alpha': '-' if s.scheduled is None else f'{s.scheduled.k_alpha:.5f}',
            'scheduled k_q': '-' if s.scheduled is None else f'{s.scheduled.k_q:.5f}',
            'blend': f'{s.blend:.3f}', 'saturated': str(s.saturated).lower(),
            'derivative age (s)': '-' if s.derivative_age is None else f'{s.derivative_age:.3f}',
            'target': f'{cfg.target_frequency:g} rad/s, damping {cfg.target_damping:g}',
        }
        level = OK if s.mode == SCHEDULED and not s.saturated else WARN
        message = s.mode + (f': {s.reason}' if s.reason else '') + (
            ' (gain limit reached)' if s.saturated else '')
        return statuses + self._input.statuses(self.get_name()) + [
            Status(f'{self.get_name()}: control', level, message, values)]


def main(args: Optional[list[str]] = None) -> int:
    """Run the controller node until shutdown; 1 if its parameters are refused."""
    return run_node(ControllerNode, 'controller', args)
