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

from typing import Any, Mapping, Optional

from aero_sysid.control.lateral_control import (
    LateralControlConfig,
    LateralController,
    LateralGains,
)
from aero_sysid.control.pitch_control import Actuator
from aero_sysid.nodes.derivative_consumer import DerivativeConsumerNode
from aero_sysid.nodes.startup import run_node
from aero_sysid.parameters import (
    ParameterSpec,
)
from aero_sysid.sampling.sampler import SamplerConfig
from aero_sysid.sampling.samples import Sample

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


class LateralControllerNode(DerivativeConsumerNode):
    """Aileron and rudder commands from the live derivatives (see the module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('lateral_controller', LATERAL_SPECS, lateral_config_from,
                         LateralController, SAMPLER_CONFIG, 'lateral_command', **kwargs)

    def _on_samples(self, samples: list[Sample]) -> None:
        density = self._density()
        for sample in samples:
            alpha, p_hat, r_hat, airspeed = (float(v) for v in sample.inputs)
            to_rate = 2.0 * airspeed / self._vehicle.span      # rad/s per unit p_hat, r_hat
            increments = self._controller.command(sample.stamp, p_hat * to_rate,
                                                  r_hat * to_rate, airspeed, density, alpha)
            self._publish_command(sample.stamp, SURFACES, [increments[s] for s in SURFACES])

    def _gain_values(self, status: Any) -> dict[str, str]:
        s = status
        return {'k_p': f'{s.gains.k_p:.5f}', 'k_r': f'{s.gains.k_r:.5f}',
                'scheduled k_p': '-' if s.scheduled is None else f'{s.scheduled.k_p:.5f}',
                'scheduled k_r': '-' if s.scheduled is None else f'{s.scheduled.k_r:.5f}'}

    def _target_text(self, config: Any) -> str:
        return (f'roll {config.roll_time_constant:g} s, Dutch roll damping '
                f'{config.dutch_roll_damping:g}')


def main(args: Optional[list[str]] = None) -> int:
    """Run the lateral controller node until shutdown; 1 if its parameters are refused."""
    return run_node(LateralControllerNode, 'lateral_controller', args)
