"""The ``sampler`` node: vehicle state topics in, coefficient samples out on ``samples``.

Each sample is a 1-D labelled Float64MultiArray (:mod:`aero_sysid.messages.sample_arrays`): stamp
(s), the model inputs, then the measured coefficients. Parameters: ``vehicle.*`` and ``sampler.*``
(see :mod:`aero_sysid.nodes.parameters`); the ``sampler.max_*``/``min_*`` limits may be changed at
run time (the sampler restarts).
"""

from typing import Any, Optional

from rclpy.node import Node
from std_msgs.msg import Float64MultiArray

from aero_sysid.health import Health, Rates, Status, summarise
from aero_sysid.messages.arrays import encode
from aero_sysid.messages.sample_arrays import sample_array
from aero_sysid.nodes.diagnostics import DiagnosticsPublisher
from aero_sysid.nodes.message_types import rclpy_types
from aero_sysid.nodes.parameters import NodeParameters
from aero_sysid.nodes.qos import SAMPLES_QOS
from aero_sysid.nodes.startup import run_node
from aero_sysid.nodes.state_input import StateInput
from aero_sysid.parameters import (
    geometry_from,
    GEOMETRY_SPECS,
    sampler_config_from,
    TRAINING_SAMPLER_SPECS,
    vehicle_from,
    VEHICLE_SPECS,
)
from aero_sysid.sampling.samples import Sample

STALE_AFTER_S = 1.0


class SamplerNode(Node):
    """Inverse kinematics on the live state topics; publishes every sample on ``samples``."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('sampler', **kwargs)
        self._params = NodeParameters(self,
                                      VEHICLE_SPECS + GEOMETRY_SPECS + TRAINING_SAMPLER_SPECS,
                                      checks=(vehicle_from, geometry_from, sampler_config_from),
                                      on_change=self._on_parameters)
        values = self._params.values()
        self._health = Health()
        self._rates = Rates()
        self._types = rclpy_types()
        self._pub = self.create_publisher(Float64MultiArray, 'samples', SAMPLES_QOS)
        self._input = StateInput(self, vehicle_from(values), sampler_config_from(values),
                                 self._publish, self._health,
                                 geometry=geometry_from(values))
        self._diagnostics = DiagnosticsPublisher(self, self._statuses)

    def _publish(self, samples: list[Sample]) -> None:
        sampler = self._input.sampler
        for s in samples:
            assert s.coefficients is not None   # this sampler computes coefficients
            self._pub.publish(encode(sample_array(s.stamp, s.inputs, s.coefficients,
                                                  sampler.input_names,
                                                  sampler.coefficient_names), self._types))

    def _on_parameters(self, names: set[str]) -> None:
        values = self._params.values()
        self._input.rebuild(vehicle_from(values), sampler_config_from(values))

    def _statuses(self) -> list[Status]:
        return summarise(
            self.get_name(), counters=self._health.counts,
            new_faults=self._health.new_since_last_report(),
            rates=self._rates.update(self._input.traffic),
            input_age_s=self._input.input_age(),
            stale_after_s=STALE_AFTER_S,
            extra={'delay (s)': f'{self._input.sampler.delay:.3f}'},
        ) + self._input.statuses(self.get_name())


def main(args: Optional[list[str]] = None) -> int:
    """Run the sampler node until shutdown; 1 if its parameters are refused."""
    return run_node(SamplerNode, 'sampler', args)
