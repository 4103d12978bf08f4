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

from typing import Any, Mapping, Optional

from aero_sysid.control.pitch_control import (
    Actuator,
    Gains,
    PitchControlConfig,
    PitchController,
)
from aero_sysid.nodes.derivative_consumer import DerivativeConsumerNode
from aero_sysid.nodes.startup import run_node
from aero_sysid.parameters import (
    ParameterSpec,
)
from aero_sysid.sampling.sampler import SamplerConfig
from aero_sysid.sampling.samples import Sample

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


class ControllerNode(DerivativeConsumerNode):
    """Pitch commands from the live derivatives (see the module doc)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('controller', CONTROLLER_SPECS, controller_config_from, PitchController,
                         SAMPLER_CONFIG, 'control_command', **kwargs)

    def _on_samples(self, samples: list[Sample]) -> None:
        density = self._density()
        for sample in samples:
            alpha, q_hat, airspeed = (float(v) for v in sample.inputs)
            q = q_hat * 2.0 * airspeed / self._vehicle.chord
            increment = self._controller.command(sample.stamp, alpha, q, airspeed, density)
            self._publish_command(sample.stamp, ['elevator'], [increment])

    def _gain_values(self, status: Any) -> dict[str, str]:
        s = status
        return {'k_alpha': f'{s.gains.k_alpha:.5f}', 'k_q': f'{s.gains.k_q:.5f}',
                'scheduled k_alpha': '-' if s.scheduled is None else f'{s.scheduled.k_alpha:.5f}',
                'scheduled k_q': '-' if s.scheduled is None else f'{s.scheduled.k_q:.5f}'}

    def _target_text(self, config: Any) -> str:
        return f'{config.target_frequency:g} rad/s, damping {config.target_damping:g}'


def main(args: Optional[list[str]] = None) -> int:
    """Run the controller node until shutdown; 1 if its parameters are refused."""
    return run_node(ControllerNode, 'controller', args)
